"""The crown network (toothseg.crowns) and what it changes in the numbering (issue [crowns]).

Works on the recorded pipeline runs of ``benchmarks/numbering.py --cache RUNS.pkl`` (the
networks' mesh, its tooth instances, the type probabilities and the geometric jaw prior of each
val/test scan), so that every table here numbers the same instances with and without the crown
network:

* ``gt``: the crown network on the ground-truth crowns (accuracy of FDI class, type, jaw, side;
  the confusion of 4↔5, 6↔7, 7↔8) and on the predicted instances (each matched to the
  ground-truth tooth it mostly covers);
* ``numbering``: FDI identification and review flags, face types only against face types and crowns;
  ``--sweep`` tries crown/type weights (choose on val, read test);
* ``extraction``: simulated extraction cases: both first (or both second) premolars of a jaw
  removed and the space closed (the teeth in front of them moved back, −y, by the removed
  teeth's mean mesiodistal width);
* ``third``: the scans with third molars;
* ``partial``: partial arches cut from every scan at the numbering stage (each quadrant, the
  anterior segment 13–23 / 33–43, each posterior segment 4–7(8)), turned by a random angle about
  the occlusal axis and moved; ``needs_review`` recall and false alarms over all cases.

    nice .venv/bin/python benchmarks/crowns.py --runs /work/cache/numbering-valtest.pkl \\
        [--crowns MODEL_DIR] [--arch DIR_OR_JSON] [--tables gt numbering extraction third partial] [--sweep]
"""

from __future__ import annotations

import argparse
import pickle
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toothseg.crowns import CROWN_FDI, CrownClassifier, crown_class, crown_pools, load_crown_model, plain_cloud
from toothseg.fdi import tooth_type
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
    return {"n": len(ok), "k": sum(ok), "conf": num.confidence, "review": num.needs_review,
            "error": sum(ok) < len(ok), "tooth_conf": num.tooth_confidence.tolist(), "tooth_ok": right}


def _row(rows: list[dict]) -> str:
    k, n = sum(r["k"] for r in rows), sum(r["n"] for r in rows)
    err = [r for r in rows if r["error"]]
    fine = [r for r in rows if not r["error"]]
    rec = sum(r["review"] for r in err) / max(len(err), 1)
    fa = sum(r["review"] for r in fine) / max(len(fine), 1)
    return (f"{len(rows)} | {k}/{n} = {100 * k / max(n, 1):.1f} % | {len(err)} | {100 * rec:.0f} % | "
            f"{100 * fa:.0f} %")


def table(cases: list[Case], variants: dict[str, tuple[ArchModel, object]], key) -> None:
    """Identification and flags per group (``key(case)``) for each variant."""
    print("| group | variant | scans | teeth identified | scans with an error | flagged of those | flagged of the others |")
    print("|---|---|---|---|---|---|---|")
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


def calibrate(cases: list[Case], model: ArchModel, crowns, plot: Path | None) -> None:
    """The chain model's temperature fitted on the val cases (least negative log-likelihood of the
    per-tooth posteriors), the review threshold chosen there (the highest share of scans with an
    error flagged, at most 10 % of the others; ties: fewest false alarms), both read on test; with
    ``plot``, the reliability diagram of test's per-tooth posteriors before and after."""
    val = [c for c in cases if c.split == "val"]
    test = [c for c in cases if c.split == "test"]
    temps = (1.0, 2.0, 3.0, 5.0, 8.0)

    def tempered(t: float) -> ArchModel:
        m = ArchModel(**(model.params() | {"temperature": t}))
        m.stats_ = model.stats_
        return m

    def nll(rows: list[dict]) -> float:
        p = np.clip(np.concatenate([r["tooth_conf"] for r in rows]), 1e-6, 1 - 1e-6)
        y = np.concatenate([r["tooth_ok"] for r in rows]).astype(bool)
        return float(-np.mean(np.where(y, np.log(p), np.log1p(-p))))

    runs = {t: [score(c, tempered(t), crowns) for c in val] for t in temps}
    for t in temps:
        print(f"temperature {t}: val per-tooth NLL {nll(runs[t]):.4f}")
    best = min(temps, key=lambda t: nll(runs[t]))
    rows = runs[best]
    conf = np.array([r["conf"] for r in rows])
    err = np.array([r["error"] for r in rows])
    cands = np.unique(np.r_[conf, 1.0 + 1e-9])
    def rates(th: float, cf: np.ndarray, er: np.ndarray) -> tuple[float, float]:
        flag = cf < th
        return flag[er].mean() if er.any() else 1.0, flag[~er].mean() if (~er).any() else 0.0
    ok = [(rates(th, conf, err), th) for th in cands if rates(th, conf, err)[1] <= 0.10]
    (rec, fa), th = max(ok, key=lambda x: (x[0][0], -x[0][1]))
    print(f"\nchosen on val: temperature {best}, review threshold {th:.4f} "
          f"(val: {100 * rec:.0f} % of {err.sum()} scans with an error flagged, {100 * fa:.0f} % of {(~err).sum()} others)")
    trow = [score(c, tempered(best), crowns) for c in test]
    tc, te = np.array([r["conf"] for r in trow]), np.array([r["error"] for r in trow])
    rec, fa = rates(th, tc, te)
    print(f"test: {100 * rec:.0f} % of {te.sum()} scans with an error flagged, {100 * fa:.0f} % of {(~te).sum()} others")
    if plot is not None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        for t, rr in ((1.0, [score(c, tempered(1.0), crowns) for c in test]), (best, trow)):
            p = np.concatenate([r["tooth_conf"] for r in rr])
            y = np.concatenate([r["tooth_ok"] for r in rr]).astype(float)
            edges = np.array([0, 0.5, 0.8, 0.9, 0.95, 0.99, 1.0 + 1e-9])
            b = np.digitize(p, edges) - 1
            xs = [p[b == i].mean() for i in range(len(edges) - 1) if (b == i).any()]
            ys = [y[b == i].mean() for i in range(len(edges) - 1) if (b == i).any()]
            ax.plot(xs, ys, "o-", label=f"temperature {t}")
        ax.plot([0, 1], [0, 1], "k:", lw=1)
        ax.set_xlabel("posterior of the tooth's number")
        ax.set_ylabel("share right")
        ax.set_title("test teeth (simulated cases included)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(plot, dpi=110)
        print(f"reliability diagram: {plot}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=Path, required=True, help="the pickle of benchmarks/numbering.py --cache")
    ap.add_argument("--crowns", type=Path, default=None, help="model folder with crowns.pt (default: bundled)")
    ap.add_argument("--arch", type=Path, default=None, help="chain model: a model folder or an arch JSON")
    ap.add_argument("--tables", nargs="+", default=["gt", "numbering", "extraction", "third", "partial"])
    ap.add_argument("--sweep", action="store_true", help="crown/type weights of the chain model")
    ap.add_argument("--crown-weight", type=float, default=None, help="set the chain model's crown weight")
    ap.add_argument("--temperature", type=float, default=None, help="set the chain model's temperature")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calibrate", action="store_true",
                    help="fit the chain model's temperature and the review threshold on val (whole, extraction and "
                         "partial cases), read them on test")
    ap.add_argument("--plot", type=Path, default=None, help="with --calibrate: the reliability diagram (PNG)")
    args = ap.parse_args()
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
    if args.calibrate:
        rng = np.random.default_rng(args.seed)
        every = cases + [e for c in cases for t in (4, 5) if (e := extraction_case(c, t)) is not None]
        every += [p for c in cases for p in partial_cases(c, rng)]
        calibrate(every, arch, cached, args.plot)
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
