"""Speed (and a sanity check of the result) of the review edits that cut: brush and split.

Run: ``nice .venv/bin/python benchmarks/review_cut.py [--faces 250000] [--seeds 0 1 2] [--runs 7]``.

On synthetic arches (:func:`toothseg.synth.make_arch`, crowns in tight contact) of ``--faces``
faces, per seed:

- brush: 46's boundary corrupted (the tooth grown into the gingiva by ``--rings`` vertex rings
  within 3 mm of a point), a stroke of 5 faces in the middle of it with ``to`` = 0; the share of
  the corrupted faces given back to the gingiva;
- split: 36 and 37 merged into 36, a stroke of 10 faces along their contact, ``to`` = 37; the IoU
  of both parts with the true teeth;
- renumber (a lookup table, for scale).

Times are of :func:`toothseg.review.edits.apply_edit` as the app calls it: ``cold`` is the first
edit on a mesh just loaded (its derived arrays not computed yet), then the median (and max) of
``--runs`` more on the same mesh (the app keeps the meshes of the scans in use in memory).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

from toothseg.mesh import Mesh
from toothseg.review.edits import apply_edit
from toothseg.synth import make_arch


def _timed(mesh_vf: tuple[np.ndarray, np.ndarray], labels: np.ndarray, jaw: str, edit: dict, runs: int,
           conf: np.ndarray) -> tuple[float, float, float, np.ndarray]:
    """(cold s, median warm s, max warm s, result) of ``runs + 1`` calls of one edit."""
    mesh = Mesh(*mesh_vf)  # a fresh mesh: nothing cached, as just read from STEM.ply
    times = []
    for _ in range(runs + 1):
        t0 = time.perf_counter()
        new, _ = apply_edit(mesh, labels, jaw, edit, conf)
        times.append(time.perf_counter() - t0)
    return times[0], float(np.median(times[1:])), max(times[1:]), new


def _corrupt(mesh: Mesh, gt: np.ndarray, tooth: int, rings: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(corrupted faces, 5-face stroke): ``tooth`` grown by ``rings`` into the gingiva near one point."""
    vf = mesh.vertex_face_matrix
    grown = gt == tooth
    for _ in range(rings):
        grown = (vf.T @ ((vf @ grown.astype(float)) > 0).astype(float)) > 0
    strip = grown & (gt == 0)
    c = mesh.face_centroids
    dist = np.linalg.norm(c - c[np.flatnonzero(strip)[strip.sum() // 3]], axis=1)
    corrupt = strip & (dist < radius)
    ci = np.flatnonzero(corrupt)
    return corrupt, ci[np.argsort(dist[ci])[:5]]


def _contact_stroke(mesh: Mesh, gt: np.ndarray, x: int, y: int, n: int = 10) -> np.ndarray:
    c = mesh.face_centroids
    fx = np.flatnonzero(gt == x)
    near = fx[cKDTree(c[gt == y]).query(c[fx])[0] < 1.0]
    return near[np.linspace(0, len(near) - 1, n).astype(int)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=250_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--rings", type=int, default=10)
    args = ap.parse_args()
    print(f"{'seed':>4} {'faces':>7} {'edit':<8} {'cold s':>7} {'median s':>8} {'max s':>6}  result")
    medians: dict[str, list[float]] = {"brush": [], "split": [], "renumber": []}
    for seed in args.seeds:
        a = make_arch("lower", n_faces=args.faces, seed=seed, contact=1.0)
        mesh, gt = a.mesh, a.labels
        vf = (np.array(mesh.vertices), np.array(mesh.faces))
        conf = np.full(mesh.n_faces, 0.99)

        corrupt, stroke = _corrupt(mesh, gt, 46, args.rings, 3.0)
        labels = np.where(corrupt, 46, gt)
        cold, med, mx, new = _timed(vf, labels, "lower", {"op": "brush", "faces": stroke.tolist(), "to": 0},
                                    args.runs, conf)
        medians["brush"].append(med)
        print(f"{seed:>4} {mesh.n_faces:>7} {'brush':<8} {cold:>7.3f} {med:>8.3f} {mx:>6.3f}  "
              f"{(new[corrupt] == 0).mean():.1%} of {corrupt.sum()} corrupted faces back to gingiva, "
              f"{int(((new != labels) & ~corrupt).sum())} other faces changed")

        merged = np.where(gt == 37, 36, gt)
        edit = {"op": "split", "tooth": 36, "stroke": _contact_stroke(mesh, gt, 36, 37).tolist(), "to": 37}
        cold, med, mx, new = _timed(vf, merged, "lower", edit, args.runs, conf)
        medians["split"].append(med)
        iou = [((new == t) & (gt == t)).sum() / ((new == t) | (gt == t)).sum() for t in (36, 37)]
        print(f"{seed:>4} {mesh.n_faces:>7} {'split':<8} {cold:>7.3f} {med:>8.3f} {mx:>6.3f}  "
              f"IoU 36 {iou[0]:.3f}, 37 {iou[1]:.3f} ({(merged == 36).sum()} faces cut)")

        cold, med, mx, _ = _timed(vf, gt, "lower", {"op": "renumber", "tooth": 37, "to": 38}, args.runs, conf)
        medians["renumber"].append(med)
        print(f"{seed:>4} {mesh.n_faces:>7} {'renumber':<8} {cold:>7.3f} {med:>8.3f} {mx:>6.3f}")
    print("median over seeds of the per-seed medians: "
          + ", ".join(f"{k} {np.median(v):.3f} s" for k, v in medians.items()))


if __name__ == "__main__":
    main()
