"""Where the teeth/gingiva errors lie: against the annotated tooth border, per source.

For every scan of ``--splits`` (default val + test) the bundled default model (or ``--model``) segments
the scan and, on the teeth/gingiva labelling (tooth = any FDI label), this measures the area shares
of false tooth (FP: ground truth gingiva) and false gingiva (FN), the share of the error area whose
face lies within 0.5 mm of the ground-truth border (faces on either side of a tooth/gingiva edge), the
accuracy the scan would have if only the errors farther than 0.5 mm counted, and the mean border
offset (FP area − FN area) / border length in mm: > 0 when the predicted border lies on the gingiva
side of the annotated one. Per source: means over scans (the offset also as a median).

Run: ``nice .venv/bin/python benchmarks/border_errors.py --json /work/runs/s8/border_offset.json``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from rich.progress import track
from scipy.spatial import cKDTree

from toothseg.data import Item, SharedDataset
from toothseg.pipeline import Segmenter

BAND_MM = 0.5


def border_errors(item: Item, labels: np.ndarray) -> dict:
    """One scan's row (see the module docstring) for predicted FDI ``labels``."""
    m, a = item.mesh, item.mesh.face_areas
    gt, pr = item.labels > 0, labels > 0
    fa = m.face_adjacency
    cut = gt[fa[:, 0]] != gt[fa[:, 1]]
    border = np.unique(fa[cut])
    err = pr != gt
    far = np.zeros(m.n_faces, dtype=bool)
    if err.any() and len(border):
        far[err] = cKDTree(m.face_centroids[border]).query(m.face_centroids[err])[0] >= BAND_MM
    fp, fn = a[pr & ~gt].sum(), a[~pr & gt].sum()
    total = a.sum()
    return {"file": item.name, "source": item.source, "split": item.split, "teeth_gingiva": 1 - (fp + fn) / total,
            "fp": fp / total, "fn": fn / total, "near_share": 1 - a[far].sum() / max(fp + fn, 1e-12),
            "beyond_band": 1 - a[far].sum() / total,
            "offset_mm": (fp - fn) / max(float(m.face_adjacency_edge_lengths[cut].sum()), 1e-12)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="shared data folder (default: ../shared/data)")
    ap.add_argument("--splits", nargs="+", default=["val", "test"])
    ap.add_argument("--model", default=None, help="model directory or bundled name (default: the bundled default)")
    ap.add_argument("--json", type=Path, default=None, help="write the per-scan rows here")
    args = ap.parse_args()
    items = SharedDataset(args.data, split=args.splits)
    seg = Segmenter(model=args.model)
    rows = [border_errors(it, seg.segment(it.mesh).labels) for it in track(items, description="scans", total=len(items))]
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1, default=float))
    print("| source | scans | teeth/gingiva | false tooth | false gingiva | error area within 0.5 mm of the border |"
          " teeth/gingiva counting errors beyond 0.5 mm only | border offset mm (mean / median) |")
    print("|---|---|---|---|---|---|---|---|")
    for src in sorted({r["source"] for r in rows}) + ["all"]:
        rs = [r for r in rows if src in ("all", r["source"])]
        f = lambda k: np.array([r[k] for r in rs])  # noqa: E731
        print(f"| {src} | {len(rs)} | {f('teeth_gingiva').mean():.4f} | {f('fp').mean():.4f} | {f('fn').mean():.4f} | "
              f"{1 - (1 - f('beyond_band')).sum() / (f('fp') + f('fn')).sum():.3f} | "
              f"{f('beyond_band').mean():.4f} | {f('offset_mm').mean():+.3f} / {np.median(f('offset_mm')):+.3f} |")


if __name__ == "__main__":
    main()
