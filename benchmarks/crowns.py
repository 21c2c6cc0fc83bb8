"""The crown network (toothseg.crowns) and what it changes in the numbering.

Works on the recorded pipeline runs of ``benchmarks/numbering.py --cache RUNS.pkl`` (the
networks' mesh, its tooth instances, the type probabilities and the geometric jaw prior of each
val/test scan), so that every table here numbers the same instances with and without the crown
network:

* ``gt``: the crown network on the ground-truth crowns (accuracy of FDI class, type, jaw, side;
  the confusion of 4↔5, 6↔7, 7↔8) and on the predicted instances (each matched to the
  ground-truth tooth it mostly covers);
* ``numbering``: FDI identification, face types only against face types and crowns;
  ``--sweep`` tries crown/type weights (choose on val, read test);
* ``extraction``: simulated extraction cases: both first (or both second) premolars of a jaw
  removed and the space closed (the teeth in front of them moved back, −y, by the removed
  teeth's mean mesiodistal width);
* ``third``: the scans with third molars;
* ``partial``: partial arches cut from every scan at the numbering stage (each quadrant, the
  anterior segment 13–23 / 33–43, each posterior segment 4–7(8)), turned by a random angle about
  the occlusal axis and moved;
* ``--review``: the per-tooth calibration and the review model (:mod:`toothseg.doubt`) over all
  of these, cross-fitted over patients (recall and false alarms of the flag, reliability diagrams);
  the bundled review model is fitted on end-to-end cases instead (``benchmarks/review.py``).

    nice .venv/bin/python benchmarks/crowns.py --runs /work/cache/numbering-valtest.pkl \\
        [--crowns MODEL_DIR] [--arch DIR_OR_JSON] [--tables gt numbering extraction third partial] [--sweep]
        [--review [--plot PNG] [--dump PKL]]
    nice .venv/bin/python benchmarks/crowns.py --from-dump PKL [--by source] [--plot PNG]
"""

from __future__ import annotations

import argparse
import pickle
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.progress import track

from toothseg.crowns import CROWN_FDI, CrownClassifier, crown_class, crown_pools, load_crown_model, plain_cloud
from toothseg.doubt import SIGNALS, ReviewModel, group_folds, scan_signals
from toothseg.fdi import tooth_type
from toothseg import numbering
from toothseg.mesh import Mesh
from toothseg.metrics import tooth_overlaps
from toothseg.numbering import ArchModel, load_arch_model
from toothseg.simplify import backproject
from toothseg.teeth import arch_order


@dataclass
class Case:
    """One scan (or a variant of one) at the numbering stage: the networks' mesh, its instances,
    type probabilities, jaw prior, and the ground truth on the same faces."""

    name: str
    split: str
    source: str
    kind: str
    mesh: Mesh
    inst: np.ndarray
    probs: np.ndarray
    prior: float
    gt: np.ndarray


def base_cases(runs: list[dict]) -> list[Case]:
    """The recorded runs as :class:`Case`\\ s (ground truth carried to the networks' mesh)."""
    out = []
    for r in runs:
        small, inst, probs, prior = r["inputs"]
        item, full = r["item"], r["full"]
        gt = item.labels if small.n_faces == full.n_faces else backproject(full, small, item.labels)
        out.append(Case(item.name, item.split, item.source, "whole", small, inst, probs, prior, np.asarray(gt)))
    return out


def _majority(inst: np.ndarray, gt: np.ndarray, area: np.ndarray) -> dict[int, int]:
    """Instance id → the ground-truth label covering most of its area."""
    out = {}
    for i in np.unique(inst[inst > 0]):
        m = inst == i
        lab, w = np.unique(gt[m], return_inverse=True)
        out[int(i)] = int(lab[np.bincount(w, weights=area[m]).argmax()])
    return out


