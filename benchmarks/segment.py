"""End-to-end accuracy and speed of ``toothseg segment`` (paper Tables 6–7).

Accuracy: every scan of the chosen splits of ../shared/data, per source: area-weighted accuracy
after each stage (CNN, + graph cut, + numbering with the sticky split, + full-resolution
refinement), and for the final labels teeth/gingiva accuracy (also with the faces within 0.5 mm of
the ground-truth tooth border left out, :func:`toothseg.metrics.border_band`), mean tooth IoU, FDI
identification rate and mean DCD, and the ground-truth teeth not identified by kind
(:data:`toothseg.metrics.TOOTH_ERRORS`). Speed: one 16k-face shared scan and one 250k-face synthetic
arch, per stage.

Run: ``nice .venv/bin/python benchmarks/segment.py [--splits val test] [--speed-only] [--model DIR]
[--feature-spacing MM ...] [--repeats N]``
Prints Markdown tables for docs/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from collections.abc import Callable, Sequence

import numpy as np
from rich.progress import track

from toothseg.data import Item, SharedDataset, find_shared_data
from toothseg.metrics import TOOTH_ERRORS, evaluate, face_accuracy
from toothseg.pipeline import FEATURE_SPACING_MM, Segmentation, Segmenter
from toothseg.synth import make_arch

STAGES = ("cnn", "graphcut", "sticky", "refined")
FINAL = ("teeth_gingiva_accuracy", "teeth_gingiva_accuracy_border_band", "mean_iou", "identification_rate", "dcd_mean")
COUNTS = ("n_gt_teeth", *(f"errors_{k}" for k in TOOTH_ERRORS))


def accuracy(
    root, splits: list[str], segmenter: Segmenter, items: Sequence[Item] | None = None,
    extra: Callable[[Item, Segmentation], dict] | None = None,
) -> dict:
    """Segment every scan of ``splits`` (or the given ``items``, e.g. subdivided copies) and
    evaluate it: one row per scan; ``extra(item, segmentation)`` adds its own keys to a row."""
    rows = []
    ds = SharedDataset(root, split=splits) if items is None else items
    for item in track(ds, description=f"segmenting {len(ds)} scans", total=len(ds)):
        seg = segmenter.segment(item.mesh)
        ev = evaluate(item.mesh, seg.labels, item.labels)
        row = {"file": item.name, "source": item.source, "split": item.split, "jaw_ok": seg.jaw == item.jaw,
               "seconds": sum(seg.timings.values())}
        row |= {s: face_accuracy(item.mesh, seg.stages[s], item.labels) for s in STAGES}
        row |= {k: ev[k] for k in FINAL + COUNTS}
        row |= {"flag": bool(seg.needs_review), "doubt": seg.doubt, "signals": seg.doubt_signals.tolist()}
        if extra is not None:
            row |= extra(item, seg)
        rows.append(row)
    return {"rows": rows}


def _table(rows: list[dict]) -> str:
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["split"], r["source"])].append(r)
        groups[(r["split"], "all")].append(r)
    head = ["split", "source", "scans", *[f"acc {s}" for s in STAGES], "teeth/gingiva",
            "teeth/gingiva, 0.5 mm border band left out", "mean IoU",
            "FDI id.", "DCD mm", "jaw ok", "s/scan"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (split, source), rs in sorted(groups.items()):
        vals = [np.mean([r[k] for r in rs]) for k in (*STAGES, *FINAL)]
        dcd = np.median([r["dcd_mean"] for r in rs])  # median: one missed boundary is inf
        cells = [split, source, str(len(rs)), *[f"{v:.4f}" for v in vals[:-1]], f"{dcd:.3f}",
                 f"{sum(r['jaw_ok'] for r in rs)}/{len(rs)}", f"{np.mean([r['seconds'] for r in rs]):.1f}"]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def speed(root, segmenter: Segmenter, repeats: int = 1) -> str:
    """Per case the median of ``repeats`` warm calls (after one warm-up call), and the last call's stages."""
    cases = []
    if root is not None:
        cases.append(("shared ios3d/001_upper (16k)", SharedDataset(root, source="ios3d")[1].mesh))
    cases.append(("synthetic upper arch (250k)", make_arch("upper", n_faces=250_000, seed=0).mesh))
    segmenter.segment(cases[-1][1] if root is None else cases[0][1])  # warm-up: numba kernels, model load
    lines = []
    for name, mesh in cases:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            seg = segmenter.segment(mesh)
            times.append(time.perf_counter() - t0)
        stages = ", ".join(f"{k} {v:.2f}" for k, v in seg.timings.items())
        lines.append(f"- {name}, {mesh.n_faces} faces → {seg.n_simplified} simplified: **{np.median(times):.2f} s**"
                     f" (median of {repeats}; {stages})")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--splits", nargs="+", default=["val", "test"])
    ap.add_argument("--speed-only", action="store_true")
    ap.add_argument("--repeats", type=int, default=1, help="warm calls per speed case (their median)")
    ap.add_argument("--json", default=None, help="also write the per-scan rows here")
    ap.add_argument("--model", default=None, help="model directory (default: the bundled model)")
    ap.add_argument("--feature-spacing", type=float, nargs="+", default=list(FEATURE_SPACING_MM), metavar="MM",
                    help="Segmenter(feature_spacing=MM...): the passes' spacings, coarse to fine (0: every face of the "
                         f"pass; a lone 0: every face; default {' '.join(map(str, FEATURE_SPACING_MM))})")
    args = ap.parse_args()
    root = find_shared_data()
    spacing = None if args.feature_spacing == [0] else args.feature_spacing
    segmenter = Segmenter(model=args.model, feature_spacing=spacing)
    print(speed(root, segmenter, args.repeats))
    if args.speed_only or root is None:
        return
    res = accuracy(root, args.splits, segmenter)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1, default=float)
    print(_table(res["rows"]))
    for split in args.splits:
        rows = [r for r in res["rows"] if r["split"] == split]
        n = {k: sum(r[k] for r in rows) for k in COUNTS}
        print(f"{split}: {n['n_gt_teeth']} ground-truth teeth, not identified: "
              + ", ".join(f"{n[f'errors_{k}']} {k}" for k in TOOTH_ERRORS))
    worst = sorted(res["rows"], key=lambda r: r["refined"])[:5]
    print("worst: " + ", ".join(f"{r['file']} {r['refined']:.3f}" for r in worst))


if __name__ == "__main__":
    main()
