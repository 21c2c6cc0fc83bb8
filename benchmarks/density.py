"""Density dependence of the features and the networks (issue #13, item 3).

Run: ``nice -n 10 env OMP_NUM_THREADS=1 .venv/bin/python benchmarks/density.py [--limit N]
[--per-source N] [--data DIR] [--workers 1] [--cache /work/cache/density] [--out FILE]``

For every val scan of the shared manifest (``--per-source``: the first N of each source;
``--limit``: the first N): the scan in the canonical
frame (:func:`toothseg.orient.canonical_frame`), the mesh the networks see (the pipeline's
working mesh: :func:`toothseg.simplify.upsample` then boundary-aware
:class:`~toothseg.simplify.Simplifier` down to the working resolution) and twins of the same
surface at other densities:

- ``x0.5``: the canonical scan re-simplified (boundary-aware, region codes of
  :func:`toothseg.regions.rough_regions`) to 0.5 x the working mesh's faces;
- ``x1.0r``: the scan subdivided 1-to-4 (:func:`toothseg.simplify.subdivide`, the same surface)
  and re-simplified to 1.0 x: the same density, another tessellation (the matching and
  tessellation noise floor of the other twins);
- ``x1.5``: the same at 1.5 x;
- ``iso``: pymeshlab's isotropic explicit remeshing at the edge length that gives about the
  working face count (uniform density instead of the boundary-weighted one).

Features (:func:`toothseg.features.compute_features`, cached by mesh in ``--cache``) are
standardised with the bundled default model's normaliser. Faces are matched between the working
mesh and a twin by nearest centroid (cKDTree). Per block (:func:`toothseg.features.block_slices`):

- twin shift: the median over faces of the RMS over the block's columns of the change of the
  normalised values between a working-mesh face and its twin face;
- between-teeth spread: for every tooth face of the working mesh, a random face of another tooth
  of the same scan (seeded), the median RMS difference; within-tooth: a random face of the same
  tooth; ratio = twin shift / between-teeth spread.

Medians pool the faces of all scans. Per column, the median |change| per scan, then the median
over scans, against the between-teeth column spread, names the columns that move most.

Networks: the bundled default model (:func:`toothseg.nets.predict_proba`, ``min_tooth_prob`` as
in the pipeline) on every mesh; teeth/gingiva agreement (area of the working faces whose twin
face gets the same argmax) and tooth-type agreement (on faces both call tooth); teeth/gingiva
and tooth-type accuracy (area-weighted, Eq. 12; types on ground-truth tooth faces) against the
labels carried to each mesh from the scan by nearest centroid (:func:`toothseg.simplify.backproject`).
Means over scans (min in brackets).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import shlex
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

import toothseg
from toothseg.data import ManifestEntry, read_manifest
from toothseg.fdi import tooth_type
from toothseg.features import FEATURE_VERSION, FeatureCache, block_slices, feature_names
from toothseg.io import read_scan
from toothseg.labels import area_accuracy
from toothseg.mesh import Mesh
from toothseg.orient import canonical_frame
from toothseg.regions import rough_regions
from toothseg.simplify import Simplifier, backproject, subdivide, upsample
from toothseg.validate import check_scan

REPO = Path(__file__).resolve().parents[1]
VARIANTS = ("x0.5", "x1.0r", "x1.5", "iso")
FACTORS = {"x0.5": 0.5, "x1.0r": 1.0, "x1.5": 1.5, "iso": 1.0}
MIN_TOOTH_PROB = 0.02  # the pipeline's default (Segmenter.min_tooth_prob)
SEED = 0


# ----------------------------------------------------------------------------------------- meshes
def working_mesh(full: Mesh) -> Mesh:
    """The mesh the networks see for a canonical-frame scan (as ``Segmenter._networks``)."""
    simplifier = Simplifier(mode="boundary")
    work = upsample(full, simplifier.target(full.n_faces) // 2)
    if work.n_faces > simplifier.target(work.n_faces):
        return simplifier.simplify(work, rough_regions(work).codes)
    return work


def isotropic(full: Mesh, n_faces: int, iterations: int = 6) -> Mesh:
    """pymeshlab isotropic explicit remeshing at the edge length of ``n_faces`` equilateral faces."""
    import pymeshlab

    length = float(np.sqrt(full.area / (n_faces * np.sqrt(3.0) / 4.0)))
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=full.vertices, face_matrix=full.faces))
    ms.meshing_isotropic_explicit_remeshing(
        iterations=iterations, targetlen=pymeshlab.PureValue(length), featuredeg=30.0,
        checksurfdist=True, maxsurfdist=pymeshlab.PureValue(0.05),
    )
    out = ms.current_mesh()
    return Mesh(out.vertex_matrix(), out.face_matrix())


def twins(full: Mesh, n_work: int) -> dict[str, Mesh]:
    """The twins of VARIANTS for a canonical-frame scan whose working mesh has ``n_work`` faces."""
    codes = rough_regions(full).codes
    fine, fine_codes = subdivide(full, 1, codes)
    out = {}
    for name in VARIANTS:
        n = int(round(FACTORS[name] * n_work))
        if name == "iso":
            out[name] = isotropic(full, n)
        elif name == "x0.5":
            out[name] = Simplifier(mode="boundary", target_faces=n).simplify(full, codes)
        else:
            out[name] = Simplifier(mode="boundary", target_faces=n).simplify(fine, fine_codes)
    return out


def _cached_mesh(path: Path, make) -> Mesh:
    """A mesh stored as ``path`` (.npz), made by ``make()`` the first time (same twins every run)."""
    if path.is_file():
        with np.load(path) as z:
            return Mesh(z["vertices"], z["faces"])
    mesh = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, vertices=mesh.vertices, faces=mesh.faces)
    os.replace(tmp, path)
    return mesh


# ---------------------------------------------------------------------------------------- per scan
@dataclass
class ScanResult:
    """What one scan contributes: per-face block RMS arrays, per-column medians, network stats."""

    name: str
    faces: dict[str, int]
    twin_rms: dict[str, dict[str, np.ndarray]]  # variant -> block -> (F_work,)
    between_rms: dict[str, np.ndarray]  # block -> (T,) tooth faces
    within_rms: dict[str, np.ndarray]
    twin_col: dict[str, np.ndarray]  # variant -> (600,) median |dz|
    between_col: np.ndarray  # (600,)
    nets: dict[str, dict[str, float]] = field(default_factory=dict)
    seconds: float = 0.0


def _pairs(labels: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tooth faces ``i`` with a random face of the same tooth ``j_same`` (not ``i`` when the tooth
    has another face) and of another tooth ``j_other`` of the scan."""
    teeth = np.flatnonzero(labels > 0)
    lab = labels[teeth]
    order = np.argsort(lab, kind="stable")
    sorted_faces, sorted_lab = teeth[order], lab[order]
    starts = np.searchsorted(sorted_lab, lab, side="left")
    sizes = np.searchsorted(sorted_lab, lab, side="right") - starts
    own = np.empty(len(teeth), np.int64)
    own[order] = np.arange(len(teeth))  # each face's place in the sorted order
    r = rng.integers(0, np.maximum(sizes - 1, 1))  # uniform over the tooth's other faces
    pick = starts + r + ((starts + r >= own) & (sizes > 1))
    j_same = sorted_faces[pick]
    j_other = teeth[rng.integers(0, len(teeth), len(teeth))]
    for _ in range(50):  # redraw those that hit their own tooth
        bad = labels[j_other] == lab
        if not bad.any():
            break
        j_other[bad] = teeth[rng.integers(0, len(teeth), int(bad.sum()))]
    ok = labels[j_other] != lab
    return teeth[ok], j_same[ok], j_other[ok]