def extraction_case(c: Case, ttype: int) -> Case | None:
    """Both teeth of type ``ttype`` removed (their instances and labels made gingiva) and the teeth in
    front of them moved back by their mean mesiodistal width; None if either is missing."""
    fdi = np.unique(c.gt[(c.gt > 0) & (tooth_type(c.gt) == ttype)])
    if len(fdi) != 2:
        return None
    maj = _majority(c.inst, c.gt, c.mesh.face_areas)
    cen = c.mesh.face_centroids
    width = np.mean([np.ptp(cen[c.gt == f, 1]) * 0.5 + np.ptp(cen[c.gt == f, 0]) * 0.5 for f in fdi])
    inst = c.inst.copy()
    for i, lab in maj.items():
        if lab in fdi:
            inst[inst == i] = 0
    gt = np.where(np.isin(c.gt, fdi), 0, c.gt)
    front = (gt > 0) & (tooth_type(gt) < ttype)
    front_inst = np.isin(inst, [i for i, lab in maj.items() if lab > 0 and tooth_type(np.array(lab)) < ttype])
    moved = np.zeros(c.mesh.n_vertices, dtype=bool)
    moved[c.mesh.faces[front | front_inst].ravel()] = True
    v = c.mesh.vertices.copy()
    v[moved, 1] -= width
    return Case(c.name, c.split, c.source, f"extraction {ttype}s", Mesh(v, c.mesh.faces), inst, c.probs, c.prior, gt)


def partial_cases(c: Case, rng: np.random.Generator) -> list[Case]:
    """The quadrants, the anterior segment and the posterior segments of a case, each turned by a
    random angle about z and moved by up to 10 mm in the occlusal plane; segments of < 2 teeth skipped."""
    present = np.unique(c.gt[c.gt > 0])
    q, t = present // 10, present % 10
    crops = {f"quadrant {k}": present[q == k] for k in np.unique(q)}
    crops["anterior"] = present[t <= 3]
    crops |= {f"posterior {k}": present[(q == k) & (t >= 4)] for k in np.unique(q)}
    maj = _majority(c.inst, c.gt, c.mesh.face_areas)
    out = []
    for name, teeth in crops.items():
        if len(teeth) < 2:
            continue
        keep = np.isin(c.gt, teeth)
        inst = np.where(np.isin(c.inst, [i for i, lab in maj.items() if lab in teeth]), c.inst, 0)
        a = rng.uniform(0, 2 * np.pi)
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
        shift = np.r_[rng.uniform(-10, 10, 2), 0.0]
        mesh = Mesh(c.mesh.vertices @ rot.T + shift, c.mesh.faces)
        kind = name.split()[0]
        out.append(Case(f"{c.name} {name}", c.split, c.source, f"partial {kind}", mesh, inst, c.probs, 0.5,
                        np.where(keep, c.gt, 0)))
    return out


class CachedCrowns:
    """A crown network whose answers are kept per (mesh, instances), for sweeps over the chain
    model's weights."""

    def __init__(self, model: CrownClassifier) -> None:
        self.model = model
        self.memo: dict[tuple, np.ndarray] = {}

    def predict_proba(self, mesh: Mesh, inst: np.ndarray, ids: np.ndarray, centroids: np.ndarray,
                      tangents: np.ndarray | None = None) -> np.ndarray:
        key = (id(mesh), hash(np.asarray(inst).tobytes()), ids.tobytes(), None if tangents is None else tangents.tobytes())
        if key not in self.memo:
            self.memo[key] = self.model.predict_proba(mesh, inst, ids, centroids, tangents)
        return self.memo[key]


def score(c: Case, model: ArchModel, crowns) -> dict:
    """Number one case and score it: teeth identified, numbering error, confidence, flag, and per
    numbered instance its confidence and whether its number is that of the tooth it mostly covers."""
    num = model.number(c.mesh, c.inst, c.probs, jaw_prior=c.prior, crowns=crowns)
    teeth = [t for t in tooth_overlaps(c.mesh, num.labels, c.gt).values() if t["in_gt"]]
    ok = [bool(t["identified"]) for t in teeth]
    maj = _majority(c.inst, c.gt, c.mesh.face_areas)
    right = [maj[int(i)] == f for i, f in zip(num.ids, num.tooth_fdi)]
    return {"n": len(ok), "k": sum(ok), "conf": num.confidence, "signals": scan_signals(num),
            "error": sum(ok) < len(ok), "tooth_conf": num.tooth_confidence.tolist(), "tooth_ok": right}


