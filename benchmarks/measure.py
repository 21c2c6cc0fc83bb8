"""Tooth widths from predicted labels against widths from the ground truth (``toothseg.measure``).

For every scan of the chosen splits of ../shared/data, the labels ``toothseg segment`` wrote
(``PRED/SOURCE/STEM.ply``, made with ``toothseg segment FILES -o PRED/SOURCE``; scans without one are
segmented here) and the ground truth are measured by the same function in the same frame. Over the
ground-truth teeth identified by the prediction (:func:`toothseg.metrics.tooth_overlaps`): the median
and 95th percentile of |width(pred) − width(gt)| per tooth type and pooled (mesiodistal, buccolingual);
the ground truth's mean mesiodistal width per jaw and type beside the norms of
:data:`toothseg.measure.WIDTH_NORMS`; Bolton ratios of every patient with both jaws (ground truth and
prediction); the arch figures of a few scans, with the arch perimeter also by a second method
(:func:`segmental_perimeter`: the contact between two neighbours at the middle of their contact area,
straight segments between the contacts).

Run: ``TOOTHSEG_DATA=../shared/data nice .venv/bin/python benchmarks/measure.py --pred PRED [--splits val test]``
Prints Markdown tables for docs/RESULTS.md.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np
from rich.progress import track

from toothseg.data import SharedDataset, find_shared_data
from toothseg.io import read_scan
from toothseg.measure import WIDTH_NORMS, bolton, chain_order, measure
from toothseg.metrics import tooth_overlaps
from toothseg.orient import canonical_frame
from toothseg.pipeline import Segmenter


def segmental_perimeter(mesh, labels: np.ndarray, jaw: str) -> float | None:
    """The arch perimeter from the mesial contact of one first molar to the other's by a second method:
    each two neighbours' contact is the middle of their contact area (their pairs of mesh points within
    0.3 mm of the closest pair), joined by straight segments (in the occlusal plane of the scan's
    canonical frame)."""
    from scipy.spatial import cKDTree

    m6 = (16, 26) if jaw == "upper" else (46, 36)
    teeth = [t for t in chain_order(np.unique(labels[labels > 0])) if t % 10 < 6 or t in m6]
    if not all(t in teeth for t in m6):
        return None
    canon = canonical_frame(mesh).apply(mesh)
    pts = [canon.vertices[np.unique(canon.faces[labels == t])][:, :2] for t in teeth]
    contacts = []
    for a, b in zip(pts[:-1], pts[1:]):
        d, j = cKDTree(b).query(a)
        near = d < d.min() + 0.3
        contacts.append(0.5 * (a[near] + b[j[near]]).mean(axis=0))
    return float(np.linalg.norm(np.diff(np.array(contacts), axis=0), axis=1).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pred", required=True, help="folder of SOURCE/STEM.ply predictions")
    ap.add_argument("--splits", nargs="+", default=["val", "test"])
    ap.add_argument("--examples", type=int, default=4, help="scans whose arch figures are printed")
    a = ap.parse_args()
    pred_dir, segmenter = Path(a.pred), None
    diffs: dict[tuple[str, int], list[tuple[float, float]]] = defaultdict(list)
    gt_widths: dict[tuple[str, int], list[float]] = defaultdict(list)
    by_patient: dict[tuple[str, str], dict[str, tuple[dict, dict]]] = defaultdict(dict)
    arches, perimeter_diffs = [], []
    ds = SharedDataset(find_shared_data(), split=a.splits)
    for item in track(ds, description=f"measuring {len(ds)} scans", total=len(ds)):
        f = pred_dir / item.source / f"{Path(item.name).stem}.ply"
        if f.is_file():
            pred = read_scan(f).face_labels
        else:
            segmenter = segmenter or Segmenter()
            pred = segmenter.segment(item.mesh).labels
        frame = canonical_frame(item.mesh)
        mg, mp = measure(item.mesh, item.labels, item.jaw, frame), measure(item.mesh, pred, item.jaw, frame)
        ok = {t for t, o in tooth_overlaps(item.mesh, pred, item.labels).items() if o["identified"]}
        for t in ok & set(mg.teeth) & set(mp.teeth):
            g, p = mg.teeth[t], mp.teeth[t]
            diffs[(item.jaw, t % 10)].append((abs(p.mesiodistal_mm - g.mesiodistal_mm),
                                              abs(p.buccolingual_mm - g.buccolingual_mm)))
        for t, m in mg.teeth.items():
            gt_widths[(item.jaw, t % 10)].append(m.mesiodistal_mm)
        patient = Path(item.name).stem.rsplit("_", 1)[0]
        by_patient[(item.source, patient)][item.jaw] = (mg.widths(), mp.widths())
        second = segmental_perimeter(item.mesh, item.labels, item.jaw)
        if second is not None and mg.arch.perimeter_mm is not None:
            perimeter_diffs.append(mg.arch.perimeter_mm - second)
        if len(arches) < a.examples:
            arches.append((item.name, mg.arch.to_json(), mp.arch.to_json(), second))

    print("\n| jaw | type | teeth | median \\|Δ mesiodistal\\| mm | p95 | median \\|Δ buccolingual\\| mm | p95 |")
    print("|---|---|---|---|---|---|---|")
    pooled = []
    for (jaw, k), d in sorted(diffs.items()):
        x = np.array(d)
        pooled.append(x)
        q = np.percentile(x, [50, 95], axis=0)
        print(f"| {jaw} | {k} | {len(x)} | {q[0, 0]:.2f} | {q[1, 0]:.2f} | {q[0, 1]:.2f} | {q[1, 1]:.2f} |")
    x = np.concatenate(pooled)
    q = np.percentile(x, [50, 95], axis=0)
    print(f"| all | | {len(x)} | **{q[0, 0]:.2f}** | **{q[1, 0]:.2f}** | {q[0, 1]:.2f} | {q[1, 1]:.2f} |")

    print("\n| jaw | type | teeth (ground truth) | mean mesiodistal mm | sd | norm mm |")
    print("|---|---|---|---|---|---|")
    for (jaw, k), w in sorted(gt_widths.items()):
        print(f"| {jaw} | {k} | {len(w)} | {np.mean(w):.2f} | {np.std(w):.2f} | {WIDTH_NORMS[jaw][k]:.1f} |")

    print("\n| patient | anterior % (gt / pred) | overall % (gt / pred) | excess (gt) |")
    print("|---|---|---|---|")
    for (source, patient), jaws in sorted(by_patient.items()):
        if set(jaws) != {"upper", "lower"}:
            continue
        g, p = (bolton(jaws["upper"][i], jaws["lower"][i]) for i in (0, 1))

        def cell(b: dict) -> str:
            return f"{b['ratio_percent']:.1f}" if "ratio_percent" in b else f"— (no {','.join(map(str, b['missing']))})"

        ex = "; ".join(f"{n} {b['excess_mm']:.1f} mm {b['excess_in']}" for n, b in g.items() if "excess_mm" in b)
        print(f"| {source}/{patient} | {cell(g['anterior'])} / {cell(p['anterior'])} | "
              f"{cell(g['overall'])} / {cell(p['overall'])} | {ex} |")

    q = np.percentile(perimeter_diffs, [5, 50, 95])
    print(f"\nArch perimeter, ground truth, toothseg.measure − second method over {len(perimeter_diffs)} scans: "
          f"median {q[1]:+.1f} mm (5th–95th percentile {q[0]:+.1f} to {q[2]:+.1f} mm)")
    print("\n| scan | labels | perimeter | second method | required | discrepancy | intercanine | intermolar | missing |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, gt, pr, second in arches:
        for which, j in (("gt", gt), ("pred", pr)):
            f = {k: "—" if j[k] is None else f"{j[k]:.1f}" for k in
                 ("perimeter_mm", "space_required_mm", "discrepancy_mm", "intercanine_mm", "intermolar_mm")}
            other = "" if which == "pred" or second is None else f"{second:.1f}"
            print(f"| {name} | {which} | {f['perimeter_mm']} | {other} | {f['space_required_mm']} | "
                  f"{f['discrepancy_mm']} | {f['intercanine_mm']} | {f['intermolar_mm']} | {' '.join(map(str, j['missing']))} |")


if __name__ == "__main__":
    main()
