"""Partial arches: crops of the val/test scans, randomly posed, segmented end to end; FDI
identification, jaw and side per kind of crop.

A crop keeps the faces of the chosen ground-truth teeth plus the gingiva within ``--margin`` mm
of them (:func:`toothseg.synth.partial.crop_teeth`), as a clinic's partial scan for a crown or a bridge
(kinds: :mod:`toothseg.synth.partial`): ``quadrant`` (each side), ``anterior`` (canine to canine),
``posterior`` (each side's premolars and molars), ``quadrant+2`` (each side and the other side's
incisors) and ``run`` (``--runs`` short runs of 2..8 neighbouring teeth per scan, drawn with the seed).

Every crop is moved by a random rigid motion (seeded) before it is segmented; crops with fewer
than 2 teeth or under 1000 faces are skipped. Refused crops are counted and listed. "side right" counts
the crops whose teeth all lie on one side and come out on that side (a tooth's number names its side).

    nice .venv/bin/python benchmarks/partial.py [--splits val test] [--sources SRC] [--limit N] [--margin 3]
        [--model DIR] [--kinds K ...] [--runs 2] [--no-crowns] [--dump PKL]

``--crown-network``: instead, the crown network alone on the ground-truth crowns of every crop, each crop in its
own canonical frame (its chain's ends and frame its own), against the same crowns read in the whole scan's frame.
"""

from __future__ import annotations

import argparse
import pickle
from collections import defaultdict
from pathlib import Path

import numpy as np
from rich.progress import track
from scipy.spatial.transform import Rotation

from toothseg.crowns import CROWN_FDI, crown_class, load_crown_model
from toothseg.data import SharedDataset, find_shared_data
from toothseg.errors import InputError
from toothseg.fdi import is_left
from toothseg.mesh import Mesh
from toothseg.metrics import tooth_overlaps
from toothseg.orient import canonical_frame
from toothseg.pipeline import Segmenter
from toothseg.teeth import arch_order
from toothseg.synth.partial import PARTIAL_KINDS, crop_teeth, partial_teeth, random_run


def random_pose(mesh: Mesh, rng: np.random.Generator) -> Mesh:
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    m[:3, 3] = rng.uniform(-50, 50, 3)
    return mesh.transformed(m)


def crops_of(teeth: np.ndarray, kinds: list[str], runs: int, rng: np.random.Generator):
    """``(kind, label, keep)`` of every crop of a jaw with ``teeth``."""
    for kind in kinds:
        if kind == "run":
            for _ in range(runs):
                start, n = random_run(len(teeth), rng)
                yield kind, f"run {start}+{n}", partial_teeth(kind, teeth, start=start, length=n)
        else:
            for left in ((False, True) if kind != "anterior" else (False,)):
                yield kind, f"{kind}{' left' if left else ''}", partial_teeth(kind, teeth, left)


def _area_agree(mesh: Mesh, a: np.ndarray, b: np.ndarray) -> float:
    """Share of the area where two face masks agree."""
    return float(mesh.face_areas[a == b].sum() / mesh.area)


def crown_readings(crowns, mesh: Mesh, labels: np.ndarray) -> dict[int, int]:
    """FDI number → the crown network's top class for each ground-truth crown of ``mesh`` in its own frame, the
    chain read in the direction whose crowns the network is surer of (a crop's chain may run either way, and
    the numbering scores both)."""
    canon = canonical_frame(mesh, accept_round=True).apply(mesh)
    lab = np.where(crown_class(labels) > 0, labels, 0)
    ids, cent = arch_order(canon, lab)
    ways = [crowns.predict_proba(canon, lab, i, c) for i, c in ((ids, cent), (ids[::-1], cent[::-1]))]
    ways[1] = ways[1][::-1]
    p = max(ways, key=lambda w: float(np.log(w.max(1) + 1e-9).sum()))
    return dict(zip(ids.tolist(), CROWN_FDI[p.argmax(1)].tolist()))