def _row(rows: list[dict]) -> str:
    k, n = sum(r["k"] for r in rows), sum(r["n"] for r in rows)
    return f"{len(rows)} | {k}/{n} = {100 * k / max(n, 1):.1f} % | {sum(r['error'] for r in rows)}"


def table(cases: list[Case], variants: dict[str, tuple[ArchModel, object]], key) -> None:
    """Identification per group (``key(case)``) for each variant."""
    print("| group | variant | scans | teeth identified | scans with an error |")
    print("|---|---|---|---|---|")
    res = {name: [score(c, m, cr) for c in cases] for name, (m, cr) in variants.items()}
    groups: dict[str, list[int]] = defaultdict(list)
    for i, c in enumerate(cases):
        groups[key(c)].append(i)
        groups["all"].append(i)
    for g, idx in sorted(groups.items()):
        for name, rows in res.items():
            print(f"| {g} | {name} | {_row([rows[i] for i in idx])} |")
    for name, rows in res.items():
        bad = [f"{c.name} ({r['k']}/{r['n']}, conf {r['conf']:.2f})" for c, r in zip(cases, rows) if r["error"]]
        print(f"\n{name}: errors in {'; '.join(bad) or 'none'}")
    print()


def table_gt(cases: list[Case], crowns: CrownClassifier) -> None:
    """The crown network alone: on ground-truth crowns and on the predicted instances."""
    for what in ("ground-truth crowns", "predicted instances"):
        true, pred = [], []
        for c in cases:
            if what == "ground-truth crowns":
                lab = np.where(crown_class(c.gt) > 0, c.gt, 0)
                ids, cent = arch_order(c.mesh, lab)
                p = crowns.predict_proba(c.mesh, lab, ids, cent)
                true += ids.tolist()
            else:
                ids, cent = arch_order(c.mesh, c.inst)
                p = crowns.predict_proba(c.mesh, c.inst, ids, cent)
                maj = _majority(c.inst, c.gt, c.mesh.face_areas)
                true += [maj[int(i)] for i in ids]
            pred += CROWN_FDI[p.argmax(1)].tolist()
        t, p = np.array(true), np.array(pred)
        tooth = t > 0
        t, p = t[tooth], p[tooth]
        print(f"\n**{what}** ({len(t)} teeth of {len(cases)} scans): FDI class {100 * np.mean(t == p):.1f} %, "
              f"type {100 * np.mean(t % 10 == p % 10):.1f} %, jaw {100 * np.mean((t // 10 <= 2) == (p // 10 <= 2)):.1f} %, "
              f"side (FDI quadrant) {100 * np.mean(t // 10 == p // 10):.1f} %, called not a crown {100 * np.mean(p == 0):.1f} %")
        for a, b in ((4, 5), (6, 7), (7, 8)):
            n_a, n_b = np.sum(t % 10 == a), np.sum(t % 10 == b)
            ab = np.sum((t % 10 == a) & (p % 10 == b))
            ba = np.sum((t % 10 == b) & (p % 10 == a))
            print(f"  {a}→{b}: {ab}/{n_a}, {b}→{a}: {ba}/{n_b}")
    # not-a-crown: gingiva patches of the scans
    pools = [p for c in cases for p in crown_pools(c.mesh, c.gt, negatives=4, seed=1) if p.cls == 0]
    if pools:
        clouds = np.stack([plain_cloud(p, crowns.n_points, np.random.default_rng(i)) for i, p in enumerate(pools)])
        pr = crowns.predict_clouds(clouds).argmax(1)
        print(f"\ngingiva patches called not a crown: {np.sum(pr == 0)}/{len(pr)}")


def patient(c: Case) -> str:
    """The patient of a case (its scan's source and number: both jaws of one patient together)."""
    return c.name.split()[0].rsplit("_", 1)[0]


