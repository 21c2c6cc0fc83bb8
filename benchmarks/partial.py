"""Partial arches: crops of the val/test scans, randomly posed, segmented
end to end with the bundled model; FDI identification per kind of crop.

A crop keeps the faces of the chosen ground-truth teeth plus the gingiva within ``--margin`` mm
of them (face centroids, nearest tooth face), as a clinic's partial scan for a crown or a bridge:

* ``quadrant``: one side's teeth (1..8, patient's right and left in turn);
* ``anterior``: canine to canine (13..23 / 33..43);
* ``posterior``: one side's premolars and molars (4..8);
* ``quadrant+2``: one side's teeth and the other side's two incisors.

Every crop is moved by a random rigid motion (seeded) before it is segmented; crops with fewer
than 2 teeth or under 1000 faces are skipped. Refused crops are counted and listed.

    nice .venv/bin/python benchmarks/partial.py [--splits val test] [--limit N] [--margin 3] [--no-crowns] [--dump PKL]
"""

from __future__ import annotations

import argparse
import pickle
from collections import defaultdict
from pathlib import Path

import numpy as np
from rich.progress import track
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from toothseg.data import SharedDataset, find_shared_data
from toothseg.errors import InputError
from toothseg.fdi import is_left, tooth_type
from toothseg.mesh import Mesh
from toothseg.metrics import tooth_overlaps
from toothseg.pipeline import Segmenter

KINDS = {
    "quadrant": lambda t, left, side: (left == side),
    "anterior": lambda t, left, side: (t <= 3),
    "posterior": lambda t, left, side: (left == side) & (t >= 4),
    "quadrant+2": lambda t, left, side: (left == side) | (t <= 2),
}


def crop(mesh: Mesh, labels: np.ndarray, keep_teeth: np.ndarray, margin: float) -> tuple[Mesh, np.ndarray]:
    """The faces of ``keep_teeth`` (FDI numbers) and the gingiva within ``margin`` mm of them."""
    c = mesh.face_centroids
    tooth = np.isin(labels, keep_teeth)
    d = cKDTree(c[tooth]).query(c, distance_upper_bound=margin)[0]
    sub, idx = mesh.submesh(tooth | ((labels == 0) & (d <= margin)))
    return sub, labels[idx]


def random_pose(mesh: Mesh, rng: np.random.Generator) -> Mesh:
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    m[:3, 3] = rng.uniform(-50, 50, 3)
    return mesh.transformed(m)


def _area_agree(mesh: Mesh, a: np.ndarray, b: np.ndarray) -> float:
    """Share of the area where two face masks agree."""
    return float(mesh.face_areas[a == b].sum() / mesh.area)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--splits", nargs="+", default=["val", "test"])
    ap.add_argument("--limit", type=int, default=None, help="scans (of each jaw: the first N of the splits)")
    ap.add_argument("--margin", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-crowns", action="store_true", help="number without the crown network")
    ap.add_argument("--model", default=None, help="a model directory (default: the bundled model)")
    ap.add_argument("--kinds", nargs="+", choices=list(KINDS), default=list(KINDS))
    ap.add_argument("--dump", type=Path, default=None,
                    help="every crop's result (identification, flag, the review model's signals) as a pickle")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    seg = Segmenter(model=args.model, crowns=False if args.no_crowns else None)
    items = list(SharedDataset(find_shared_data(), split=args.splits))[:args.limit]
    jobs = []
    for item in items:
        teeth = np.unique(item.labels[item.labels > 0])
        for kind, rule in ((k, KINDS[k]) for k in args.kinds):
            for side in ((False, True) if kind != "anterior" else (False,)):
                keep = teeth[rule(tooth_type(teeth), is_left(teeth), side)]
                if len(keep) >= 2:
                    jobs.append((item, kind, side, keep))
    rows, refused = defaultdict(list), defaultdict(list)
    for item, kind, side, keep in track(jobs, description=f"{len(jobs)} crops"):
        mesh, labels = crop(item.mesh, item.labels, keep, args.margin)
        if mesh.n_faces < 1000:
            continue
        try:
            res = seg.segment(random_pose(mesh, rng))
        except InputError as e:
            refused[kind].append(f"{item.name} {kind}{' left' if side else ''}: {e}")
            continue
        gt = [t for t in tooth_overlaps(mesh, res.labels, labels).values() if t["in_gt"]]
        rows[kind].append({"name": item.name, "side": side, "k": sum(bool(t["identified"]) for t in gt), "n": len(gt),
                           "jaw_ok": res.jaw == item.jaw, "teeth_acc": _area_agree(mesh, res.labels > 0, labels > 0),
                           "flag": res.needs_review, "signals": res.doubt_signals,
                           "error": sum(bool(t["identified"]) for t in gt) < len(gt)})
    if args.dump is not None:
        args.dump.write_bytes(pickle.dumps({"rows": dict(rows), "refused": dict(refused)}))
    print(f"| crop | crops | refused | FDI identification, pooled | jaw right | teeth/gingiva area | flagged for review | "
          f"flagged of the crops with an error | of the others |  (margin {args.margin} mm)")
    print("|---|---|---|---|---|---|---|---|---|")
    for kind in args.kinds:
        rr = rows[kind]
        k, n = sum(r["k"] for r in rr), sum(r["n"] for r in rr)
        err = [r for r in rr if r["k"] < r["n"]]
        print(f"| {kind} | {len(rr) + len(refused[kind])} | {len(refused[kind])} | {k}/{n} = {k / max(n, 1):.4f} | "
              f"{sum(r['jaw_ok'] for r in rr)}/{len(rr)} | {np.mean([r['teeth_acc'] for r in rr] or [0]):.4f} | "
              f"{sum(r['flag'] for r in rr)}/{len(rr)} | "
              f"{sum(r['flag'] for r in err)}/{len(err)} | {sum(r['flag'] for r in rr if r['k'] == r['n'])}/"
              f"{len(rr) - len(err)} |")
    for kind, lines in refused.items():
        for line in lines:
            print("refused:", line)


if __name__ == "__main__":
    main()
