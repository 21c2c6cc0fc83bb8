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
"""

from __future__ import annotations

import argparse
import pickle
from collections import defaultdict
from pathlib import Path

import numpy as np
from rich.progress import track
from scipy.spatial.transform import Rotation

from toothseg.data import SharedDataset, find_shared_data
from toothseg.errors import InputError
from toothseg.fdi import is_left
from toothseg.mesh import Mesh
from toothseg.metrics import tooth_overlaps
from toothseg.pipeline import Segmenter
from toothseg.synth.partial import PARTIAL_KINDS, crop_teeth, partial_teeth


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
                n = int(rng.integers(2, min(8, len(teeth)) + 1))
                start = int(rng.integers(len(teeth) - n + 1))
                yield kind, f"run {start}+{n}", partial_teeth(kind, teeth, start=start, length=n)
        else:
            for left in ((False, True) if kind != "anterior" else (False,)):
                yield kind, f"{kind}{' left' if left else ''}", partial_teeth(kind, teeth, left)


def _area_agree(mesh: Mesh, a: np.ndarray, b: np.ndarray) -> float:
    """Share of the area where two face masks agree."""
    return float(mesh.face_areas[a == b].sum() / mesh.area)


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
    ap.add_argument("--dump", type=Path, default=None,
                    help="every crop's result (identification, flag, the review model's signals) as a pickle")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    seg = Segmenter(model=args.model, crowns=False if args.no_crowns else None)
    items = list(SharedDataset(find_shared_data(), split=args.splits, source=args.sources))[:args.limit]
    jobs = [(item, kind, what, keep) for item in items
            for kind, what, keep in crops_of(np.unique(item.labels[item.labels > 0]), args.kinds, args.runs, rng)
            if len(keep) >= 2]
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