def crown_network_table(jobs: list, model: str | None, margin: float) -> None:
    """The crown network on every crop's ground-truth crowns against the same crowns in the whole scan."""
    crowns = load_crown_model(model, inference=True)
    whole: dict[str, dict[int, int]] = {}
    rows = defaultdict(lambda: np.zeros(4, dtype=np.int64))  # crown right in crop, in whole, jaw right, crowns
    for item, kind, _, keep in track(jobs, description=f"{len(jobs)} crops, crown network"):
        if item.name not in whole:
            whole[item.name] = crown_readings(crowns, item.mesh, item.labels)
        mesh, labels = crop_teeth(item.mesh, item.labels, keep, margin)
        if mesh.n_faces < 1000:
            continue
        part = crown_readings(crowns, mesh, labels)
        for t, p in part.items():
            rows[kind] += [p == t, whole[item.name].get(t) == t, (p // 10 <= 2) == (t // 10 <= 2), 1]
    print("| crop | crowns | FDI class in the crop's frame | the same crowns in the whole scan | jaw in the crop |\n"
          "|---|---|---|---|---|")
    for kind, (k, kw, kj, n) in [*rows.items(), ("all", sum(rows.values()))]:
        print(f"| {kind} | {n} | {k / n:.3f} | {kw / n:.3f} | {kj / n:.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--splits", nargs="+", default=["val", "test"])
    ap.add_argument("--sources", nargs="+", default=None, help="these manifest sources only (source transfer)")
    ap.add_argument("--limit", type=int, default=None, help="the first N scans of the splits")
    ap.add_argument("--margin", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs", type=int, default=2, help="short runs of 2-8 teeth per scan")
    ap.add_argument("--no-crowns", action="store_true", help="number without the crown network")
    ap.add_argument("--model", default=None, help="a model directory (default: the bundled model)")
    ap.add_argument("--kinds", nargs="+", choices=PARTIAL_KINDS, default=list(PARTIAL_KINDS))
    ap.add_argument("--crown-network", action="store_true",
                    help="the crown network alone on the crops' ground-truth crowns (no segmentation)")
    ap.add_argument("--dump", type=Path, default=None,
                    help="every crop's result (identification, flag, the review model's signals) as a pickle")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    seg = Segmenter(model=args.model, crowns=False if args.no_crowns else None)
    items = list(SharedDataset(find_shared_data(), split=args.splits, source=args.sources))[:args.limit]
    jobs = [(item, kind, what, keep) for item in items
            for kind, what, keep in crops_of(np.unique(item.labels[item.labels > 0]), args.kinds, args.runs, rng)
            if len(keep) >= 2]
    if args.crown_network:
        crown_network_table(jobs, args.model, args.margin)
        return
    rows, refused = defaultdict(list), defaultdict(list)
    for item, kind, what, keep in track(jobs, description=f"{len(jobs)} crops"):
        mesh, labels = crop_teeth(item.mesh, item.labels, keep, args.margin)
        if mesh.n_faces < 1000:
            continue
        try:
            res = seg.segment(random_pose(mesh, rng))
        except InputError as e:
            refused[kind].append(f"{item.name} {what}: {e}")
            continue
        gt = [t for t in tooth_overlaps(mesh, res.labels, labels).values() if t["in_gt"]]
        k = sum(bool(t["identified"]) for t in gt)
        found = np.array(res.teeth, dtype=np.int64)
        one_side = len(set(is_left(keep).tolist())) == 1
        rows[kind].append({"name": item.name, "what": what, "source": item.source, "k": k, "n": len(gt),
                           "jaw_ok": res.jaw == item.jaw,
                           "side_ok": (bool(one_side and len(found) and (is_left(found) == is_left(keep[:1])).all())
                                       if one_side else None),
                           "teeth_acc": _area_agree(mesh, res.labels > 0, labels > 0),
                           "flag": res.needs_review, "doubt": res.doubt, "signals": res.doubt_signals,
                           "error": k < len(gt)})
    if args.dump is not None:
        args.dump.write_bytes(pickle.dumps({"rows": dict(rows), "refused": dict(refused)}))
    print(f"| crop | crops | refused | FDI identification, pooled | jaw right | side right | teeth/gingiva area | "
          f"flagged: with an error / others |  (margin {args.margin} mm)")
    print("|---|---|---|---|---|---|---|---|")
    for kind in [*args.kinds, "all"]:
        rr = [r for rs in rows.values() for r in rs] if kind == "all" else rows[kind]
        nref = sum(map(len, refused.values())) if kind == "all" else len(refused[kind])
        k, n = sum(r["k"] for r in rr), sum(r["n"] for r in rr)
        err = [r for r in rr if r["error"]]
        sided = [r["side_ok"] for r in rr if r["side_ok"] is not None]
        print(f"| {kind} | {len(rr) + nref} | {nref} | {k}/{n} = {k / max(n, 1):.4f} | "
              f"{sum(r['jaw_ok'] for r in rr)}/{len(rr)} | {sum(sided)}/{len(sided)} | "
              f"{np.mean([r['teeth_acc'] for r in rr] or [0]):.4f} | "
              f"{sum(r['flag'] for r in err)}/{len(err)} / {sum(r['flag'] for r in rr if not r['error'])}/"
              f"{len(rr) - len(err)} |")
    for lines in refused.values():
        for line in lines:
            print("refused:", line)


if __name__ == "__main__":
    main()