def _tempered(model: ArchModel, t: float) -> ArchModel:
    m = ArchModel(**(model.params() | {"temperature": t}))
    m.stats_ = model.stats_
    return m


def _nll(rows: list[dict]) -> float:
    """Mean negative log-likelihood of the per-tooth posteriors (is the tooth's number right)."""
    p = np.clip(np.concatenate([r["tooth_conf"] for r in rows]), 1e-6, 1 - 1e-6)
    y = np.concatenate([r["tooth_ok"] for r in rows]).astype(bool)
    return float(-np.mean(np.where(y, np.log(p), np.log1p(-p))))


def _rates(flag: np.ndarray, err: np.ndarray) -> str:
    return (f"{flag[err].sum()}/{err.sum()} = {100 * flag[err].mean():.0f} % | "
            f"{flag[~err].sum()}/{(~err).sum()} = {100 * flag[~err].mean():.0f} %")


def score_all(cases: list[Case], model: ArchModel, crowns, temps: tuple[float, ...]) -> dict:
    """Every case scored at every temperature of the chain model, with what :func:`review` needs
    of the cases (name, split, kind, patient): a dict that ``--dump`` writes and ``--from-dump`` reads."""
    runs = {t: [score(c, _tempered(model, t), crowns)
                for c in track(cases, description=f"temperature {t}", transient=True)] for t in temps}
    return {"cases": [(c.name, c.split, c.kind, patient(c)) for c in cases], "runs": runs}


