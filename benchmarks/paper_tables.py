"""The experiments of the paper's section 5 (Xu et al. 2018), on our data, in one command.

- Table 3: network variants, raw (pre-optimisation) 17-label accuracy on the test split per jaw
  (models given by ``--models``, else both bundled models plus the variants trained here).
- Table 4 (+ Table 5's mean error) and Fig. 10: boundary-aware vs uniform simplification on
  synthetic full-resolution upper arches (exact labels), simplified at each ratio; networks
  trained on a small and a large training set of them; TGCNN/TTCNN and the whole pipeline.
- Tables 6, 7, 9: one pass of the bundled two-level CNN (the paper's method) through :class:`toothseg.pipeline.Segmenter`
  over the shared test split (``benchmarks/segment.py``): accuracy before/after label
  optimisation, DCD before/after the full-resolution refinement, boundary error distribution.
- Fig. 9: accuracy vs the number of training scans (cached real features, nested random subsets
  of the train split, selection on val, evaluation on test).

Results go to ``OUT/results/*.json`` (one file per experiment); after every run
docs/experiments/paper_tables.md (the full tables, which docs/RESULTS.md summarises) is rebuilt from all of
them (between marker comments) with the paper's numbers beside ours, and docs/paper_fig9.png,
docs/paper_fig10.png are redrawn. Trained
models and the synthetic feature cache stay under ``OUT`` (outside the repository); a rerun with
the same budget resumes finished trainings from their checkpoints.

Usage::

    nice python benchmarks/paper_tables.py --budget quick --data ../shared/data \\
        --cache /work/cache/features --out /work/runs/paper [--only table3 fig9 ...] [--models DIR ...]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from functools import cached_property
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from rich.console import Console
from rich.progress import Progress
from segment import accuracy as segment_pass

from toothseg.data import Item, SharedDataset
from toothseg.errors import InputError
from toothseg.features import FeatureCache, FeatureNormalizer, fit_normalizer
from toothseg.fdi import tooth_type
from toothseg.io.atomic import write_text_atomic
from toothseg.mesh import Mesh
from toothseg.metrics import cut_discrepancy, cut_distances, face_accuracy, teeth_gingiva_accuracy
from toothseg.nets import NetBundle, default_model_dir, load_model, teeth_type_probabilities
from toothseg.nets.predict import BUNDLED
from toothseg.nets.evaluate import evaluate_sets
from toothseg.nets.recipe import git_commit, load_sets, prepare, train_variant
from toothseg.nets.train import FaceSet
from toothseg.orient import canonical_frame
from toothseg.pipeline import Segmentation, Segmenter
from toothseg.regions import rough_regions
from toothseg.render import save_png
from toothseg.simplify import Simplifier, backproject, subdivide
from toothseg.synth import make_arch
from toothseg.threads import limit_threads

REPO = Path(__file__).resolve().parents[1]
MARK_START, MARK_END = "<!-- paper_tables:start -->", "<!-- paper_tables:end -->"
TABLES = ("table3", "table4", "table6", "table7", "table9", "fig9", "fig10")
#: experiments that produce each table (one JSON per experiment)
EXPERIMENT = {"table3": ("table3",), "table4": ("synth", "real4"), "fig10": ("synth",), "table6": ("pass",),
              "table7": ("pass",), "table9": ("pass",), "fig9": ("fig9",)}
MODES = ("boundary", "uniform")
JAWS = ("upper", "lower")
TABLE4_RATIO = 0.2  # the paper's Table 4 ratio
T3_VARIANTS = ("guo", "guo-coord", "wlf", "nn")
BINS = (0.25, 0.5)  # Table 9: [0, 0.25), [0.25, 0.5), [0.5, inf) mm
PASS_MODEL = "two-level"  # the bundled model of Tables 6, 7, 9: the paper's CNNs
console = Console(stderr=True)


@dataclass(frozen=True)
class Budget:
    """How much of the paper's protocol one run affords (see ``QUICK`` and ``FULL``)."""

    name: str
    eval_faces: int | None  # faces per test scan for raw network accuracy (None: all)
    t3_epochs: int | None  # epochs of the Table 3 variants trained here (None: recipe defaults)
    t3_faces: int  # their faces per scan and epoch
    t3_final: bool  # Table 3 also through the whole pipeline, per model
    t7_subdivided: bool  # Tables 6/7/9 also on the test scans subdivided 1-to-4
    fig9_sizes: tuple[int, ...]
    fig9_variant: str
    fig9_epochs: int | None
    fig9_samples: int  # training faces per epoch whatever the number of scans (same steps per epoch)
    fig9_final: bool
    synth_faces: int  # faces of each full-resolution synthetic arch
    synth_train: tuple[int, int]  # small and large training set (the small one = first arches of the large)
    synth_val: int
    synth_test: int
    ratios: tuple[float, ...]
    synth_variant: str
    synth_epochs: int | None
    synth_samples: int
    final_ratios: tuple[float, ...]  # ratios at which the whole pipeline runs on the test arches


QUICK = Budget(
    "quick", eval_faces=2000, t3_epochs=1, t3_faces=400, t3_final=False, t7_subdivided=False,
    fig9_sizes=(8, 16, 32, 65, 130), fig9_variant="nn", fig9_epochs=3, fig9_samples=40_000, fig9_final=False,
    synth_faces=60_000, synth_train=(5, 20), synth_val=4, synth_test=8, ratios=(0.05, 0.1, 0.2),
    synth_variant="nn", synth_epochs=3, synth_samples=20_000, final_ratios=(TABLE4_RATIO,),
)
FULL = Budget(
    "full", eval_faces=None, t3_epochs=None, t3_faces=1500, t3_final=True, t7_subdivided=True,
    fig9_sizes=(8, 16, 32, 65, 130), fig9_variant="two-level", fig9_epochs=None, fig9_samples=195_000,
    fig9_final=True, synth_faces=150_000, synth_train=(20, 100), synth_val=10, synth_test=30,
    ratios=(0.02, 0.05, 0.1, 0.2, 0.3), synth_variant="two-level", synth_epochs=None, synth_samples=150_000,
    final_ratios=(0.02, 0.05, 0.1, 0.2, 0.3),
)
BUDGETS = {b.name: b for b in (QUICK, FULL)}

