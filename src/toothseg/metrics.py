"""Evaluation of a face labelling against ground truth (paper section 5) and the 3DTeethSeg'22 metrics.

Every function takes a :class:`~toothseg.mesh.Mesh` and two ``(F,)`` FDI face-label arrays on that
mesh, ``pred`` and ``gt`` (0 = gingiva). Three families:

- area-weighted region metrics (one area-weighted confusion matrix): face accuracy (Eq. 12),
  teeth-vs-gingiva accuracy (also with a tolerance band around the annotated tooth border left
  out, which separates where a lab draws the border from real errors), per-tooth IoU / Dice and
  the FDI identification rate;
- the Directional Cut Discrepancy of Chen et al. 2009 (paper ref. [28]; Tables 5, 7-9), in mm;
- the MICCAI 3DTeethSeg'22 challenge metrics TSA, TLA, TIR, reproduced exactly from its evaluation
  script, on per-vertex labels, plus corrected variants.

:func:`evaluate` returns all of them as one JSON-able dict; :func:`evaluate_files` reads two
labelled scans first (``toothseg evaluate PRED GT``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from .errors import InputError
from .labels import area_accuracy, face_to_vertex
from .mesh import Mesh

if TYPE_CHECKING:
    from rich.table import Table

__all__ = [
    "area_confusion",
    "face_accuracy",
    "teeth_gingiva_accuracy",
    "border_band",
    "BORDER_BAND_MM",
    "tooth_overlaps",
    "boundary_edges",
    "cut_distances",
    "directional_cut_discrepancy",
    "cut_discrepancy",
    "challenge_metrics",
    "evaluate",
    "evaluate_files",
    "to_json",
    "report_tables",
]

#: default width (mm) of the band around the ground-truth tooth border left out of
#: ``teeth_gingiva_accuracy_border_band`` (:func:`border_band`)
BORDER_BAND_MM = 0.5
#: spacing (mm) of the points that stand for the border's edges in :func:`border_band`
_BORDER_STEP_MM = 0.02
#: normalised centroid distance under which a matched tooth counts as identified (challenge TIR)
TIR_THRESHOLD = 0.5
#: TLA penalty factor for a ground-truth tooth with no matched prediction (challenge TLA)
TLA_MISS_PENALTY = 5.0


def _check(mesh: Mesh, pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, dtype=np.int64).reshape(-1)
    g = np.asarray(gt, dtype=np.int64).reshape(-1)
    if len(p) != mesh.n_faces or len(g) != mesh.n_faces:
        raise ValueError(f"{len(p)} predicted and {len(g)} ground-truth labels for {mesh.n_faces} faces")
    return p, g


def area_confusion(mesh: Mesh, pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted confusion matrix.

    Returns ``labels`` (L,) sorted union of the labels in ``gt`` and ``pred``, and ``C`` (L, L)
    with ``C[i, j]`` = total area (mm²) of faces with ground truth ``labels[i]`` and prediction
    ``labels[j]``.
    """
    p, g = _check(mesh, pred, gt)
    labels, inv = np.unique(np.concatenate([g, p]), return_inverse=True)
    n = len(labels)
    gi, pi = inv[: len(g)], inv[len(g) :]
    c = np.bincount(gi * n + pi, weights=mesh.face_areas, minlength=n * n).reshape(n, n)
    return labels, c


def face_accuracy(mesh: Mesh, pred: np.ndarray, gt: np.ndarray) -> float:
    """Eq. 12: area of correctly labelled faces / total area."""
    p, g = _check(mesh, pred, gt)
    return area_accuracy(p, g, mesh.face_areas)


def teeth_gingiva_accuracy(mesh: Mesh, pred: np.ndarray, gt: np.ndarray) -> float:
    """Eq. 12 on the binary labelling tooth (label > 0) vs gingiva (0), area-weighted."""
    p, g = _check(mesh, pred, gt)
    return area_accuracy(p > 0, g > 0, mesh.face_areas)