def _block_rms(dz: np.ndarray) -> dict[str, np.ndarray]:
    return {b: np.sqrt(np.mean(dz[:, sl].astype(np.float64) ** 2, axis=1)).astype(np.float32)
            for b, sl in block_slices().items()}


_MODEL = None


def _model():
    global _MODEL
    if _MODEL is None:
        from toothseg.nets import load_model

        _MODEL = load_model(None)
    return _MODEL


def _init_worker() -> None:
    from toothseg.threads import limit_threads

    limit_threads(1)


def process_scan(path: str, cache_dir: str, seed: int) -> ScanResult:
    """All numbers of one scan (module docstring)."""
    from toothseg.nets import predict_proba

    t0 = time.perf_counter()
    scan = read_scan(path)
    mesh = check_scan(scan.mesh).mesh  # as the pipeline; repairs: labels carried by nearest centroid
    labels0 = np.asarray(scan.face_labels)
    if mesh.n_faces != scan.mesh.n_faces:
        labels0 = backproject(scan.mesh, mesh, labels0)
    full = canonical_frame(mesh).apply(mesh)
    stem = Path(path).parent.name + "_" + Path(path).stem
    mdir = Path(cache_dir) / "meshes"
    work = _cached_mesh(mdir / f"{stem}_work.npz", lambda: working_mesh(full))
    made = None
    meshes = {"work": work}
    for v in VARIANTS:
        def make(v: str = v) -> Mesh:
            nonlocal made
            made = made or twins(full, work.n_faces)
            return made[v]
        meshes[v] = _cached_mesh(mdir / f"{stem}_{v}.npz", make)

    cache = FeatureCache(Path(cache_dir) / f"features_v{FEATURE_VERSION}")
    model = _model()
    z, labels, nets_p = {}, {}, {}
    for v, m in meshes.items():
        f = cache.get_or_compute(m)
        z[v] = model.normalizer.transform(f)
        labels[v] = labels0 if m is full else backproject(full, m, labels0)
        nets_p[v] = predict_proba(model, m, f, MIN_TOOTH_PROB)

    rng = np.random.default_rng(seed)
    i, j_same, j_other = _pairs(labels["work"], rng)
    zw = z["work"]
    between_rms, within_rms = _block_rms(zw[j_other] - zw[i]), _block_rms(zw[j_same] - zw[i])
    between_col = np.median(np.abs(zw[j_other] - zw[i]), axis=0)

    res = ScanResult(stem, {v: m.n_faces for v, m in meshes.items()}, {}, between_rms, within_rms, {}, between_col)
    areas = work.face_areas
    pt_w, ty_w = nets_p["work"][0].argmax(1), nets_p["work"][1].argmax(1) + 1
    for v, m in meshes.items():
        pt, ty = nets_p[v][0].argmax(1), nets_p[v][1].argmax(1) + 1
        gt = labels[v]
        stats = {
            "acc_teeth": area_accuracy(pt, (gt > 0).astype(int), m.face_areas),
            "acc_type": area_accuracy(ty[gt > 0], tooth_type(gt[gt > 0]), m.face_areas[gt > 0]),
        }
        if v != "work":
            _, nn = cKDTree(m.face_centroids).query(work.face_centroids, workers=1)
            dz = z[v][nn] - zw
            res.twin_rms[v] = _block_rms(dz)
            res.twin_col[v] = np.median(np.abs(dz), axis=0)
            both = (pt_w == 1) & (pt[nn] == 1)
            stats["agree_teeth"] = area_accuracy(pt[nn], pt_w, areas)
            stats["agree_type"] = area_accuracy(ty[nn][both], ty_w[both], areas[both])
        res.nets[v] = stats
    res.seconds = time.perf_counter() - t0
    return res