# --- the paper's numbers (section 5), in percent or mm --------------------------------------
PAPER_T3 = {  # Table 3, U(1000) / L(1000)
    "Guo et al. [5]": (84.81, 82.95), "[5] + COORD": (95.32, 95.16), "WLF": (98.81, 98.26), "NN": (98.35, 98.04),
    "LeNet": (98.51, 98.23), "GR-DNN-600": (97.04, 96.60), "GR-DNN-3": (97.00, 93.42), "Ours": (99.06, 98.79),
}
PAPER_NAME = {"guo": "Guo et al. [5]", "guo-coord": "[5] + COORD", "wlf": "WLF", "nn": "NN", "two-level": "Ours"}
PAPER_T4 = {  # Table 4 (and Table 5's mean error): (size, mode) -> values
    ("small", "boundary"): {"tg": 98.55, "tt": 95.24, "final": 98.61, "dcd": 0.0939},
    ("small", "uniform"): {"tg": 98.37, "tt": 95.03, "final": 98.11, "dcd": 0.0951},
    ("large", "boundary"): {"tg": 98.93, "tt": 97.50, "final": 99.06, "dcd": 0.0848},
    ("large", "uniform"): {"tg": 98.62, "tt": 97.25, "final": 98.81, "dcd": 0.0867},
}
PAPER_T6 = {("teeth", "upper"): (98.93, 99.43), ("teeth", "lower"): (98.88, 99.43),
            ("type", "upper"): (97.50, 98.56), ("type", "lower"): (97.37, 98.43)}
PAPER_T7 = {"upper": {"pg": (0.0935, 0.0842), "gp": (0.0960, 0.0831)},
            "lower": {"pg": (0.0917, 0.0849), "gp": (0.0947, 0.0871)}}
PAPER_T9 = {("upper", "pg"): (92.95, 4.78, 2.27), ("upper", "gp"): (93.74, 4.80, 1.46),
            ("lower", "pg"): (93.04, 4.69, 2.27), ("lower", "gp"): (93.57, 4.66, 1.77)}


def log(line: str) -> None:
    console.log(line)


# --- shared state of one run ----------------------------------------------------------------
class Context:
    """Arguments, budget and the real-scan feature sets, loaded once and shared by experiments."""

    def __init__(self, args: argparse.Namespace, command: str) -> None:
        self.args, self.budget, self.command = args, BUDGETS[args.budget], command
        self.out = args.out / args.budget
        self._test: dict[bytes, list[FaceSet]] = {}

    @cached_property
    def prepared(self) -> tuple[FeatureNormalizer, list[FaceSet], list[FaceSet]]:
        """Normaliser fitted on the train split, and the train and val sets (cached features)."""
        t0 = time.perf_counter()
        p = prepare(self.args.data, self.args.cache, self.args.seed)
        log(f"train/val features loaded in {time.perf_counter() - t0:.0f} s")
        return p

    def test_sets(self, normalizer: FeatureNormalizer) -> list[FaceSet]:
        """The test split as the networks of one normaliser see it (loaded once per normaliser)."""
        key = normalizer.mean.tobytes() + normalizer.std.tobytes()
        if key not in self._test:
            self._test[key] = load_sets(self.args.data, "test", FeatureCache(self.args.cache), normalizer)
        return self._test[key]


def _mean(xs: Iterable[float]) -> float:
    v = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def _by_jaw(rows: Sequence[dict], keys: Sequence[str]) -> dict[str, dict[str, float]]:
    """Mean of ``keys`` over the rows of each jaw and of all rows (rows carry ``jaw``)."""
    out = {}
    for jaw in (*JAWS, "all"):
        sel = [r for r in rows if jaw == "all" or r["jaw"] == jaw]
        out[jaw] = {"scans": len(sel)} | {k: _mean(r[k] for r in sel) for k in keys}
    return out


def _net_accuracy(ctx: Context, bundle: NetBundle) -> dict:
    """Raw network accuracy on the test split per jaw (TGCNN, TTCNN, 17 labels; Eq. 12)."""
    sets = ctx.test_sets(bundle.normalizer)
    rows = evaluate_sets(bundle, sets, max_faces=ctx.budget.eval_faces, seed=ctx.args.seed)
    return _by_jaw([r | {"jaw": s.jaw} for r, s in zip(rows, sets)], ("teeth", "type", "fdi"))


def _final_accuracy(ctx: Context, bundle: NetBundle) -> dict:
    """Whole-pipeline accuracy on the test split per jaw."""
    rows = segment_pass(ctx.args.data, ["test"], Segmenter(model=bundle), extra=lambda it, _: {"jaw": it.jaw})["rows"]
    return _by_jaw(rows, ("refined", "teeth_gingiva_accuracy"))


def _training(meta: dict) -> str:
    """'6+8 ep × 1500' from a model's meta.json."""
    eps = "+".join(str(len(t.get("history", [])) or "?") for t in meta.get("training", {}).values())
    return f"{eps} ep × {meta.get('faces_per_scan', '?')}, {meta.get('train_scans', '?')} scans"


