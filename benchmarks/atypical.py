"""Atypical dentitions simulated on the mesh (toothseg.synth.atypical) and run end to end.

From every val + test scan of ../shared/data (in its canonical frame; each variant returned to the scan's
own coordinates, so the pipeline orients it anew): both first premolars extracted and the spaces closed
(``extraction 4s``), both second premolars (``extraction 5s``), a first molar missing with its space kept
(``missing 6``), a lateral incisor (``missing 2``) and a canine (``missing 3``) missing, each on the side
the scan's index picks. Each variant is segmented by ``toothseg segment``'s pipeline and scored against its
exact labels: teeth identified (the remaining ones), and the cases where a first or second molar is called a
premolar (its label's majority in the prediction a premolar type).

``--folds``: no segmenting; per kind, the pairs of adjacent faces that the variant folds onto each other (normals
over 120° apart where they were not): a measure of the simulation's realism (a real scan has next to none).

Run: ``TOOTHSEG_DATA=../shared/data nice .venv/bin/python benchmarks/atypical.py [--model DIR] [--limit N]
[--kinds ...] [--json OUT.json] [--folds]``
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

import numpy as np
from rich.progress import track

from toothseg.data import SharedDataset, find_shared_data
from toothseg.fdi import tooth_type
from toothseg.metrics import tooth_overlaps
from toothseg.mesh import Mesh
from toothseg.orient import canonical_frame
from toothseg.pipeline import FEATURE_SPACING_MM, Segmenter
from toothseg.synth.atypical import close_spaces, new_folds, remove_crown

KINDS = ("extraction 4s", "extraction 5s", "missing 6", "missing 2", "missing 3")


def variant(kind: str, mesh: Mesh, labels: np.ndarray, jaw: str, side: int) -> tuple[Mesh, np.ndarray] | None:
    """The ``kind`` of variant of a canonical-frame jaw (``side`` 0/1 picks the quadrant of a single
    missing tooth), or None where the teeth it needs are absent."""
    quads = (1, 2) if jaw == "upper" else (4, 3)
    present = set(np.unique(labels).tolist())
    t = int(kind[-2]) if kind.startswith("extraction") else int(kind[-1])
    if kind.startswith("extraction"):
        pair = tuple(10 * q + t for q in quads)
        return close_spaces(mesh, labels, pair) if set(pair) <= present else None
    tooth = 10 * quads[side] + t
    return remove_crown(mesh, labels, tooth) if tooth in present else None


def molar_as_premolar(mesh: Mesh, pred: np.ndarray, gt: np.ndarray) -> bool:
    """Is a first or second molar of ``gt`` mostly labelled a premolar in ``pred``?"""
    for t in np.unique(gt[(gt > 0) & np.isin(tooth_type(gt), (6, 7))]):
        faces = gt == t
        lab, inv = np.unique(pred[faces], return_inverse=True)
        top = lab[np.bincount(inv, weights=mesh.face_areas[faces]).argmax()]
        if top > 0 and tooth_type(np.array([top]))[0] in (4, 5):
            return True
    return False


def fold_table(items: list, kinds: list[str]) -> None:
    """``--folds``: new folds (:func:`toothseg.synth.atypical.new_folds`) per kind, summed over the scans' variants."""
    canon = [canonical_frame(item.mesh).apply(item.mesh) for item in items]
    print("| variant | cases | new folds (pairs of faces) |\n|---|---|---|")
    for kind in kinds:
        cases = folds = 0
        for i, (mesh, item) in enumerate(zip(canon, items)):
            made = variant(kind, mesh, item.labels, item.jaw, i % 2)
            if made is not None:
                cases, folds = cases + 1, folds + new_folds(mesh, made[0])
        print(f"| {kind} | {cases} | {folds} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="model directory (default: the bundled model)")
    ap.add_argument("--splits", nargs="+", default=["val", "test"])
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--json", default=None, help="also write the per-case rows here")
    ap.add_argument("--feature-spacing", type=float, nargs="+", default=list(FEATURE_SPACING_MM), metavar="MM",
                    help="Segmenter(feature_spacing=MM...) (a lone 0: every face)")
    ap.add_argument("--folds", action="store_true", help="count the variants' folded faces only (module docstring)")
    a = ap.parse_args()
    if a.folds:
        fold_table(list(SharedDataset(find_shared_data(), split=a.splits))[:a.limit], a.kinds)
        return
    seg = Segmenter(model=a.model, feature_spacing=None if a.feature_spacing == [0] else a.feature_spacing)
    items = list(SharedDataset(find_shared_data(), split=a.splits))[:a.limit]
    rows = []
    for i, item in enumerate(track(items, description=f"{len(items)} scans × {len(a.kinds)} variants")):
        frame = canonical_frame(item.mesh)
        canon = frame.apply(item.mesh)
        for kind in a.kinds:
            made = variant(kind, canon, item.labels, item.jaw, i % 2)
            if made is None:
                continue
            mesh, gt = made
            scan = Mesh(frame.restore_points(mesh.vertices), mesh.faces)
            res = seg.segment(scan)
            teeth = [t for t in tooth_overlaps(scan, res.labels, gt).values() if t["in_gt"]]
            rows.append({"file": item.name, "source": item.source, "kind": kind, "n": len(teeth),
                         "k": int(sum(t["identified"] for t in teeth)),
                         "molar_as_premolar": molar_as_premolar(scan, res.labels, gt),
                         "flag": bool(res.needs_review), "doubt": res.doubt, "signals": res.doubt_signals.tolist()})
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        groups[r["kind"]].append(r)
        groups["all"].append(r)
    print("| variant | cases | teeth identified | cases with a numbering error | no first or second molar called a premolar |")
    print("|---|---|---|---|---|")
    for kind in [*a.kinds, "all"]:
        g = groups.get(kind, [])
        if not g:
            continue
        k, n = sum(r["k"] for r in g), sum(r["n"] for r in g)
        ok = sum(not r["molar_as_premolar"] for r in g)
        print(f"| {kind} | {len(g)} | {k}/{n} = {100 * k / n:.1f} % | {sum(r['k'] < r['n'] for r in g)} | "
              f"{ok}/{len(g)} = {100 * ok / len(g):.1f} % |")


if __name__ == "__main__":
    main()