# ------------------------------------------------------------------------------------------ report
def tables(results: list[ScanResult]) -> str:
    """The markdown tables of the module docstring."""
    blocks = list(block_slices())
    dims = {b: sl.stop - sl.start for b, sl in block_slices().items()}
    pool = lambda get: {b: float(np.median(np.concatenate([get(r, b) for r in results]))) for b in blocks}  # noqa: E731
    between = pool(lambda r, b: r.between_rms[b])
    within = pool(lambda r, b: r.within_rms[b])
    shift = {v: pool(lambda r, b, v=v: r.twin_rms[v][b]) for v in VARIANTS}
    lines = ["| block | dims | within-tooth | between-teeth | " + " | ".join(f"twin {v}" for v in VARIANTS)
             + " | worst twin / between |", "|---|---|---|---|" + "---|" * (len(VARIANTS) + 1)]
    for b in blocks:
        worst = max(shift[v][b] for v in VARIANTS) / max(between[b], 1e-9)
        cells = " | ".join(f"{shift[v][b]:.3f}" for v in VARIANTS)
        flag = " **" if worst > 1 else ""
        lines.append(f"| {b} | {dims[b]} | {within[b]:.3f} | {between[b]:.3f} | {cells} | "
                     f"{flag.strip()}{worst:.2f}{flag.strip()} |")

    names = feature_names()
    bcol = np.median(np.stack([r.between_col for r in results]), axis=0)
    tcol = {v: np.median(np.stack([r.twin_col[v] for r in results]), axis=0) for v in VARIANTS}
    ratio = np.max(np.stack([tcol[v] for v in VARIANTS]), axis=0) / np.maximum(bcol, 1e-6)
    top = np.argsort(-ratio)[:15]
    lines += ["", "Columns that move most (median over scans of the per-scan median |change|; "
              "between = the same for a random face of another tooth):", "",
              "| column | between-teeth | " + " | ".join(f"twin {v}" for v in VARIANTS) + " | ratio |",
              "|---|---|" + "---|" * (len(VARIANTS) + 1)]
    for c in top:
        cells = " | ".join(f"{tcol[v][c]:.3f}" for v in VARIANTS)
        lines.append(f"| {names[c]} | {bcol[c]:.3f} | {cells} | {ratio[c]:.2f} |")

    def stat(v: str, k: str) -> str:
        x = np.array([r.nets[v][k] for r in results], dtype=float)
        return f"{100 * np.nanmean(x):.2f} % ({100 * np.nanmin(x):.1f})"

    lines += ["", "Networks (bundled default model, argmax, no graph cut); mean over scans (min):", "",
              "| mesh | faces (median) | teeth/gingiva agreement | type agreement | teeth/gingiva accuracy "
              "| type accuracy |", "|---|---|---|---|---|---|"]
    for v in ("work", *VARIANTS):
        nf = int(np.median([r.faces[v] for r in results]))
        agree = ("–", "–") if v == "work" else (stat(v, "agree_teeth"), stat(v, "agree_type"))
        lines.append(f"| {v} | {nf:,} | {agree[0]} | {agree[1]} | {stat(v, 'acc_teeth')} | {stat(v, 'acc_type')} |")
    return "\n".join(lines)