#: why a ground-truth tooth is not identified (:func:`tooth_overlaps`): ``missed`` mostly gingiva;
#: ``outline`` its own label but IoU < 0.5; ``number`` mostly another label whose predicted tooth
#: lies at least :data:`OUTLINED` inside it (the tooth is outlined, under another number);
#: ``merged`` mostly another label that spreads beyond it (merged with a neighbour, or mis-cut)
TOOTH_ERRORS = ("missed", "outline", "number", "merged")
OUTLINED = 0.7


def tooth_overlaps(mesh: Mesh, pred: np.ndarray, gt: np.ndarray) -> dict[int, dict[str, float | bool]]:
    """Per-tooth area-weighted overlap, for every FDI label (> 0) present in ``gt`` or ``pred``.

    For tooth ``L`` with ground-truth region G and predicted region P (areas |.| in mm²):
    ``iou = |G∩P| / |G∪P|``, ``dice = 2|G∩P| / (|G| + |P|)``, ``gt_area = |G|``,
    ``pred_area = |P|``, ``in_gt`` (L occurs in ``gt``) and ``identified``: True when the
    predicted label covering the largest area of G is L itself (ties go to the smaller label)
    AND ``iou >= 0.5``. Teeth only in ``pred`` have ``iou = dice = 0`` and are never identified.
    ``error`` says why a GT tooth is not identified (:data:`TOOTH_ERRORS`; "" when it is, "extra"
    for a tooth only in ``pred``).
    """
    labels, c = area_confusion(mesh, pred, gt)
    g = np.asarray(gt).reshape(-1)
    gt_area, pred_area, inter = c.sum(axis=1), c.sum(axis=0), np.diag(c)
    union = gt_area + pred_area - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = inter / union
        dice = 2.0 * inter / (gt_area + pred_area)
    in_gt = np.isin(labels, g)
    top = c.argmax(axis=1)
    majority = labels[top]
    identified = in_gt & (majority == labels) & (iou >= 0.5)
    with np.errstate(invalid="ignore", divide="ignore"):
        inside = c[np.arange(len(labels)), top] / pred_area[top]  # share of the majority tooth inside G
    error = np.select(
        [identified, ~in_gt, majority == 0, majority == labels, inside >= OUTLINED],
        ["", "extra", "missed", "outline", "number"], "merged",
    )
    return {
        int(labels[i]): {
            "iou": float(iou[i]),
            "dice": float(dice[i]),
            "gt_area": float(gt_area[i]),
            "pred_area": float(pred_area[i]),
            "in_gt": bool(in_gt[i]),
            "identified": bool(identified[i]),
            "error": str(error[i]),
        }
        for i in np.flatnonzero(labels > 0)
    }


def _cut_ends(mesh: Mesh, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two (B, 3) end points of the mesh edges whose two sides carry different labels (an edge
    shared by more than two faces, non-manifold, counted once)."""
    lab = np.asarray(labels).reshape(-1)
    fa = mesh.face_adjacency
    e = mesh.face_adjacency_edges[lab[fa[:, 0]] != lab[fa[:, 1]]]
    e = np.unique(np.sort(e, axis=1), axis=0)
    return mesh.vertices[e[:, 0]], mesh.vertices[e[:, 1]]


def boundary_edges(mesh: Mesh, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cut of a face labelling: mesh edges whose two sides carry different labels.

    Returns the (B, 3) edge midpoints and (B,) edge lengths; an edge shared by more than two faces
    (non-manifold) is counted once.
    """
    a, b = _cut_ends(mesh, labels)
    return 0.5 * (a + b), np.linalg.norm(b - a, axis=1)


def border_band(mesh: Mesh, gt: np.ndarray, band_mm: float = BORDER_BAND_MM) -> np.ndarray:
    """(F,) bool: the faces whose centroid lies closer than ``band_mm`` (Euclidean, mm) to the
    ground truth's teeth/gingiva border, the mesh edges between a tooth face and a gingiva face
    (each edge stood for by points :data:`_BORDER_STEP_MM` apart). No border or ``band_mm`` 0: none."""
    a, b = _cut_ends(mesh, np.asarray(gt).reshape(-1) > 0)
    if len(a) == 0 or band_mm <= 0:
        return np.zeros(mesh.n_faces, dtype=bool)
    n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / _BORDER_STEP_MM).astype(np.int64))
    counts = n + 1  # points per edge, both ends included
    edge = np.repeat(np.arange(len(a)), counts)
    step = np.arange(len(edge)) - np.repeat(np.cumsum(counts) - counts, counts)
    points = a[edge] + (step / n[edge])[:, None] * (b - a)[edge]
    d, _ = cKDTree(points).query(mesh.face_centroids, distance_upper_bound=band_mm)
    return d < band_mm


