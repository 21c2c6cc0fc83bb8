"""Tune the FDI numbering's costs on the val split: the gap cost (``toothseg.teeth.SKIP_PENALTY``
and ``GAP_MM``) and the left/right symmetry scale (``SYMMETRY_MM``).

Runs the bundled pipeline once per val scan, records what :func:`toothseg.teeth.number_teeth`
receives (the optimised type labelling and the type probabilities on the networks' mesh), then
re-numbers with every (gap_mm, skip_penalty, symmetry_mm) triple of the grid and scores the
labels on the full scan (area accuracy, FDI identification; no refinement, which the 16k-face
shared scans barely need). Usage::

    nice .venv/bin/python benchmarks/numbering_gap.py [--split val] [--gaps 2 3 5 7 10 1e9] \\
        [--penalties 0 -3 -4 -6 -8 -10] [--symmetry 3] [--limit N]
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
from rich.progress import track

import toothseg.pipeline as pipeline
from toothseg.data import SharedDataset, find_shared_data
from toothseg.metrics import face_accuracy, tooth_overlaps
from toothseg.simplify import backproject
from toothseg.teeth import SYMMETRY_MM


def record_inputs(split: str, limit: int | None) -> list[tuple]:
    """(item, full canonical mesh, numbering inputs) of every scan of ``split``."""
    seen: list[tuple] = []
    original = pipeline.number_teeth

    def spy(mesh, types, probs, jaw, **kw):
        seen.append((mesh, types, probs, jaw))
        return original(mesh, types, probs, jaw, **kw)

    pipeline.number_teeth = spy
    try:
        seg = pipeline.Segmenter()
        items = list(SharedDataset(find_shared_data(), split=split))[:limit]
        out = []
        for item in track(items, description=f"pipeline on {len(items)} {split} scans"):
            res = seg.segment(item.mesh, jaw=item.jaw)
            out.append((item, res.frame.apply(item.mesh), seen[-1]))
    finally:
        pipeline.number_teeth = original
    return out


def score(runs: list[tuple], gap_mm: float, penalty: float, symmetry_mm: float) -> tuple[float, float]:
    """Mean area accuracy and FDI identification rate with these numbering parameters."""
    acc, ident = [], []
    for item, full, (small, types, probs, jaw) in runs:
        fdi = pipeline.number_teeth(small, types, probs, jaw, skip_penalty=penalty, gap_mm=gap_mm,
                                    symmetry_mm=symmetry_mm)
        labels = backproject(small, full, fdi) if small.n_faces != full.n_faces else fdi
        acc.append(face_accuracy(full, labels, item.labels))
        gt = [t for t in tooth_overlaps(full, labels, item.labels).values() if t["in_gt"]]
        ident.append(np.mean([t["identified"] for t in gt]))
    return float(np.mean(acc)), float(np.mean(ident))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", default="val")
    ap.add_argument("--gaps", type=float, nargs="+", default=[2, 3, 5, 7, 10, 1e9])
    ap.add_argument("--penalties", type=float, nargs="+", default=[0, -3, -4, -6, -8, -10])
    ap.add_argument("--symmetry", type=float, nargs="+", default=[SYMMETRY_MM])
    ap.add_argument("--limit", type=int, default=None)
    args = ap.parse_args()
    runs = record_inputs(args.split, args.limit)
    print(f"| GAP_MM | SKIP_PENALTY | SYMMETRY_MM | area accuracy | FDI identification |  ({len(runs)} {args.split} scans)")
    print("|---|---|---|---|---|")
    for gap, pen, sym in itertools.product(args.gaps, args.penalties, args.symmetry):
        a, i = score(runs, gap, pen, sym)
        print(f"| {gap:g} | {pen:g} | {sym:g} | {a:.4f} | {i:.4f} |", flush=True)


if __name__ == "__main__":
    main()
