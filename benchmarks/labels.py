"""Where a scan's numbers and its teeth's widths disagree: the sides whose second premolar is molar-wide.

For every side (quadrant) of every scan of ../shared/data with a tooth labelled 5 and one labelled 6, the
ground truth's mesiodistal widths (:func:`toothseg.measure.measure`, one function for every scan) and the ratio
r = width(5) / width(6). A permanent second premolar is about 0.65–0.7 of the first molar behind it
(:data:`toothseg.measure.WIDTH_NORMS`: upper 6.5 / 10.0, lower 7.0 / 11.0); a deciduous second molar, which the
labels number as its successor (5), about 0.8–0.9 (Wheeler's primary teeth, upper 8.2 / 10.0, lower 9.9 / 11.0);
a permanent first molar about 1.05–1.1 of the second molar behind it, the ratio a side labelled one position
off from a missing premolar back shows (the data README's renumbered scans). The script prints the histogram of
r over all sides, the first-to-second-molar ratio of the sides whose r is a premolar's (the data's own
"one position off" reference), and every side with r ≥ ``--min-ratio`` with its widths, split and the other
side's widths: the list a person checks against the crowns before the numbers of those scans are trusted as
ground truth.

Run: ``TOOTHSEG_DATA=../shared/data nice .venv/bin/python benchmarks/labels.py [--min-ratio 0.8]``
"""

from __future__ import annotations

import argparse

import numpy as np
from rich.progress import track

from toothseg.data import SharedDataset, find_shared_data
from toothseg.fdi import mirror
from toothseg.measure import measure


def side_widths(widths: dict[int, float], quadrant: int) -> list[float | None]:
    """Mesiodistal widths of types 4–7 of one quadrant (None where the tooth is absent)."""
    return [widths.get(10 * quadrant + t) for t in (4, 5, 6, 7)]


def _mm(v: float | None) -> str:
    return "—" if v is None else f"{v:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--min-ratio", type=float, default=0.8,
                    help="list the sides with width(5) / width(6) at least this")
    a = ap.parse_args()
    root = find_shared_data()
    if root is None:
        raise SystemExit("no shared data: set TOOTHSEG_DATA")
    ds = SharedDataset(root)
    sides: list[tuple[str, str, int, list[float | None]]] = []
    other: dict[tuple[str, int], list[float | None]] = {}
    for it in track(ds, description="measuring", total=len(ds), transient=True):
        widths = {f: t.mesiodistal_mm for f, t in measure(it.mesh, it.labels, jaw=it.jaw).teeth.items()}
        for q in (1, 2) if it.jaw == "upper" else (3, 4):
            w = side_widths(widths, q)
            other[it.name, int(mirror(np.array([10 * q + 1]))[0]) // 10] = w  # the other side's entry
            if w[1] is not None and w[2] is not None:
                sides.append((it.name, it.split, q, w))
    r = np.array([w[1] / w[2] for *_, w in sides])
    edges = np.round(np.arange(0.5, 1.35, 0.05), 2)
    counts, _ = np.histogram(r, bins=edges)
    print(f"{len(sides)} sides with a 5 and a 6 of {len(ds)} scans; width(5) / width(6):\n")
    print("| r from | " + " | ".join(f"{e:.2f}" for e in edges[:-1]) + " |\n|---" * 1 + "|---" * len(counts) + "|")
    print("| sides | " + " | ".join(str(c) for c in counts) + " |")
    ref = np.array([w[2] / w[3] for (*_, w), x in zip(sides, r) if x < a.min_ratio and w[3] is not None])
    q = np.percentile(ref, [5, 50, 95])
    print(f"\nwidth(6) / width(7) of the {len(ref)} sides with r < {a.min_ratio} and a 7: median {q[1]:.2f} "
          f"(5–95 %: {q[0]:.2f}–{q[2]:.2f})\n")
    print("| scan | split | quadrant | 4 | 5 | 6 | 7 | r | other side's 4 / 5 / 6 / 7 |\n" + "|---" * 9 + "|")
    for (name, split, quad, w), x in sorted(zip(sides, r), key=lambda s: s[1]):
        if x >= a.min_ratio:
            cells = " | ".join(map(_mm, w))
            print(f"| {name} | {split} | {quad} | {cells} | {x:.2f} | {' / '.join(map(_mm, other[name, quad]))} |")


if __name__ == "__main__":
    main()