def cut_distances(mesh: Mesh, labels_1: np.ndarray, labels_2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from every point of the cut C1 of ``labels_1`` to the cut C2 of ``labels_2``, mm.

    Returns ``(d, w)``, one entry per edge of C1 (:func:`boundary_edges`): ``d`` the Euclidean
    distance from its midpoint to the nearest edge midpoint of C2 and ``w`` its length, the
    weight of that point along the cut (see :func:`directional_cut_discrepancy`, their weighted
    mean, and Table 9, their distribution). An empty C1 gives empty arrays; an empty C2 under a
    non-empty C1 gives ``d = inf`` everywhere.
    """
    m1, w1 = boundary_edges(mesh, labels_1)
    m2, _ = boundary_edges(mesh, labels_2)
    if len(m1) == 0 or len(m2) == 0:
        return np.full(len(m1), math.inf), w1
    d, _ = cKDTree(m2).query(m1)
    return d, w1


def directional_cut_discrepancy(mesh: Mesh, labels_1: np.ndarray, labels_2: np.ndarray) -> float:
    """DCD(S1 ⇒ S2) in mm (Chen, Golovinskiy & Funkhouser 2009, paper ref. [28]).

    Chen et al. define ``DCD(S1 ⇒ S2) = mean{ d(p1, C2) : p1 ∈ C1 }`` over all points ``p1`` of the
    cut C1 of S1, with ``d`` the distance to the nearest point of the cut C2 of S2. Here the cuts
    are the label-changing mesh edges (:func:`boundary_edges`); each edge of C1 is represented by
    its midpoint and weighted by its length (the discrete version of "all points along the cut",
    so the value does not depend on how finely the cut is tessellated), and ``d`` is the
    **Euclidean** distance to the nearest edge midpoint of C2 (scipy ``cKDTree``;
    :func:`cut_distances` gives the per-edge values). Euclidean
    rather than geodesic: the cuts being compared lie within a fraction of a millimetre of each
    other, where the two agree, and an approximate geodesic solver (heat method) would add an
    error of the order of the edge length, larger than the paper's DCD values (~0.09 mm).
    Discretisation: coinciding edges give exactly 0; otherwise the error is at most half the
    longest edge of C2. No normalisation by the mesh radius (the paper reports mm).

    Empty cuts: both empty gives 0.0; exactly one empty gives ``inf`` (a cut that is missing
    entirely is infinitely far from the other), in either direction.
    """
    d, w1 = cut_distances(mesh, labels_1, labels_2)
    if len(d) == 0:
        return 0.0 if len(boundary_edges(mesh, labels_2)[0]) == 0 else math.inf
    if np.isinf(d).any():
        return math.inf
    return float(np.average(d, weights=w1)) if w1.sum() > 0 else float(d.mean())


def cut_discrepancy(mesh: Mesh, pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Both DCD directions and their mean (the paper's "boundary mean error", Tables 5, 7, 8), mm."""
    p, g = _check(mesh, pred, gt)
    pg = directional_cut_discrepancy(mesh, p, g)
    gp = directional_cut_discrepancy(mesh, g, p)
    return {"dcd_pred_to_gt": pg, "dcd_gt_to_pred": gp, "dcd_mean": 0.5 * (pg + gp)}


def _teeth_of(vertices: np.ndarray, vl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Instances of a vertex labelling (one per FDI label > 0): labels (T,), per-vertex instance
    index (V,; -1 on gingiva), centroids (T, 3) and vertex counts (T,)."""
    teeth = vl != 0
    labels, inv = np.unique(vl[teeth], return_inverse=True)
    idx = np.full(len(vl), -1)
    idx[teeth] = inv
    count = np.bincount(inv, minlength=len(labels)).astype(np.float64)
    sums = np.stack([np.bincount(inv, weights=vertices[teeth, k], minlength=len(labels)) for k in range(3)], 1)
    return labels, idx, sums / count[:, None], count


def challenge_metrics(mesh: Mesh, pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """3DTeethSeg'22 challenge metrics for one jaw, exactly as its evaluation script computes them.

    Reference: github.com/abenhamadou/3DTeethSeg22_challenge, ``evaluation/evaluation.py``
    (commit fd3bbdba8ee0968f7364628716ef600d54581d61), functions ``calculate_metrics``,
    ``compute_tooth_size``, ``centroids_pred_to_gt_attribution``, ``calculate_jaw_TSA/TLA/TIR``.
    The challenge works on vertices: face labels become vertex labels with
    :func:`toothseg.labels.face_to_vertex`, and each FDI label is one instance (so the script's
    rule "an instance carrying several labels becomes gingiva" never applies). What it does:

    - tooth centroid = mean of the tooth's vertices; **tooth size** (GT only) is the per-axis
      vector ``sqrt(sum_i (c - p_i)**2)`` over the tooth's vertices, i.e. ``sqrt(n)`` times the
      per-axis standard deviation — not an extent: it grows with the vertex count;
    - matching: Hungarian assignment (``linear_sum_assignment``) on the Euclidean distances
      between GT and predicted centroids, with no distance limit; ``min(n_gt, n_pred)`` pairs;
    - ``tla`` = mean over GT teeth of ``|| (c_gt - c_pred) / size ||`` (per-axis division) for a
      matched tooth and ``5 * ||size||`` for an unmatched one; the challenge scores ``exp(-tla)``
      per jaw (``tla_score`` here) and averages that over jaws;
    - ``tsa`` = sklearn ``f1_score(gt != 0, pred != 0, average='micro')`` over vertices. Micro
      averaging over both classes makes this the binary vertex **accuracy**, not the F1 of the
      tooth class; computed here as that accuracy;
    - ``tir`` = (matched pairs with normalised distance < 0.5 and equal labels) / number of
      **matched pairs** (not of GT teeth: a missed tooth does not lower it);
    - ``challenge_score`` = (tsa + tla_score + tir) / 3 (the script averages each metric over
      jaws first; the mean of this per-jaw score over jaws is the same number).

    Degenerate cases the script does not survive (it crashes in ``cdist`` with no GT or no
    predicted teeth): no GT teeth gives nan for tla/tla_score/tir/challenge_score; no predicted
    teeth gives an empty matching, ``tla`` = mean of the miss penalties and ``tir`` = 0 (the
    script's ``except`` value for its ZeroDivisionError).

    Corrected variants (not the challenge's):

    - ``tsa_instance_f1``: what the script's TSA docstring describes — mean over GT teeth of the
      vertex F1 between the GT tooth and its matched predicted tooth (0 when unmatched);
    - ``tir_all_gt``: identified teeth over **all** GT teeth, with the tooth size replaced by the
      per-axis bounding-box extent of the GT tooth (an axis with zero extent and zero offset
      counts 0), so "closer than half the tooth size" means what the script's TIR docstring says.

    On real scans the script's tooth size is large: over 122 teeth of the shared data (~230
    vertices each) its median norm is 58 mm against a median per-axis extent of ~8 mm, so the TIR
    distance test almost never fails, and one missed tooth adds ~290 / n_teeth to ``tla`` (a
    ``tla_score`` near 0). Denser scans make both effects stronger.
    """
    p, g = _check(mesh, pred, gt)
    vg, vp = face_to_vertex(mesh, g), face_to_vertex(mesh, p)
    v = mesh.vertices
    out: dict[str, float] = {"tsa": float(np.mean((vg != 0) == (vp != 0)))}
    gl, gidx, gc, gn = _teeth_of(v, vg)
    pl, pidx, pc, pn = _teeth_of(v, vp)
    if len(gl) == 0:
        keys = ("tla", "tla_score", "tir", "challenge_score", "tsa_instance_f1", "tir_all_gt")
        return out | dict.fromkeys(keys, math.nan)

    # GT tooth size (script's compute_tooth_size) and, for the corrected TIR, bounding-box extent
    gv, gi = v[gidx >= 0], gidx[gidx >= 0]
    dev2 = (gv - gc[gi]) ** 2
    size = np.sqrt(np.stack([np.bincount(gi, weights=dev2[:, k], minlength=len(gl)) for k in range(3)], 1))
    lo, hi = np.full((len(gl), 3), np.inf), np.full((len(gl), 3), -np.inf)
    np.minimum.at(lo, gi, gv)
    np.maximum.at(hi, gi, gv)

    rows, cols = linear_sum_assignment(cdist(gc, pc)) if len(pl) else (np.zeros(0, int), np.zeros(0, int))
    delta = gc[rows] - pc[cols]
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = np.linalg.norm(delta / size[rows], axis=1)  # as the script: nan/inf on a flat tooth
        box = np.where(delta == 0, 0.0, delta / (hi - lo)[rows])
    dist_box = np.linalg.norm(box, axis=1)
    same = gl[rows] == pl[cols]

    tla_terms = TLA_MISS_PENALTY * np.linalg.norm(size, axis=1)
    tla_terms[rows] = dist
    out["tla"] = float(tla_terms.mean())
    out["tla_score"] = math.exp(-out["tla"])
    out["tir"] = float(np.sum((dist < TIR_THRESHOLD) & same) / len(rows)) if len(rows) else 0.0
    out["challenge_score"] = (out["tsa"] + out["tla_score"] + out["tir"]) / 3.0

    # corrected variants: vertex F1 of each matched pair (0 when unmatched); TIR over all GT teeth
    partner = np.full(len(pl), -1)
    partner[cols] = rows
    hit = (gidx >= 0) & (pidx >= 0)
    hit[hit] = partner[pidx[hit]] == gidx[hit]
    inter = np.bincount(gidx[hit], minlength=len(gl))
    f1 = np.zeros(len(gl))
    f1[rows] = 2.0 * inter[rows] / (gn[rows] + pn[cols])
    out["tsa_instance_f1"] = float(f1.mean())
    out["tir_all_gt"] = float(np.sum((dist_box < TIR_THRESHOLD) & same) / len(gl))
    return out


def evaluate(mesh: Mesh, pred: np.ndarray, gt: np.ndarray, border_band_mm: float = BORDER_BAND_MM) -> dict:
    """All metrics for one scan as a flat JSON-able dict, plus ``per_tooth`` (FDI str → overlaps).

    Keys: ``accuracy`` (Eq. 12), ``teeth_gingiva_accuracy``, ``teeth_gingiva_accuracy_border_band``
    (the same on the faces outside :func:`border_band` of ``border_band_mm``, which is
    ``border_band_mm``; ``border_band_share`` the area share left out), ``mean_iou`` and ``mean_dice``
    (over GT teeth), ``identification_rate`` (identified GT teeth / GT teeth, see
    :func:`tooth_overlaps`), ``n_gt_teeth``, ``n_pred_teeth``, ``errors_KIND`` (GT teeth not
    identified, by kind of :data:`TOOTH_ERRORS`), the DCD keys of
    :func:`cut_discrepancy` and the keys of :func:`challenge_metrics`. Undefined values are nan,
    a missing cut gives inf (callers writing strict JSON map both to null).
    """
    p, g = _check(mesh, pred, gt)
    teeth = tooth_overlaps(mesh, p, g)
    gt_teeth = [t for t in teeth.values() if t["in_gt"]]
    nan = math.nan
    outside, areas = ~border_band(mesh, g, border_band_mm), mesh.face_areas
    out: dict = {
        "accuracy": face_accuracy(mesh, p, g),
        "teeth_gingiva_accuracy": teeth_gingiva_accuracy(mesh, p, g),
        "teeth_gingiva_accuracy_border_band": area_accuracy(p[outside] > 0, g[outside] > 0, areas[outside]),
        "border_band_mm": float(border_band_mm),
        "border_band_share": float(1.0 - areas[outside].sum() / areas.sum()) if areas.sum() > 0 else nan,
        "mean_iou": float(np.mean([t["iou"] for t in gt_teeth])) if gt_teeth else nan,
        "mean_dice": float(np.mean([t["dice"] for t in gt_teeth])) if gt_teeth else nan,
        "identification_rate": float(np.mean([t["identified"] for t in gt_teeth])) if gt_teeth else nan,
        "n_gt_teeth": len(gt_teeth),
        "n_pred_teeth": int(np.count_nonzero(np.unique(p) > 0)),
    } | {f"errors_{k}": sum(t["error"] == k for t in gt_teeth) for k in TOOTH_ERRORS}
    out.update(cut_discrepancy(mesh, p, g))
    out.update(challenge_metrics(mesh, p, g))
    out["per_tooth"] = {str(k): t for k, t in teeth.items()}
    return out


def evaluate_files(pred_path: str | Path, gt_path: str | Path, border_band_mm: float = BORDER_BAND_MM) -> dict:
    """:func:`evaluate` on two labelled scans of the same mesh (PLY, or OBJ + Teeth3DS JSON).

    The geometry is taken from the ground truth. Raises :class:`~toothseg.errors.InputError` when
    a file carries no labels or the two meshes differ in vertex count, face count or faces.
    """
    from .io import read_scan

    pred, gt = read_scan(pred_path), read_scan(gt_path)
    for s in (pred, gt):
        if s.face_labels is None:
            raise InputError(f"{s.path}: carries no face labels")
    pm, gm = pred.mesh, gt.mesh
    if (pm.n_vertices, pm.n_faces) != (gm.n_vertices, gm.n_faces):
        raise InputError(
            f"{pred.path} ({pm.n_vertices} vertices, {pm.n_faces} faces) and {gt.path} "
            f"({gm.n_vertices} vertices, {gm.n_faces} faces) are not the same mesh"
        )
    if not np.array_equal(pm.faces, gm.faces):
        raise InputError(f"{pred.path} and {gt.path} have the same counts but different faces")
    return evaluate(gm, pred.face_labels, gt.face_labels, border_band_mm)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def to_json(result: dict) -> str:
    """Strict JSON of an :func:`evaluate` result: nan and inf become null."""
    return json.dumps(_jsonable(result), indent=2)


def report_tables(result: dict) -> tuple[Table, Table]:
    """Two rich tables of an :func:`evaluate` result: the scan's metrics, and the teeth."""
    from rich.table import Table

    summary = Table("metric", "value", title="evaluation")
    for k, v in result.items():
        if k != "per_tooth":
            summary.add_row(k, f"{v:.4f}" if isinstance(v, float) else str(v))
    teeth = Table("FDI", "IoU", "Dice", "GT area mm²", "pred area mm²", "identified", title="teeth")
    for k, t in result["per_tooth"].items():
        ident = ("yes" if t["identified"] else f"no ({t['error']})") if t["in_gt"] else "not in GT"
        teeth.add_row(k, f"{t['iou']:.3f}", f"{t['dice']:.3f}", f"{t['gt_area']:.1f}", f"{t['pred_area']:.1f}", ident)
    return summary, teeth