# --- Table 3 --------------------------------------------------------------------------------
def run_table3(ctx: Context) -> dict:
    b = ctx.budget
    dirs = [Path(d) for d in ctx.args.models] if ctx.args.models else [default_model_dir(n) for n in BUNDLED]
    if not ctx.args.models:
        for v in T3_VARIANTS:
            log(f"Table 3: training {v} ({b.t3_epochs or 'default'} epochs × {b.t3_faces} faces/scan)")
            train_variant(ctx.args.data, ctx.out / "table3" / v, variant=v, epochs=b.t3_epochs,
                          faces_per_scan=b.t3_faces, resume=True, seed=ctx.args.seed, log=log,
                          command=ctx.command, prepared=ctx.prepared, eval_faces=b.eval_faces)
            dirs.append(ctx.out / "table3" / v)
    rows = []
    for d in dirs:
        bundle = load_model(d)
        log(f"Table 3: evaluating {d} ({bundle.variant})")
        row = {"dir": str(d), "variant": bundle.variant, "training": _training(bundle.meta),
               "bundled": next((n for n in BUNDLED if d.resolve() == default_model_dir(n).resolve()), ""),
               "raw": _net_accuracy(ctx, bundle)}
        if b.t3_final or row["bundled"] not in ("", PASS_MODEL):  # PASS_MODEL's comes from Tables 6, 7, 9
            row["final"] = _final_accuracy(ctx, bundle)
        rows.append(row)
    return {"rows": rows}


# --- Tables 6, 7, 9: one pipeline pass over the test split ----------------------------------
def _type_accuracy(mesh: Mesh, pred: np.ndarray, gt: np.ndarray) -> float:
    """Tooth-type accuracy (area) on the faces that are teeth in both ``gt`` and ``pred``."""
    both = (gt > 0) & (pred > 0)
    a = mesh.face_areas[both]
    return float(a[tooth_type(pred[both]) == tooth_type(gt[both])].sum() / a.sum()) if a.sum() > 0 else math.nan


def _pass_row(item: Item, seg: Segmentation) -> dict:
    """The extra per-scan numbers of Tables 6, 7 and 9."""
    m, g, st = item.mesh, item.labels, seg.stages
    row: dict = {"jaw": item.jaw}
    for s in ("cnn", "graphcut"):
        row[f"teeth_{s}"] = teeth_gingiva_accuracy(m, st[s], g)
        row[f"type_{s}"] = _type_accuracy(m, st[s], g)
    for s in ("sticky", "refined"):
        d = cut_discrepancy(m, st[s], g)
        row[f"pg_{s}"], row[f"gp_{s}"] = d["dcd_pred_to_gt"], d["dcd_gt_to_pred"]
    for key, (a, c) in {"pg": (st["refined"], g), "gp": (g, st["refined"])}.items():
        dist, w = cut_distances(m, a, c)
        row[f"hist_{key}"] = np.bincount(np.digitize(dist, BINS), weights=w, minlength=len(BINS) + 1).tolist()
    return row


class _Subdivided(Sequence[Item]):
    """The scans of a split, each subdivided 1-to-4 once (labels follow the faces), built lazily."""

    def __init__(self, ds: SharedDataset) -> None:
        self.ds = ds

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, i: int) -> Item:  # type: ignore[override]
        it = self.ds[i]
        return Item(it.name, *subdivide(it.mesh, 1, it.labels), it.jaw, it.source, it.split)


def run_pass(ctx: Context) -> dict:
    seg = Segmenter(model=default_model_dir(PASS_MODEL))
    out = {}
    for res, items in (("native", None), ("subdivided", _Subdivided(SharedDataset(ctx.args.data, split="test")))):
        if res == "subdivided" and not ctx.budget.t7_subdivided:
            continue
        log(f"Tables 6/7/9: bundled {PASS_MODEL} model over the test split ({res} resolution)")
        out[res] = segment_pass(ctx.args.data, ["test"], seg, items=items, extra=_pass_row)["rows"]
    return out


# --- Fig. 9 ---------------------------------------------------------------------------------
def run_fig9(ctx: Context) -> dict:
    b = ctx.budget
    normalizer, train, val = ctx.prepared
    order = np.random.default_rng([ctx.args.seed, 9]).permutation(len(train))
    points = []
    for n in b.fig9_sizes:
        sub = [train[i] for i in order[: min(n, len(train))]]
        fps = math.ceil(b.fig9_samples / len(sub))
        log(f"Fig. 9: {b.fig9_variant} on {len(sub)} train scans ({fps} faces/scan/epoch)")
        bundle = train_variant(ctx.args.data, ctx.out / "fig9" / f"n{len(sub)}", variant=b.fig9_variant,
                               epochs=b.fig9_epochs, faces_per_scan=fps, resume=True, seed=ctx.args.seed, log=log,
                               command=ctx.command, prepared=(normalizer, sub, val), eval_faces=b.eval_faces)
        p = {"n": len(sub), "faces_per_scan": fps, "training": _training(bundle.meta), "raw": _net_accuracy(ctx, bundle)}
        if b.fig9_final:
            p["final"] = _final_accuracy(ctx, bundle)
        points.append(p)
    return {"variant": b.fig9_variant, "points": points}


# --- Table 4 and Fig. 10: synthetic arches --------------------------------------------------
def _arch_params(seed: int) -> dict:
    """Seeded variation of one synthetic arch: crowding, contacts, scan noise, sometimes a missing tooth."""
    rng = np.random.default_rng([seed, 4])
    missing = (int(rng.choice([14, 15, 17, 24, 25, 27])),) if rng.random() < 0.3 else ()
    return {"crowding": float(rng.uniform(0, 0.6)), "contact": float(rng.uniform(0, 0.8)),
            "noise": float(rng.uniform(0, 0.02)), "missing": missing}


