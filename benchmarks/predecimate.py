"""Accuracy and time of the QEM pre-decimation of large scans.

On synthetic arches with exact labels (:func:`toothseg.synth.make_arch`, ``--arches`` as
``JAW:FACES:SEED``), :meth:`toothseg.pipeline.Segmenter.segment` runs once per ``--ratios`` value
(``0`` = pre-decimation off, the labels of before; else :class:`toothseg.simplify.Simplifier`'s
``pre_decimate``), all in one process after one uncounted warm-up call (model loading, numba
caches). Per scan and setting: area-weighted face accuracy and teeth/gingiva accuracy (Eq. 12),
identified teeth (:func:`toothseg.metrics.tooth_overlaps`), the faces the regions ran on, and the
seconds per stage; then the medians per size and setting, as Markdown for docs/RESULTS.md. Peak
memory and the paired whole-command ratio are benchmarks/speed.py's.

``--frames N`` instead compares, in ``N`` seeded random rigid poses of each arch, the canonical
frame found on the whole scan with the one found on its pre-decimated mesh (which the pipeline
uses): the angle between the two rotations, the largest and mean displacement of the scan's
vertices between the two frames, and the seconds of each way.

Run: ``nice .venv/bin/python benchmarks/predecimate.py [--arches upper:213000:0 lower:213000:1 ...]
[--ratios 0 4 3] [--frames 2]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

from toothseg.metrics import evaluate
from toothseg.orient import canonical_frame
from toothseg.pipeline import Segmenter
from toothseg.simplify import Simplifier
from toothseg.synth import make_arch

STAGES = ("orient", "simplify", "features", "networks", "graphcut", "crowns", "numbering", "backproject", "refine")
ARCHES = ("upper:213000:0", "lower:213000:1", "upper:213000:2", "lower:400000:3", "upper:400000:4")


def run_one(mesh, gt: np.ndarray, ratio: float) -> dict:
    """One :meth:`Segmenter.segment` call with ``pre_decimate = ratio`` (0: off) and its scores."""
    pre = ratio or None
    t = time.perf_counter()
    seg = Segmenter(pre_decimate=pre).segment(mesh)
    total = time.perf_counter() - t
    ev = evaluate(mesh, seg.labels, gt)
    return {"accuracy": ev["accuracy"], "teeth_gingiva": ev["teeth_gingiva_accuracy"],
            "identified": round(ev["identification_rate"] * ev["n_gt_teeth"]), "n_gt": ev["n_gt_teeth"],
            "regions_faces": Simplifier(pre_decimate=pre).pre_decimated(mesh).n_faces,
            "total": total, **seg.timings}


def compare_frames(spec: str, poses: int) -> None:
    """Print, per seeded pose of the ``JAW:FACES:SEED`` arch, the whole scan's frame against its
    pre-decimated mesh's (default :class:`Simplifier`)."""
    jaw, n, seed = spec.split(":")
    arch = make_arch(jaw, int(n), seed=int(seed))
    for pose in range(poses):
        m = np.eye(4)
        m[:3, :3] = Rotation.random(random_state=100 * int(seed) + pose).as_matrix()
        m[:3, 3] = [30.0, -20.0, 10.0]
        mesh = arch.mesh.transformed(m)
        t0 = time.perf_counter()
        whole = canonical_frame(mesh)
        t1 = time.perf_counter()
        coarse = Simplifier().pre_decimated(mesh)
        t2 = time.perf_counter()
        pre = canonical_frame(coarse)
        t3 = time.perf_counter()
        r = whole.rotation @ pre.rotation.T
        angle = np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))
        d = np.linalg.norm(whole.apply_points(mesh.vertices) - pre.apply_points(mesh.vertices), axis=1)
        print(f"| {jaw} seed {seed} | {arch.mesh.n_faces:,} | {pose} | {angle:.3f} | {d.max():.3f} | {d.mean():.3f} | "
              f"{t1 - t0:.2f} | {t2 - t1:.2f} + {t3 - t2:.2f} |", flush=True)


def _name(ratio: float) -> str:
    return "off" if not ratio else f"{ratio:g} ×"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arches", nargs="*", default=list(ARCHES), help="JAW:FACES:SEED")
    ap.add_argument("--ratios", type=float, nargs="*", default=[0.0, 4.0, 3.0], help="pre_decimate values; 0 = off")
    ap.add_argument("--frames", type=int, default=0, help="compare the frames in this many poses instead")
    args = ap.parse_args()
    if args.frames:
        print("| arch | faces | pose | angle, ° | largest displacement, mm | mean, mm | orient whole, s | "
              "pre-decimate + orient, s |", "|---|---|---|---|---|---|---|---|", sep="\n")
        for spec in args.arches:
            compare_frames(spec, args.frames)
        return
    Segmenter().segment(make_arch("upper", 16000, seed=0).mesh)  # not counted: model, numba caches
    rows: dict[tuple[int, float], list[dict]] = {}
    print("| arch | faces | setting | regions on, faces | accuracy % | teeth/gingiva % | teeth identified | "
          "total s | simplify s | orient s |", "|---|---|---|---|---|---|---|---|---|---|", sep="\n")
    for spec in args.arches:
        jaw, n, seed = spec.split(":")
        arch = make_arch(jaw, int(n), seed=int(seed))
        for ratio in args.ratios:
            r = run_one(arch.mesh, arch.labels, ratio)
            rows.setdefault((int(n), ratio), []).append(r)
            print(f"| {jaw} seed {seed} | {arch.mesh.n_faces:,} | {_name(ratio)} | {r['regions_faces']:,} | "
                  f"{100 * r['accuracy']:.2f} | {100 * r['teeth_gingiva']:.2f} | {r['identified']}/{r['n_gt']} | "
                  f"{r['total']:.1f} | {r['simplify']:.1f} | {r['orient']:.1f} |", flush=True)
    print("\nMeans of the scores, medians of the seconds, per size and setting:\n")
    print("| size | setting | scans | accuracy % | teeth/gingiva % | teeth identified | total | "
          + " | ".join(STAGES) + " |", "|---|" * 1 + "---|" * (6 + len(STAGES)), sep="\n")
    for (n, ratio), rs in rows.items():
        sec = [float(np.median([r.get(s, 0.0) for r in rs])) for s in ("total", *STAGES)]
        print(f"| {n:,} | {_name(ratio)} | {len(rs)} | {100 * np.mean([r['accuracy'] for r in rs]):.2f} | "
              f"{100 * np.mean([r['teeth_gingiva'] for r in rs]):.2f} | {sum(r['identified'] for r in rs)}/"
              f"{sum(r['n_gt'] for r in rs)} | " + " | ".join(f"{v:.2f}" for v in sec) + " |")


if __name__ == "__main__":
    main()