def summary_json(results: list[ScanResult]) -> dict:
    """Per-block pooled medians, for comparing two runs (e.g. before and after a feature fix)."""
    blocks = list(block_slices())
    med = lambda arrs: float(np.median(np.concatenate(arrs)))  # noqa: E731
    return {
        "between": {b: med([r.between_rms[b] for r in results]) for b in blocks},
        "within": {b: med([r.within_rms[b] for r in results]) for b in blocks},
        "twin": {v: {b: med([r.twin_rms[v][b] for r in results]) for b in blocks} for v in VARIANTS},
        "nets": {v: {k: float(np.nanmean([r.nets[v][k] for r in results])) for k in results[0].nets[v]}
                 for v in ("work", *VARIANTS)},
        "column_between": np.median(np.stack([r.between_col for r in results]), axis=0).tolist(),
        "column_twin": {v: np.median(np.stack([r.twin_col[v] for r in results]), axis=0).tolist() for v in VARIANTS},
        "scans": [r.name for r in results],
    }


def compare(before: dict, after: dict) -> str:
    """Markdown: per block, the twin shifts and between-teeth spread of two runs' summaries
    (:func:`summary_json`, e.g. before and after a feature change), then the networks."""
    lines = ["| block | between-teeth | " + " | ".join(f"twin {v}" for v in VARIANTS) + " | worst ratio |",
             "|---|---|" + "---|" * (len(VARIANTS) + 1)]
    for b in before["between"]:
        ratio = [max(s["twin"][v][b] for v in VARIANTS) / max(s["between"][b], 1e-9) for s in (before, after)]
        cells = " | ".join(f"{before['twin'][v][b]:.3f} → {after['twin'][v][b]:.3f}" for v in VARIANTS)
        lines.append(f"| {b} | {before['between'][b]:.3f} → {after['between'][b]:.3f} | {cells} | "
                     f"{ratio[0]:.2f} → {ratio[1]:.2f} |")
    names = feature_names()
    worst = lambda s: np.max([s["column_twin"][v] for v in VARIANTS], axis=0) / np.maximum(s["column_between"], 1e-6)  # noqa: E731
    wb, wa = worst(before), worst(after)
    lines += ["", f"Columns whose worst twin change exceeds their between-teeth spread: {int((wb > 1).sum())} → "
              f"{int((wa > 1).sum())} (largest ratio {wb.max():.2f} ({names[int(wb.argmax())]}) → "
              f"{wa.max():.2f} ({names[int(wa.argmax())]})).", "",
              "| mesh | teeth/gingiva agreement | type agreement | teeth/gingiva accuracy | type accuracy |",
              "|---|---|---|---|---|"]
    for v in ("work", *VARIANTS):
        cells = []
        for k in ("agree_teeth", "agree_type", "acc_teeth", "acc_type"):
            x, y = before["nets"][v].get(k), after["nets"][v].get(k)
            cells.append("–" if x is None else f"{100 * x:.2f} → {100 * y:.2f} %")
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def first_per_source(entries: list[ManifestEntry], n: int) -> list[ManifestEntry]:
    """The first ``n`` entries of each source, in manifest order."""
    seen: Counter[str] = Counter()
    out = []
    for e in entries:
        seen[e.source] += 1
        if seen[e.source] <= n:
            out.append(e)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=(REPO / "../shared/data").resolve())
    ap.add_argument("--split", default="val")
    ap.add_argument("--limit", type=int, default=None, help="first N scans of the split")
    ap.add_argument("--per-source", type=int, default=None, help="first N scans of each source of the split")
    ap.add_argument("--workers", type=int, default=1, help="worker processes besides this one (0: all here)")
    ap.add_argument("--cache", type=Path, default=Path("/work/cache/density"))
    ap.add_argument("--out", type=Path, default=Path("/work/runs/density_results.md"))
    ap.add_argument("--json", type=Path, default=None, help="also write the summary numbers here")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="a --json of an earlier run (e.g. before a feature change): adds the before → after table")
    args = ap.parse_args(argv)

    from rich.progress import Progress

    entries = [e for e in read_manifest(args.data) if e.split == args.split]
    if args.per_source is not None:
        entries = first_per_source(entries, args.per_source)
    entries = entries[: args.limit]
    paths = [str(args.data / e.file) for e in entries]
    t0 = time.perf_counter()
    results: list[ScanResult] = []
    with Progress() as bar:
        task = bar.add_task("scans", total=len(paths))
        _init_worker()
        if args.workers <= 0:
            for p in paths:
                results.append(process_scan(p, str(args.cache), SEED))
                bar.advance(task)
        else:  # this process takes every (workers + 1)-th scan, the pool the others
            mine = paths[:: args.workers + 1]
            with ProcessPoolExecutor(args.workers, multiprocessing.get_context("spawn"), initializer=_init_worker) as pool:
                futs = [pool.submit(process_scan, p, str(args.cache), SEED) for p in paths if p not in mine]
                for fut in futs:
                    fut.add_done_callback(lambda _: bar.advance(task))
                for p in mine:
                    results.append(process_scan(p, str(args.cache), SEED))
                    bar.advance(task)
                results += [fut.result() for fut in as_completed(futs)]
    results.sort(key=lambda r: r.name)
    wall = time.perf_counter() - t0
    text = tables(results)
    if args.baseline:
        summary = summary_json(results)
        text += (f"\n\nBefore ({args.baseline}) → this run, the same measures (pooled medians; the networks "
                 f"unchanged):\n\n" + compare(json.loads(args.baseline.read_text()), summary))
    print(text)
    env = f"PYTHONPATH={os.environ['PYTHONPATH']} " if os.environ.get("PYTHONPATH") else ""
    cmd = f"{env}nice -n 10 env OMP_NUM_THREADS=1 .venv/bin/python " + " ".join(
        shlex.quote(a) for a in ["benchmarks/density.py", *(sys.argv[1:] if argv is None else argv)])
    load = os.getloadavg()
    head = (f"# Density dependence of features and networks (issue #13, item 3)\n\n"
            f"Command: `{cmd}`\n\nMachine: {platform.machine()} {os.cpu_count()}-core CPU "
            f"(shared with four other agents; load average at the end {load[0]:.1f}), "
            f"this process and {args.workers} worker process(es), numba/torch 1 thread each. Scans: {len(results)} "
            f"({args.split} split of {args.data}); toothseg from {Path(toothseg.__file__).parent}. Run time {wall / 60:.1f} min "
            f"(feature cache {args.cache}; per scan {np.median([r.seconds for r in results]):.0f} s median).\n\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(head + text + "\n")
    if args.json:
        args.json.write_text(json.dumps(summary_json(results), indent=1))
    print(f"\nwrote {args.out} ({wall / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