def _synth_arch(seed: int, role: str, n_faces: int, ratios: tuple[float, ...], cache_dir: str) -> dict:
    """One synthetic upper arch in the canonical frame, simplified both ways at every ratio; the
    features of every simplified mesh go into the cache. Returns the simplified meshes with the
    exact labels carried over by nearest face (training targets), and for test arches the full mesh."""
    a = make_arch("upper", n_faces=n_faces, seed=seed, **_arch_params(seed))
    full = canonical_frame(a.mesh).apply(a.mesh)
    codes = rough_regions(full).codes
    cache = FeatureCache(cache_dir)
    small = {}
    for mode in MODES:
        for r in ratios:
            s = Simplifier(mode=mode, ratio=r).simplify(full, codes)
            cache.get_or_compute(s)
            small[f"{mode}:{r}"] = (s.vertices, s.faces, backproject(full, s, a.labels))
    return {"seed": seed, "role": role, "small": small,
            "full": (full.vertices, full.faces, a.labels) if role == "test" else None}


def _synth_data(ctx: Context) -> list[dict]:
    b, seed = ctx.budget, ctx.args.seed
    roles = ([("train", 1000 * seed + 10_000 + i) for i in range(b.synth_train[1])]
             + [("val", 1000 * seed + 20_000 + i) for i in range(b.synth_val)]
             + [("test", 1000 * seed + 30_000 + i) for i in range(b.synth_test)])
    cache_dir = str(ctx.args.out / "synth_features")
    done: dict[int, dict] = {}
    with (ProcessPoolExecutor(ctx.args.workers, mp_context=get_context("spawn"),
                             initializer=limit_threads, initargs=(1, False)) as pool,
          Progress(console=console) as bar):
        job = bar.add_task(f"synthetic arches ({b.synth_faces:,} faces, {len(b.ratios)} ratios × 2 modes)",
                           total=len(roles))
        futs = [pool.submit(_synth_arch, s, role, b.synth_faces, b.ratios, cache_dir) for role, s in roles]
        for f in as_completed(futs):
            r = f.result()
            done[r["seed"]] = r
            bar.advance(job)
    return [done[s] for _, s in roles]


def _face_set(name: str, mesh: Mesh, labels: np.ndarray, feats: np.ndarray, norm: FeatureNormalizer) -> FaceSet:
    return FaceSet(name, "synth", "upper", norm.transform(feats).astype(np.float16), np.asarray(labels, np.int64),
                   mesh.face_areas.copy(), mesh.face_centroids[:, 0].astype(np.float32))


def _full_resolution_accuracy(bundle: NetBundle, small: Mesh, feats: np.ndarray, full: Mesh, gt: np.ndarray) -> dict:
    """Raw network output on the simplified mesh, carried to the full-resolution arch by nearest
    face (Sec. 4.5), against the exact labels: TGCNN over all faces, TTCNN over the tooth faces."""
    p_teeth, p_type = teeth_type_probabilities(bundle.probabilities(feats, normalized=True))
    tooth = backproject(small, full, p_teeth.argmax(1)) == 1
    ttype = backproject(small, full, p_type.argmax(1) + 1)
    a, gt_tooth = full.face_areas, gt > 0
    return {"tg": float(a[tooth == gt_tooth].sum() / a.sum()),
            "tt": float(a[gt_tooth & (ttype == tooth_type(gt))].sum() / a[gt_tooth].sum())}


def run_synth(ctx: Context) -> dict:
    b = ctx.budget
    arches = _synth_data(ctx)
    cache = FeatureCache(ctx.args.out / "synth_features")
    cells = []
    for mode in MODES:
        for r in b.ratios:
            key = f"{mode}:{r}"
            sets = []
            for a in arches:
                v, f, lab = a["small"][key]
                m = Mesh(v, f)
                sets.append((a, m, lab, cache.get(m)))
            train_all = [s for s in sets if s[0]["role"] == "train"]
            for size, n in zip(("small", "large"), b.synth_train):
                train = train_all[:n]
                norm = fit_normalizer(s[3] for s in train)

                def fs(group: list[tuple]) -> list[FaceSet]:
                    return [_face_set(f"synth_{a['seed']}", m, lab, feats, norm) for a, m, lab, feats in group]

                fps = math.ceil(b.synth_samples / n)
                log(f"synthetic: {mode}, ratio {r}, {n} train arches ({fps} faces/arch/epoch)")
                bundle = train_variant(
                    ctx.args.data, ctx.out / "synth" / f"{mode}_r{r}_n{n}", variant=b.synth_variant,
                    epochs=b.synth_epochs, faces_per_scan=fps, resume=True, seed=ctx.args.seed, log=log,
                    command=ctx.command, prepared=(norm, fs(train), fs([s for s in sets if s[0]["role"] == "val"])),
                    eval_faces=b.eval_faces,
                )
                tests = [s for s in sets if s[0]["role"] == "test"]
                raw, final = [], []
                for a, m, _, feats in tests:
                    full, gt = Mesh(*a["full"][:2]), a["full"][2]
                    raw.append(_full_resolution_accuracy(bundle, m, norm.transform(feats), full, gt))
                    if r in b.final_ratios:
                        target = Simplifier(ratio=r).target(full.n_faces)
                        seg = Segmenter(model=bundle, target_faces=target, simplify_mode=mode).segment(full, jaw="upper")
                        final.append({"final": face_accuracy(full, seg.labels, gt),
                                      "dcd": cut_discrepancy(full, seg.labels, gt)["dcd_mean"]})
                cell = {"mode": mode, "ratio": r, "size": size, "n_train": n, "faces": int(np.mean([s[1].n_faces for s in tests])),
                        "full_faces": int(np.mean([len(s[0]["full"][1]) for s in tests])), "training": _training(bundle.meta),
                        "tg": _mean(x["tg"] for x in raw), "tt": _mean(x["tt"] for x in raw)}
                if final:
                    cell |= {"final": _mean(x["final"] for x in final), "dcd": _mean(x["dcd"] for x in final)}
                log(f"  TGCNN {cell['tg']:.4f}  TTCNN {cell['tt']:.4f}" + (f"  final {cell['final']:.4f}" if final else ""))
                cells.append(cell)
    return {"variant": b.synth_variant, "n_test": b.synth_test, "n_val": b.synth_val, "cells": cells}


