"""How the 3DTeethSeg'22 challenge metrics behave on real scans (``toothseg.metrics.challenge_metrics``).

Run: ``nice .venv/bin/python benchmarks/challenge_metrics.py [--every 25]`` (reads ``../shared/data``;
about a minute on 2 cores).

1. Tooth size as the challenge's evaluation script defines it (per axis, ``sqrt(sum_i (c - p_i)^2)``
   over the tooth's vertices) against the per-axis bounding-box extent, over the GT teeth of every
   ``--every``-th file of the sorted manifest (vertex labels from :func:`toothseg.labels.face_to_vertex`),
   and what one missed tooth costs in the TLA sum (``5 * ||size||``).
2. Resolution dependence: ``ios3d/001_lower.ply`` with its highest-numbered tooth set to gingiva,
   scored against its ground truth as it is and after 1 and 2 midpoint 1-to-4 subdivisions (labels
   following the faces); plus the time of ``toothseg.metrics.evaluate`` on the finest mesh.

(The check that ``challenge_metrics`` computes the challenge's formulas is
``tests/test_metrics.py``, cases worked out by hand.)
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from toothseg.data import find_shared_data, read_manifest
from toothseg.io import read_scan
from toothseg.labels import face_to_vertex
from toothseg.metrics import challenge_metrics, evaluate
from toothseg.simplify import subdivide


def tooth_sizes(root, files: list[str]) -> None:
    sizes, extents, counts = [], [], []
    for f in files:
        scan = read_scan(root / f)
        vl = face_to_vertex(scan.mesh, scan.face_labels)
        v = scan.mesh.vertices
        for t in np.unique(vl[vl > 0]):
            p = v[vl == t]
            sizes.append(np.sqrt(((p - p.mean(axis=0)) ** 2).sum(axis=0)))
            extents.append(p.max(axis=0) - p.min(axis=0))
            counts.append(len(p))
    s, e = np.array(sizes), np.array(extents)
    norm = np.linalg.norm(s, axis=1)
    print(f"tooth size over {len(files)} scans ({', '.join(files)}): {len(s)} GT teeth, "
          f"median {np.median(counts):.0f} vertices each")
    print(f"  challenge size, median per axis {np.round(np.median(s, axis=0), 1)} mm, median norm {np.median(norm):.1f} mm")
    print(f"  bounding-box extent, median per axis {np.round(np.median(e, axis=0), 1)} mm")
    print(f"  one missed tooth adds 5 * ||size|| = {5 * np.median(norm):.0f} (median) to the TLA sum")


def resolution(root, name: str = "ios3d/001_lower.ply") -> None:
    scan = read_scan(root / name)
    gt = scan.face_labels
    pred = np.where(gt == gt.max(), 0, gt)
    print(f"{name}, tooth {gt.max()} set to gingiva in the prediction:")
    for times in (0, 1, 2):
        mesh, (g, p) = subdivide(scan.mesh, times)[0], (np.repeat(gt, 4**times), np.repeat(pred, 4**times))
        r = challenge_metrics(mesh, p, g)
        print(f"  {mesh.n_faces:7d} faces: tla {r['tla']:.1f}, tla_score {r['tla_score']:.3g}, tsa {r['tsa']:.4f}, "
              f"tir {r['tir']:.3f}, tir_all_gt {r['tir_all_gt']:.3f}")
    t = time.perf_counter()
    evaluate(mesh, p, g)
    print(f"  evaluate on the {mesh.n_faces}-face mesh: {time.perf_counter() - t:.1f} s "
          "(including its first face-adjacency build)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--every", type=int, default=25, help="every N-th file of the sorted manifest")
    args = ap.parse_args()
    root = find_shared_data()
    if root is None:
        raise SystemExit("../shared/data not present")
    files = sorted(e.file for e in read_manifest(root))[:: args.every]
    tooth_sizes(root, files)
    resolution(root)


if __name__ == "__main__":
    main()