def review(scored: dict, folds: int, plot: Path | None, by: str = "patient") -> None:
    """Per-tooth calibration (the chain model's temperature) and the review model
    (:class:`toothseg.doubt.ReviewModel`) on :func:`score_all`'s cases, both cross-fitted over
    their patients: each fold's temperature and review model (whose threshold comes from its own
    inner folds) fitted on the other folds and read on it; with ``plot``, the reliability diagrams.
    ``by="source"``: the folds, outer and inner, are the sources instead (each
    held out in turn, as a user's scanner is in none of them), with the rates per held-out source."""
    runs = scored["runs"]
    temps = tuple(sorted(runs))
    names, splits, kinds_, patients = (np.array(v) for v in zip(*scored["cases"]))
    n_cases = len(names)
    groups = patients if by == "patient" else np.array([p.split("/")[0] for p in patients])
    folds = folds if by == "patient" else len(set(groups))
    fold = group_folds(groups, folds)
    print("| temperature | per-tooth NLL, all cases | teeth identified | whole | extraction | partial |\n"
          "|---|---|---|---|---|---|")
    for t in temps:
        cells = []
        for kind in ("", "whole", "extraction", "partial"):
            rr = [r for r, kd in zip(runs[t], kinds_) if kd.startswith(kind)]
            cells.append(f"{sum(r['k'] for r in rr)}/{sum(r['n'] for r in rr)}")
        print(f"| {t} | {_nll(runs[t]):.4f} | {' | '.join(cells)} |")
    chosen = np.zeros(n_cases)
    rows: list[dict] = [{}] * n_cases
    p_err = np.zeros(n_cases)
    flag = np.zeros(n_cases, dtype=bool)
    for f in range(folds):
        test, train = fold == f, fold != f
        t = min(temps, key=lambda t: _nll([r for r, tr in zip(runs[t], train) if tr]))
        x = np.stack([r["signals"] for r in runs[t]])
        e = np.array([r["error"] for r in runs[t]])
        rm = ReviewModel().fit(x[train], e[train], groups[train])
        p_err[test], flag[test] = rm.predict_proba(x[test]), rm.predict(x[test])
        for i in np.flatnonzero(test):
            rows[i], chosen[i] = runs[t][i], t
    print(f"\ncross-fitted ({folds} folds over {len(set(groups))} {by}s): temperatures chosen "
          f"{sorted(set(chosen.tolist()))}, per-tooth NLL {_nll(rows):.4f} (temperature 1: {_nll(runs[1.0]):.4f})")
    err = np.array([r["error"] for r in rows])
    x = np.stack([r["signals"] for r in rows])
    base = np.array([r["conf"] < 0.995 for r in runs[1.0]])
    e1 = np.array([r["error"] for r in runs[1.0]])
    print("\n| cases | scans | with an error | flagged of those | flagged of the others |\n|---|---|---|---|---|")
    kinds = {"all": np.ones(n_cases, bool)} | {k: np.array([kd.split()[0] == k for kd in kinds_])
                                               for k in ("whole", "extraction", "partial")}
    kinds |= {s: splits == s for s in ("val", "test")}
    if by == "source":
        kinds |= {f"held-out {g}": groups == g for g in sorted(set(groups))}
    for name, m in kinds.items():
        print(f"| {name}, review model (cross-fitted) | {m.sum()} | {err[m].sum()} | {_rates(flag[m], err[m])} |")
        print(f"| {name}, chain posterior < 0.995 (before) | {m.sum()} | {e1[m].sum()} | {_rates(base[m], e1[m])} |")
    val = splits == "val"
    rm = ReviewModel().fit(x[val], err[val], groups[val])
    print(f"\nfitted on val alone, read on test: {_rates(rm.predict(x[~val]), err[~val])}")
    best_t = min(temps, key=lambda t: _nll(runs[t]))
    every = runs[best_t]
    xa, ea = np.stack([r["signals"] for r in every]), np.array([r["error"] for r in every])
    final = ReviewModel().fit(xa, ea, groups)
    print(f"\nfitted on every case (temperature {best_t}): threshold {final.threshold_:.4f}; coefficients "
          + ", ".join(f"{s} {c:+.2f}" for s, c in zip(SIGNALS, final.fit_.coef)))
    if plot is not None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(9, 4.5))
        edges = np.array([0, 0.5, 0.8, 0.9, 0.95, 0.99, 1.0 + 1e-9])
        for name, rr in (("temperature 1", runs[1.0]), ("cross-fitted temperature", rows)):
            p = np.concatenate([r["tooth_conf"] for r in rr])
            y = np.concatenate([r["tooth_ok"] for r in rr]).astype(float)
            b = np.digitize(p, edges) - 1
            keep = [i for i in range(len(edges) - 1) if (b == i).any()]
            axes[0].plot([p[b == i].mean() for i in keep], [y[b == i].mean() for i in keep], "o-", label=name)
        axes[0].set(xlabel="posterior of the tooth's number", ylabel="share right", title="teeth")
        e2 = np.array([0, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0 + 1e-9])
        b = np.digitize(p_err, e2) - 1
        keep = [i for i in range(len(e2) - 1) if (b == i).any()]
        axes[1].plot([p_err[b == i].mean() for i in keep], [err[b == i].mean() for i in keep], "o-",
                     label="review model (cross-fitted)")
        axes[1].set(xlabel="P(some tooth misnumbered)", ylabel="share with an error", title="scans")
        for ax in axes:
            ax.plot([0, 1], [0, 1], "k:", lw=1)
            ax.legend(fontsize=8)
        fig.suptitle(f"val + test and their simulated cases ({n_cases}), out of fold", fontsize=9)
        fig.tight_layout()
        fig.savefig(plot, dpi=110)
        print(f"reliability diagrams: {plot}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=Path, default=None, help="the pickle of benchmarks/numbering.py --cache")
    ap.add_argument("--crowns", type=Path, default=None, help="model folder with crowns.pt (default: bundled)")
    ap.add_argument("--arch", type=Path, default=None, help="chain model: a model folder or an arch JSON")
    ap.add_argument("--tables", nargs="+", default=["gt", "numbering", "extraction", "third", "partial"])
    ap.add_argument("--sweep", action="store_true", help="crown/type weights of the chain model")
    ap.add_argument("--crown-weight", type=float, default=None, help="set the chain model's crown weight")
    ap.add_argument("--temperature", type=float, default=None, help="set the chain model's temperature")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--partial-turns", type=int, default=None,
                    help="set toothseg.numbering._PARTIAL_TURNS (in-plane turns of a partial chain's frame)")
    ap.add_argument("--partial-prior", type=float, default=None, help="set toothseg.numbering._PARTIAL_PRIOR")
    ap.add_argument("--review", action="store_true",
                    help="per-tooth calibration (temperature) and the review model, cross-fitted over the patients "
                         "of the val + test scans and their simulated extraction and partial cases")
    ap.add_argument("--temperatures", type=float, nargs="+", default=[1.0, 2.0, 3.0, 5.0])
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--by", choices=("patient", "source"), default="patient",
                    help="--review's folds: over patients (default) or each source held out in turn")
    ap.add_argument("--plot", type=Path, default=None, help="with --review: the reliability diagrams (PNG)")
    ap.add_argument("--dump", type=Path, default=None, help="with --review: every case's scores (pickle)")
    ap.add_argument("--from-dump", type=Path, default=None, help="--review on the scores of an earlier --dump")
    args = ap.parse_args()
    numbering._PARTIAL_TURNS = numbering._PARTIAL_TURNS if args.partial_turns is None else args.partial_turns
    numbering._PARTIAL_PRIOR = numbering._PARTIAL_PRIOR if args.partial_prior is None else args.partial_prior
    if args.from_dump is not None:  # the temperatures asked for (and 1) of those scored
        scored = pickle.loads(args.from_dump.read_bytes())
        scored["runs"] = {t: r for t, r in scored["runs"].items() if t in set(args.temperatures) | {1.0}}
        review(scored, args.folds, args.plot, args.by)
        return
    if args.runs is None:
        ap.error("--runs is needed (or --from-dump)")
    cases = base_cases(pickle.loads(args.runs.read_bytes()))
    crowns = load_crown_model(args.crowns)
    if crowns is None:
        raise SystemExit("no crown network found")
    cached = CachedCrowns(crowns)
    arch = ArchModel.load(args.arch) if args.arch and args.arch.suffix == ".json" else load_arch_model(args.arch)
    arch.crown_weight = arch.crown_weight if args.crown_weight is None else args.crown_weight
    arch.temperature = arch.temperature if args.temperature is None else args.temperature
    variants = {"face types": (arch, None), "face types + crowns": (arch, cached)}
    if args.sweep:
        variants = {"face types": (arch, None)}
        for tw in (1.0, 0.5, 0.0):
            for cw in (0.5, 1.0, 2.0):
                m = ArchModel.load(args.arch) if args.arch and args.arch.suffix == ".json" else load_arch_model(args.arch)
                m.type_weight, m.crown_weight = tw, cw
                variants[f"type {tw} crown {cw}"] = (m, cached)
    if args.review:
        rng = np.random.default_rng(args.seed)
        every = cases + [e for c in cases for t in (4, 5) if (e := extraction_case(c, t)) is not None]
        every += [p for c in cases for p in partial_cases(c, rng)]
        scored = score_all(every, arch, cached, tuple(sorted(set(args.temperatures) | {1.0})))
        if args.dump is not None:
            args.dump.write_bytes(pickle.dumps(scored))
        review(scored, args.folds, args.plot, args.by)
        return
    if "gt" in args.tables:
        table_gt(cases, crowns)
    if "numbering" in args.tables:
        print("\n### whole scans\n")
        table(cases, variants, lambda c: f"{c.split} {c.source}")
    if "extraction" in args.tables:
        ext = [e for c in cases for t in (4, 5) if (e := extraction_case(c, t)) is not None]
        print("\n### simulated extraction cases\n")
        table(ext, variants, lambda c: f"{c.split} {c.kind}")
    if "third" in args.tables:
        third = [c for c in cases if np.any(c.gt % 10 == 8)]
        print("\n### scans with third molars\n")
        table(third, variants, lambda c: c.split)
    if "partial" in args.tables:
        rng = np.random.default_rng(args.seed)
        part = [p for c in cases for p in partial_cases(c, rng)]
        print("\n### partial arches (numbering stage)\n")
        table(part, variants, lambda c: c.kind)


if __name__ == "__main__":
    main()