def _real4_row(item: Item, seg: Segmentation) -> dict:
    m, g, cnn = item.mesh, item.labels, seg.stages["cnn"]
    return {"jaw": item.jaw, "tg": teeth_gingiva_accuracy(m, cnn, g), "tt": _type_accuracy(m, cnn, g),
            "dcd": cut_discrepancy(m, seg.labels, g)["dcd_mean"]}


def run_real4(ctx: Context) -> dict:
    """Table 4 on real geometry: the test scans subdivided 1-to-4 (40k–64k faces), simplified to the
    networks' 16k faces boundary-aware or uniformly at inference (the bundled default model was
    trained on the scans as they are), raw networks and final labels scored at full resolution."""
    items = _Subdivided(SharedDataset(ctx.args.data, split="test"))
    out = {}
    for mode in MODES:
        log(f"Table 4 (real): bundled default model, {mode} simplification of the subdivided test scans")
        out[mode] = segment_pass(ctx.args.data, ["test"], Segmenter(simplify_mode=mode), items=items,
                                 extra=_real4_row)["rows"]
    return out


def render_real4(res: dict) -> list[str]:
    d = res["data"]
    lines = ["*Test scans subdivided 1-to-4, simplified to 16k faces at inference by each mode, bundled "
             "default model; ours (the paper's large-set columns, models trained per mode)*", "",
             "| mode | scans | TGCNN (raw) | TTCNN (raw) | Final | mean error, mm (Table 5) |", "|---|---|---|---|---|---|"]
    for mode in MODES:
        a = _by_jaw(d[mode], ("tg", "tt", "refined", "dcd"))["all"]
        p = PAPER_T4[("large", mode)]
        dcd = _vs(f"{a['dcd']:.4f}", p["dcd"], mm=True)
        lines.append(f"| {mode} | {a['scans']} | {_vs(_pct(a['tg']), p['tg'])} | {_vs(_pct(a['tt']), p['tt'])} | "
                     f"{_vs(_pct(a['refined']), p['final'])} | {dcd} |")
    return lines


RUNNERS = {"table3": run_table3, "pass": run_pass, "fig9": run_fig9, "synth": run_synth, "real4": run_real4}


# --- rendering ------------------------------------------------------------------------------
def _pct(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{100 * x:.2f} %"


def _vs(ours: str, paper: float | None, mm: bool = False) -> str:
    """``ours (paper)``."""
    if paper is None:
        return ours
    return f"{ours} ({paper:.4f})" if mm else f"{ours} ({paper:.2f} %)"


def _provenance(res: dict) -> str:
    return (f"Budget **{res['budget']}**; command `{res['command']}`; commit {res['commit'][:8]}; "
            f"{res['seconds'] / 60:.1f} min wall; {res['date']}.")


def render_table3(res: dict, pass_res: dict | None) -> list[str]:
    final_col = any("final" in r for r in res["data"]["rows"]) or pass_res is not None
    head = ["model", "variant (paper's column)", "training", "17-label U ours (paper)", "17-label L ours (paper)",
            "TGCNN U / L", "TTCNN U / L"] + (["whole pipeline U / L"] if final_col else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    shown = set()
    for r in res["data"]["rows"]:
        raw, paper_name = r["raw"], PAPER_NAME.get(r["variant"], r["variant"])
        shown.add(paper_name)
        pu, pl = PAPER_T3.get(paper_name, (None, None))
        cells = [f"bundled `{r['bundled']}`" if r["bundled"] else f"`{r['dir']}`", f"{r['variant']} ({paper_name})", r["training"],
                 _vs(_pct(raw["upper"]["fdi"]), pu), _vs(_pct(raw["lower"]["fdi"]), pl),
                 f"{_pct(raw['upper']['teeth'])} / {_pct(raw['lower']['teeth'])}",
                 f"{_pct(raw['upper']['type'])} / {_pct(raw['lower']['type'])}"]
        if final_col:
            f = r.get("final")
            if f is None and r["bundled"] == PASS_MODEL and pass_res is not None:
                f = _by_jaw(pass_res["data"]["native"], ("refined",))
            cells.append(f"{_pct(f['upper']['refined'])} / {_pct(f['lower']['refined'])}" if f else "—")
        lines.append("| " + " | ".join(cells) + " |")
    for name, (pu, pl) in PAPER_T3.items():
        if name not in shown:
            cells = ["—", f"not implemented ({name})", "—", _vs("—", pu), _vs("—", pl), "—", "—"] + (["—"] if final_col else [])
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def render_pass(res: dict) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {"table6": [], "table7": [], "table9": []}
    for resolution, rows in res["data"].items():
        tag = "test scans as they are (10k–16k faces: not simplified)" if resolution == "native" else \
            "test scans subdivided 1-to-4 (simplified to 16k, mapped back, refined)"
        agg = _by_jaw(rows, ["teeth_cnn", "teeth_graphcut", "type_cnn", "type_graphcut", "pg_sticky", "pg_refined",
                             "gp_sticky", "gp_refined", "refined"])
        t6 = [f"*{tag}*", "", "| network | jaw | scans | CNN prediction ours (paper) | label optimisation ours (paper) |",
              "|---|---|---|---|---|"]
        for net, name in (("teeth", "TGCNN (teeth/gingiva, all faces)"), ("type", "TTCNN (tooth type, faces tooth in both)")):
            for jaw in JAWS:
                before, after = PAPER_T6[(net, jaw)]
                a = agg[jaw]
                t6.append(f"| {name} | {jaw[0].upper()} | {a['scans']} | {_vs(_pct(a[f'{net}_cnn']), before)} | "
                          f"{_vs(_pct(a[f'{net}_graphcut']), after)} |")
        t7 = [f"*{tag}*", "", "| jaw | scans | DCD(Sp⇒Sgt) before | after | DCD(Sgt⇒Sp) before | after |", "|---|---|---|---|---|---|"]
        for jaw in JAWS:
            a, p = agg[jaw], PAPER_T7[jaw]
            n_inf = sum(1 for r in rows if r["jaw"] == jaw and not all(math.isfinite(r[k]) for k in
                                                                      ("pg_sticky", "pg_refined", "gp_sticky", "gp_refined")))
            t7.append(f"| {jaw[0].upper()} | {a['scans']}{f' ({n_inf} with a missing cut left out)' if n_inf else ''} | "
                      + " | ".join(_vs(f"{a[f'{d}_{s}']:.4f}", p[d][i], mm=True) for d in ("pg", "gp")
                                   for i, s in enumerate(("sticky", "refined"))) + " |")
        t9 = [f"*{tag}* (final labels; share of the cut's length, pooled over the scans of a jaw)", "",
              "| jaw | direction | [0, 0.25) mm ours (paper) | [0.25, 0.5) | [0.5, ∞) |", "|---|---|---|---|---|"]
        for jaw in JAWS:
            for d, name in (("pg", "DCD(Sp⇒Sgt)"), ("gp", "DCD(Sgt⇒Sp)")):
                h = np.sum([r[f"hist_{d}"] for r in rows if r["jaw"] == jaw], axis=0)
                t9.append(f"| {jaw[0].upper()} | {name} | " + " | ".join(
                    _vs(_pct(x), p) for x, p in zip(h / h.sum(), PAPER_T9[(jaw, d)])) + " |")
        for k, t in (("table6", t6), ("table7", t7), ("table9", t9)):
            out[k] += t + [""]
    return out


def render_synth(res: dict) -> tuple[list[str], list[str]]:
    d = res["data"]
    cells = {(c["size"], c["mode"], c["ratio"]): c for c in d["cells"]}
    sizes = {c["size"]: c["n_train"] for c in d["cells"]}
    t4 = []
    cols = [(s, m) for s in ("small", "large") for m in MODES if (s, m, TABLE4_RATIO) in cells]
    if cols:
        c0 = cells[(cols[0][0], cols[0][1], TABLE4_RATIO)]
        t4 += [f"Upper synthetic arches of ~{c0['full_faces']:,} faces simplified at ratio {TABLE4_RATIO} "
               f"(~{c0['faces']:,} faces); {d['n_test']} test arches; cells: ours (paper, U(200) / U(1000)).", "",
               "| | " + " | ".join(f"U({sizes[s]}) {m}" for s, m in cols) + " |", "|---|" + "---|" * len(cols)]
        for key, name in (("tg", "TGCNN"), ("tt", "TTCNN"), ("final", "Final")):
            t4.append(f"| {name} | " + " | ".join(_vs(_pct(cells[(s, m, TABLE4_RATIO)].get(key)), PAPER_T4[(s, m)][key])
                                                 for s, m in cols) + " |")
        t4.append("| mean error, mm (Table 5) | " + " | ".join(
            _vs(f"{cells[(s, m, TABLE4_RATIO)].get('dcd', math.nan):.4f}", PAPER_T4[(s, m)]["dcd"], mm=True)
            for s, m in cols) + " |")
    f10 = ["| ratio | faces | training arches | mode | TGCNN | TTCNN | Final |", "|---|---|---|---|---|---|---|"]
    for (s, m, r), c in sorted(cells.items(), key=lambda kv: (kv[0][2], kv[0][0] != "small", kv[0][1])):
        f10.append(f"| {r} | {c['faces']:,} | {c['n_train']} | {m} | {_pct(c['tg'])} | {_pct(c['tt'])} | {_pct(c.get('final'))} |")
    return t4, f10


def render_fig9(res: dict) -> list[str]:
    d = res["data"]
    has_final = any("final" in p for p in d["points"])
    lines = ["| train scans | faces/scan/epoch | training | TGCNN U / L | TTCNN U / L | 17-label (raw) all"
             + (" | whole pipeline all" if has_final else "") + " |", "|---|---|---|---|---|---|" + ("---|" if has_final else "")]
    for p in d["points"]:
        r = p["raw"]
        lines.append(f"| {p['n']} | {p['faces_per_scan']:,} | {p['training']} | {_pct(r['upper']['teeth'])} / "
                     f"{_pct(r['lower']['teeth'])} | {_pct(r['upper']['type'])} / {_pct(r['lower']['type'])} | "
                     f"{_pct(r['all']['fdi'])}" + (f" | {_pct(p['final']['all']['refined'])}" if has_final else "") + " |")
    return lines


def plot_fig9(res: dict, path: Path) -> None:
    pts = res["data"]["points"]
    n = [p["n"] for p in pts]
    fig = Figure(figsize=(6, 4), dpi=120, layout="tight")
    ax = fig.subplots()
    ax.plot(n, [100 * p["raw"]["all"]["teeth"] for p in pts], "o-", color="tab:blue", label="teeth/gingiva (TGCNN)")
    ax.plot(n, [100 * p["raw"]["all"]["type"] for p in pts], "o-", color="tab:red", label="tooth type (TTCNN)")
    if all("final" in p for p in pts):
        ax.plot(n, [100 * p["final"]["all"]["refined"] for p in pts], "o-", color="tab:brown", label="final (pipeline)")
    else:
        ax.plot(n, [100 * p["raw"]["all"]["fdi"] for p in pts], "o--", color="tab:brown", label="17 labels (raw network)")
    ax.set_xscale("log")
    ax.set_xticks(n, [str(x) for x in n])
    ax.set_xlabel("training scans")
    ax.set_ylabel("area accuracy on the test split, %")
    ax.set_title(f"Fig. 9 on our data ({res['data']['variant']}, budget {res['budget']})")
    ax.grid(alpha=0.3)
    ax.legend()
    save_png(fig, path)


def plot_fig10(res: dict, path: Path) -> None:
    cells = res["data"]["cells"]
    fig = Figure(figsize=(10, 4), dpi=120, layout="tight")
    axes = fig.subplots(1, 2, sharey=True)
    for ax, mode in zip(axes, MODES):
        for size, style in (("small", "--"), ("large", "-")):
            cs = sorted((c for c in cells if c["mode"] == mode and c["size"] == size), key=lambda c: c["ratio"])
            if not cs:
                continue
            r = [c["ratio"] for c in cs]
            tag = f"{cs[0]['n_train']} arches"
            ax.plot(r, [100 * c["tg"] for c in cs], "o" + style, color="tab:blue", label=f"TGCNN, {tag}")
            ax.plot(r, [100 * c["tt"] for c in cs], "o" + style, color="tab:red", label=f"TTCNN, {tag}")
            fin = [c for c in cs if "final" in c]
            ax.plot([c["ratio"] for c in fin], [100 * c["final"] for c in fin], "s" + style, color="tab:brown",
                    label=f"final, {tag}")
        ax.set_title(f"{mode}{'-aware' if mode == 'boundary' else ''} simplification")
        ax.set_xlabel("simplification ratio")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("area accuracy at full resolution, %")
    axes[1].legend(fontsize=8)
    fig.suptitle(f"Fig. 10 on synthetic upper arches ({res['data']['variant']}, budget {res['budget']})")
    save_png(fig, path)


def _budget_notes() -> list[str]:
    q, f = QUICK, FULL
    return [
        "How our runs differ from the paper (whose numbers are in parentheses in every cell; its data: 1,000 "
        "training, 50 validation, 150 test scans of ~200k faces from one company, CNNs on a GPU):",
        "",
        "- Real data: the 202 shared scans (130 train / 31 val / 41 test by patient, three sources, 10k–16k faces, "
        "i.e. already at the networks' resolution: no simplification or ANN mapping happens on them).",
        "- **Table 3**: raw network argmax (no label optimisation) on the test split, Eq. 12 area accuracy; for "
        "the hierarchy, left/right from the sign of canonical x. The paper's Table 3 numbers equal its final "
        "pipeline accuracy (\"Ours\" 99.06 % = Table 4's Final), so the raw columns are not like for like; "
        "the last column is the whole pipeline. LeNet and GR-DNN are not implemented. "
        f"quick: {q.eval_faces:,} random faces per test scan (area-weighted, unbiased), the variants trained "
        f"here for {q.t3_epochs} epoch × {q.t3_faces} faces per scan unless `--models` gives trained ones; "
        "full: all faces, recipe-default training, and the whole pipeline per model. The two bundled models "
        "(`default`: the hierarchy with MLPs, `nn`; `two-level`: the Table 1 CNNs) are trained for 6 + 8 epochs "
        "× 1,500 faces per scan in every budget; their whole-pipeline column is always filled.",
        f"- **Table 4 / Fig. 10**: synthetic upper arches (`toothseg.synth.make_arch`, exact labels, seeded "
        "crowding / contacts / noise / a missing premolar or molar), not real scans. "
        f"quick: {q.synth_faces:,}-face arches, ratios {', '.join(map(str, q.ratios))}, {q.synth_train[0]} and "
        f"{q.synth_train[1]} training arches (for the paper's 200 and 1,000), {q.synth_val} for model selection, "
        f"{q.synth_test} for testing, the `{q.synth_variant}` MLP hierarchy instead of the CNNs, ≤ {q.synth_epochs} "
        f"epochs of {q.synth_samples:,} faces, the whole pipeline only at ratio {TABLE4_RATIO}. "
        f"full: {f.synth_faces:,} faces, ratios {', '.join(map(str, f.ratios))}, {f.synth_train[0]}/"
        f"{f.synth_train[1]}/{f.synth_val}/{f.synth_test} arches, the CNNs (`{f.synth_variant}`), the pipeline at "
        "every ratio. Training targets on a simplified mesh are the exact labels carried over by nearest face; "
        "TGCNN/TTCNN are scored after carrying the raw prediction back to the full-resolution arch "
        "(TGCNN over all faces, TTCNN over the true tooth faces), like Final.",
        "- **Tables 6, 7, 9**: the bundled `two-level` model (the paper's CNNs, 130 train scans) through `Segmenter` on the 41 "
        "test scans. Table 6: \"CNN prediction\" = argmax of both nets (type net only where TGCNN says tooth), "
        "\"label optimisation\" = after the two graph cuts (Eq. 8–9); TTCNN accuracy is over the faces that are "
        "teeth in both the truth and the labelling. Table 7: before = after label optimisation and numbering "
        "(sticky split), after = full-resolution refinement (band Eq. 8, fuzzy cut Eq. 10–11, shortest path); "
        "DCD over all label borders (tooth–tooth and tooth–gingiva), Euclidean, length-weighted, mean over "
        "scans. Table 9: the same per-point distances of the final labels, length-weighted. "
        "full also repeats them on the test scans subdivided 1-to-4, where simplification and mapping back "
        "really happen.",
        f"- **Fig. 9**: nested seeded random subsets of the 130 train scans, selection (early stopping) on "
        f"val, scored on test; every size sees the same number of training faces per epoch "
        f"(quick {q.fig9_samples:,}, full {f.fig9_samples:,}). quick: the `{q.fig9_variant}` MLP hierarchy, "
        f"≤ {q.fig9_epochs} epochs, raw network accuracy; full: the CNNs and the whole pipeline. The paper's "
        "figure gives no numbers in its text (1,000 scans are enough for teeth/gingiva, tooth types still rise).",
        "- Machine: 2-core CPU, 24 GB, shared with other work (times are wall-clock under that load); "
        "torch CPU. Everything is seeded (`--seed`).",
    ]


def render(results: dict[str, dict], docs: Path, page: Path) -> str:
    """The whole "Paper tables" section from the stored results (missing ones are marked)."""
    lines = ["## Paper tables (`benchmarks/paper_tables.py`)", "",
             "Section 5 of the paper re-run on our data by one command; this section is rewritten by "
             "`benchmarks/paper_tables.py` on every run (between the marker comments). Cells: **ours (paper)**.", ""]
    lines += _budget_notes() + [""]
    pass_res = results.get("pass")

    def block(title: str, exp: str, body: list[str]) -> None:
        lines.extend([f"### {title}", ""])
        res = results.get(exp)
        if res is None:
            lines.extend(["Not run yet.", ""])
            return
        lines.extend([_provenance(res), ""] + body + [""])

    t3 = render_table3(results["table3"], pass_res) if "table3" in results else []
    block("Table 3: network variants (test split, raw networks)", "table3", t3)
    t4, f10 = render_synth(results["synth"]) if "synth" in results else ([], [])
    block("Table 4 (and Table 5): boundary-aware vs uniform simplification (synthetic)", "synth", t4)
    block("Table 4 on real scans: boundary-aware vs uniform simplification at inference", "real4",
          render_real4(results["real4"]) if "real4" in results else [])
    p = render_pass(pass_res) if pass_res else {"table6": [], "table7": [], "table9": []}
    block("Table 6: label optimisation (test split)", "pass", p["table6"])
    block("Table 7: DCD before / after the full-resolution refinement, mm (test split)", "pass", p["table7"])
    block("Table 9: boundary error distribution (test split)", "pass", p["table9"])
    f9 = render_fig9(results["fig9"]) + ["", f"![Fig. 9 on our data]({os.path.relpath(docs / 'paper_fig9.png', page.parent)})"] \
        if "fig9" in results else []
    block("Fig. 9: accuracy vs number of training scans (test split)", "fig9", f9)
    f10 = f10 + ["", f"![Fig. 10 on synthetic arches]({os.path.relpath(docs / 'paper_fig10.png', page.parent)})"] if "synth" in results else []
    block("Fig. 10: accuracy vs simplification ratio (synthetic, full resolution)", "synth", f10)
    return "\n".join(lines).rstrip() + "\n"


def write_section(results_md: Path, section: str) -> None:
    """Replace the text between the markers of ``results_md`` (appended when absent), atomically."""
    text = results_md.read_text() if results_md.is_file() else "# Results\n"
    block = f"{MARK_START}\n{section}{MARK_END}\n"
    if MARK_START in text and MARK_END in text:
        head, rest = text.split(MARK_START, 1)
        text = head + block + rest.split(MARK_END, 1)[1].lstrip("\n")
    else:
        text = text.rstrip("\n") + "\n\n" + block
    write_text_atomic(results_md, text)


# --- main -----------------------------------------------------------------------------------
def _load_results(folder: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", choices=list(BUDGETS), default="quick")
    ap.add_argument("--data", type=Path, default=REPO / "../shared/data", help="shared scans (manifest.csv)")
    ap.add_argument("--cache", type=Path, default=None, help="feature cache of the shared scans")
    ap.add_argument("--out", type=Path, required=True, help="scratch folder outside the repository (models, results)")
    ap.add_argument("--only", nargs="+", choices=TABLES, default=None, help="run only these (default: all)")
    ap.add_argument("--models", nargs="+", default=None, help="Table 3: evaluate these model folders instead of training")
    ap.add_argument("--workers", type=int, default=2, help="processes for the synthetic arches")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--results", type=Path, default=REPO / "docs/experiments/paper_tables.md",
                    help="Markdown file whose marked block gets the full tables (docs/RESULTS.md summarises them)")
    ap.add_argument("--docs", type=Path, default=REPO / "docs", help="where the two PNGs go")
    args = ap.parse_args(argv)
    if not (args.data / "manifest.csv").is_file():
        print(f"paper_tables: error: no manifest.csv in {args.data}", file=sys.stderr)
        return 2
    if args.out.resolve().is_relative_to(REPO.resolve()):
        print(f"paper_tables: error: --out {args.out} is inside the repository; models and data-derived "
              "files must stay outside it", file=sys.stderr)
        return 2
    for d in args.models or []:
        if not (Path(d) / "meta.json").is_file():
            print(f"paper_tables: error: {d}: no trained model (meta.json missing)", file=sys.stderr)
            return 2
    if args.workers < 1:
        print("paper_tables: error: --workers must be at least 1", file=sys.stderr)
        return 2
    command = "python benchmarks/paper_tables.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    ctx = Context(args, command)
    experiments = list(dict.fromkeys(e for t in (args.only or TABLES) for e in EXPERIMENT[t]))
    folder = args.out / "results"
    folder.mkdir(parents=True, exist_ok=True)
    try:
        for exp in experiments:
            t0 = time.perf_counter()
            data = RUNNERS[exp](ctx)
            res = {"budget": ctx.budget.name, "command": command, "commit": git_commit() or "unknown",
                   "seconds": time.perf_counter() - t0, "date": time.strftime("%Y-%m-%d %H:%M"), "data": data}
            write_text_atomic(folder / f"{exp}.json", json.dumps(res, indent=1, default=float) + "\n")
            log(f"{exp} done in {res['seconds'] / 60:.1f} min")
    except InputError as e:
        print(f"paper_tables: error: {e}", file=sys.stderr)
        return 2
    results = _load_results(folder)
    if "fig9" in results:
        plot_fig9(results["fig9"], args.docs / "paper_fig9.png")
    if "synth" in results:
        plot_fig10(results["synth"], args.docs / "paper_fig10.png")
    write_section(args.results, render(results, args.docs, args.results))
    log(f"wrote the 'Paper tables' section of {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
