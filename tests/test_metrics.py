"""Metrics against cases worked out by hand: areas, overlaps, identification, DCD, challenge metrics."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from toothseg.cli import main
from toothseg.io import read_scan, write_ply
from toothseg.labels import area_accuracy
from toothseg.mesh import Mesh
from toothseg.metrics import (
    border_band,
    challenge_metrics,
    cut_discrepancy,
    cut_distances,
    directional_cut_discrepancy,
    evaluate,
    face_accuracy,
    teeth_gingiva_accuracy,
    tooth_overlaps,
)


def _triangles(areas: list[float]) -> Mesh:
    """Disjoint right triangles in z = 0, legs (a, 2): face i has area ``areas[i]``."""
    v, f = [], []
    for i, a in enumerate(areas):
        x0 = 100.0 * i
        v += [[x0, 0, 0], [x0 + a, 0, 0], [x0, 2, 0]]
        f.append([3 * i, 3 * i + 1, 3 * i + 2])
    return Mesh(np.array(v, float), np.array(f))


def _grid(xs: np.ndarray, ys: np.ndarray) -> Mesh:
    """Planar grid with vertex coordinates ``xs`` × ``ys``, each cell split into two triangles."""
    nx, ny = len(xs), len(ys)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    q = (np.arange(nx - 1)[:, None] * ny + np.arange(ny - 1)[None, :]).ravel()
    f = np.concatenate([np.stack([q, q + ny, q + 1], 1), np.stack([q + 1, q + ny, q + ny + 1], 1)])
    return Mesh(v, f)


# --- area-weighted region metrics ------------------------------------------------------------

AREAS = [1.0, 2.0, 3.0, 4.0]  # total 10


def test_face_areas_of_the_hand_mesh() -> None:
    np.testing.assert_allclose(_triangles(AREAS).face_areas, AREAS)


def test_accuracy_and_overlaps_by_hand() -> None:
    m = _triangles(AREAS)
    gt = np.array([0, 11, 11, 12])
    pred = np.array([11, 11, 12, 12])
    # correct: faces 1 (2) and 3 (4) -> 6 / 10; tooth-vs-gingiva wrong only on face 0 (1) -> 9 / 10
    assert face_accuracy(m, pred, gt) == pytest.approx(0.6)
    assert teeth_gingiva_accuracy(m, pred, gt) == pytest.approx(0.9)
    assert area_accuracy(pred[1:], gt[1:], AREAS[1:]) == pytest.approx(6 / 9)  # what the networks report
    assert np.isnan(area_accuracy(pred[:0], gt[:0], AREAS[:0]))
    t = tooth_overlaps(m, pred, gt)
    assert set(t) == {11, 12}
    # 11: G = {1, 2} (5), P = {0, 1} (3), G∩P = {1} (2): IoU 2/6, Dice 4/8; majority on G is 12 (3 > 2)
    assert t[11]["iou"] == pytest.approx(1 / 3)
    assert t[11]["dice"] == pytest.approx(0.5)
    assert (t[11]["gt_area"], t[11]["pred_area"]) == pytest.approx((5.0, 3.0))
    assert not t[11]["identified"]
    # 12: G = {3} (4), P = {2, 3} (7), G∩P = 4: IoU 4/7, Dice 8/11; majority 12, IoU >= 0.5
    assert t[12]["iou"] == pytest.approx(4 / 7)
    assert t[12]["dice"] == pytest.approx(8 / 11)
    assert t[12]["identified"]
    r = evaluate(m, pred, gt)
    assert r["mean_iou"] == pytest.approx((1 / 3 + 4 / 7) / 2)
    assert r["mean_dice"] == pytest.approx((0.5 + 8 / 11) / 2)
    assert r["identification_rate"] == pytest.approx(0.5)
    assert (r["n_gt_teeth"], r["n_pred_teeth"]) == (2, 2)


def test_right_majority_label_with_low_iou_is_not_identified() -> None:
    m = _triangles(AREAS)
    gt = np.array([0, 11, 0, 12])
    pred = np.array([0, 11, 11, 12])  # 11 covers all of its GT face but spills onto 3 mm² of gingiva
    t = tooth_overlaps(m, pred, gt)
    assert t[11]["iou"] == pytest.approx(2 / 5)  # majority label on G is 11, but IoU 0.4 < 0.5
    assert not t[11]["identified"]
    assert t[12]["identified"]
    assert evaluate(m, pred, gt)["identification_rate"] == pytest.approx(0.5)


def test_error_kinds() -> None:
    m = _triangles(np.ones(8))
    gt = np.array([11, 11, 12, 12, 13, 13, 14, 14])
    # 11 outlined but numbered 21; 12 right; 13 and 14 merged under 14's number (14 itself at IoU 2/4
    # is still identified)
    pred = np.array([21, 21, 12, 12, 14, 14, 14, 14])
    t = tooth_overlaps(m, pred, gt)
    assert t[11]["error"] == "number" and t[21]["error"] == "extra"
    assert t[12]["identified"] and t[12]["error"] == ""
    assert t[13]["error"] == "merged" and t[14]["error"] == ""
    assert tooth_overlaps(m, np.array([0, 0, 12, 12, 13, 13, 14, 14]), gt)[11]["error"] == "missed"
    assert tooth_overlaps(m, np.array([11, 11, 11, 11, 11, 13, 14, 14]), gt)[11]["error"] == "outline"  # IoU 2/5
    r = evaluate(m, pred, gt)
    assert (r["errors_number"], r["errors_merged"], r["errors_missed"], r["errors_outline"]) == (1, 1, 0, 0)


def test_tooth_only_in_prediction_is_listed_but_not_averaged() -> None:
    m = _triangles(AREAS)
    gt = np.array([0, 0, 11, 11])
    pred = np.array([0, 21, 11, 11])
    r = evaluate(m, pred, gt)
    assert r["per_tooth"]["21"] == {
        "iou": 0.0, "dice": 0.0, "gt_area": 0.0, "pred_area": 2.0, "in_gt": False, "identified": False,
        "error": "extra",
    }
    assert r["mean_iou"] == 1.0 and r["n_gt_teeth"] == 1 and r["n_pred_teeth"] == 2


def test_grid_accuracy_fractions_and_majority_tie() -> None:
    m = _grid(np.arange(5.0), np.arange(5.0))  # 4 × 4 unit cells, 32 faces of 0.5 mm², 16 mm²
    cx = m.face_centroids[:, 0]
    gt = np.where(cx < 2, 11, 0)  # 8 mm²
    under = np.where(cx < 1, 11, 0)  # the column 1 < x < 2 (4 mm²) goes to gingiva
    assert face_accuracy(m, under, gt) == pytest.approx(12 / 16)
    t = tooth_overlaps(m, under, gt)[11]
    assert (t["iou"], t["dice"]) == pytest.approx((4 / 8, 8 / 12))
    assert not t["identified"]  # on G, 11 and 0 cover 4 mm² each: the tie goes to gingiva
    over = np.where(cx < 3, 11, 0)  # 4 mm² of gingiva taken as 11
    assert face_accuracy(m, over, gt) == pytest.approx(12 / 16)
    t = tooth_overlaps(m, over, gt)[11]
    assert (t["iou"], t["dice"]) == pytest.approx((8 / 12, 16 / 20))
    assert t["identified"]


def test_teeth_gingiva_accuracy_with_the_border_band_left_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    h = 0.1  # 10 × 4 mm, 0.1 mm cells: tooth 11 left of x = 4 (the only border), 40 mm² in all
    m = _grid(np.arange(0, 10 + h / 2, h), np.arange(0, 4 + h / 2, h))
    cx = m.face_centroids[:, 0]
    gt = np.where(cx < 4, 11, 0)
    pred = np.where((cx < 4.3) | ((cx >= 7) & (cx < 8)), 11, 0)  # 1.2 mm² wrong at the border, 4 mm² far from it
    band = border_band(m, gt, 0.5)  # the centroids within 0.5 mm of x = 4: the cells 3.5 < x < 4.5
    np.testing.assert_array_equal(band, np.abs(cx - 4) < 0.5)
    r = evaluate(m, pred, gt)
    assert r["teeth_gingiva_accuracy"] == pytest.approx(1 - 5.2 / 40)  # the plain one stays
    assert r["teeth_gingiva_accuracy_border_band"] == pytest.approx(1 - 4 / 36)  # 36 mm² outside the band
    assert (r["border_band_mm"], r["border_band_share"]) == pytest.approx((0.5, 4 / 40))
    narrow = evaluate(m, pred, gt, border_band_mm=0.2)  # 3.8 < x < 4.2 left out: 0.4 + 4 mm² wrong of 38.4
    assert narrow["teeth_gingiva_accuracy_border_band"] == pytest.approx(1 - 4.4 / 38.4)
    assert evaluate(m, pred, gt, 0.0)["teeth_gingiva_accuracy_border_band"] == pytest.approx(1 - 5.2 / 40)
    assert not border_band(m, np.zeros(m.n_faces, int)).any()  # no tooth, no border

    write_ply(tmp_path / "gt.ply", m, gt)
    write_ply(tmp_path / "pred.ply", m, pred)
    files = [str(tmp_path / "pred.ply"), str(tmp_path / "gt.ply")]
    assert main(["evaluate", *files, "--json", "--border-band", "0.2"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["teeth_gingiva_accuracy_border_band"] == pytest.approx(1 - 4.4 / 38.4) and r["border_band_mm"] == 0.2
    for bad in ("-1", "nan", "wide"):
        assert main(["evaluate", *files, "--border-band", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("toothseg: error:") and "--border-band" in err[0]


# --- Directional Cut Discrepancy -------------------------------------------------------------


@pytest.mark.parametrize("h, d", [(1.0, 2.0), (0.25, 0.5), (0.25, 1.75)])
def test_dcd_of_a_straight_boundary_moved_by_d(h: float, d: float) -> None:
    m = _grid(np.arange(0, 10 + h / 2, h), np.arange(0, 4 + h / 2, h))
    cx = m.face_centroids[:, 0]
    gt = np.where(cx < 4, 11, 0)
    pred = np.where(cx < 4 + d, 11, 0)
    # both cuts are vertical lines on grid edges, midpoints aligned: exact up to float rounding
    r = cut_discrepancy(m, pred, gt)
    assert r["dcd_pred_to_gt"] == pytest.approx(d, abs=1e-9)
    assert r["dcd_gt_to_pred"] == pytest.approx(d, abs=1e-9)
    assert r["dcd_mean"] == pytest.approx(d, abs=1e-9)


def test_dcd_of_an_oblique_boundary_within_one_cell() -> None:
    h, d = 0.1, 1.0
    m = _grid(np.arange(0, 6 + h / 2, h), np.arange(0, 6 + h / 2, h))
    n = np.array([np.cos(0.5), np.sin(0.5), 0.0])
    s = m.face_centroids @ n
    gt = np.where(s < 3, 11, 0)
    pred = np.where(s < 3 + d, 11, 0)
    # staircase cuts: each midpoint is within half a cell of its line, and the errors average out;
    # tolerance a quarter cell (measured: 0.0007 mm off)
    r = cut_discrepancy(m, pred, gt)
    assert abs(r["dcd_pred_to_gt"] - d) < h / 4
    assert abs(r["dcd_gt_to_pred"] - d) < h / 4


def test_dcd_is_weighted_by_edge_length() -> None:
    # columns of width 1; rows of height 1 (0 < y < 1) and 2 (1 < y < 3)
    m = _grid(np.arange(11.0), np.array([0.0, 1.0, 3.0]))
    c = m.face_centroids
    gt = np.where(c[:, 0] < 5, 11, 0)  # cut: x = 5, edges of length 1 (mid y 0.5) and 2 (mid y 2)
    pred = np.where(c[:, 0] < np.where(c[:, 1] < 1, 7, 5), 11, 0)
    # pred cut: (7, 0.5) len 1, (5.5, 1) len 1, (6.5, 1) len 1, (5, 2) len 2
    # gt => pred: (5, 0.5) -> (5.5, 1): √0.5; (5, 2) -> 0.  Weighted (1·√0.5 + 2·0) / 3
    assert directional_cut_discrepancy(m, gt, pred) == pytest.approx(math.sqrt(0.5) / 3)
    # pred => gt: 2, √0.5, √(1.5² + 0.5²), 0 with weights 1, 1, 1, 2
    expected = (2 + math.sqrt(0.5) + math.sqrt(2.5) + 0) / 5
    assert directional_cut_discrepancy(m, pred, gt) == pytest.approx(expected)


def test_cut_distances_per_edge_by_hand() -> None:
    # the mesh and cuts of test_dcd_is_weighted_by_edge_length
    m = _grid(np.arange(11.0), np.array([0.0, 1.0, 3.0]))
    c = m.face_centroids
    gt = np.where(c[:, 0] < 5, 11, 0)
    pred = np.where(c[:, 0] < np.where(c[:, 1] < 1, 7, 5), 11, 0)
    d, w = cut_distances(m, pred, gt)
    # pred cut edges (7, 0.5) len 1 -> 2; (5.5, 1) len 1 -> √0.5; (6.5, 1) len 1 -> √2.5; (5, 2) len 2 -> 0
    got = sorted(zip(np.round(d, 9), np.round(w, 9)))
    assert got == sorted([(0.0, 2.0), (round(math.sqrt(0.5), 9), 1.0), (2.0, 1.0), (round(math.sqrt(2.5), 9), 1.0)])
    # share of the cut's length within 0.75 mm of the other cut: (2 + 1) / 5
    assert w[d < 0.75].sum() / w.sum() == pytest.approx(3 / 5)
    assert directional_cut_discrepancy(m, pred, gt) == pytest.approx(np.average(d, weights=w))
    none = np.zeros(m.n_faces, int)
    d0, w0 = cut_distances(m, none, gt)
    assert len(d0) == len(w0) == 0
    d1, w1 = cut_distances(m, gt, none)
    assert len(d1) == 2 and np.isinf(d1).all() and w1.sum() == pytest.approx(3.0)


def test_dcd_identical_and_empty_cuts() -> None:
    m = _grid(np.arange(5.0), np.arange(5.0))
    lab = np.where(m.face_centroids[:, 0] < 2, 11, 0)
    none = np.zeros(m.n_faces, int)
    assert cut_discrepancy(m, lab, lab) == {"dcd_pred_to_gt": 0.0, "dcd_gt_to_pred": 0.0, "dcd_mean": 0.0}
    assert cut_discrepancy(m, none, none)["dcd_mean"] == 0.0
    r = cut_discrepancy(m, none, lab)
    assert r["dcd_pred_to_gt"] == r["dcd_gt_to_pred"] == r["dcd_mean"] == math.inf


# --- 3DTeethSeg'22 challenge metrics ---------------------------------------------------------

TETRA = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
TETRA_F = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
OCTA = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
OCTA_F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])


def _solids(parts: list[tuple[np.ndarray, np.ndarray, tuple[float, float, float]]]) -> tuple[Mesh, np.ndarray]:
    """Disjoint closed solids; returns the mesh and each face's part index. Every vertex of a part
    only touches that part's faces, so vertex labels = the part's face label."""
    v, f, part, off = [], [], [], 0
    for i, (pv, pf, centre) in enumerate(parts):
        v.append(pv + np.array(centre))
        f.append(pf + off)
        part.append(np.full(len(pf), i))
        off += len(pv)
    return Mesh(np.concatenate(v), np.concatenate(f)), np.concatenate(part)


def test_challenge_metrics_missing_tooth_and_wrong_number() -> None:
    # parts: gingiva tetra, teeth A (11), B (12), C (13) = tetras centred on x = 0, 10, 20
    m, part = _solids([(TETRA, TETRA_F, (0, 0, -20)), (TETRA, TETRA_F, (0, 0, 0)),
                       (TETRA, TETRA_F, (10, 0, 0)), (TETRA, TETRA_F, (20, 0, 0))])
    gt = np.array([0, 11, 12, 13])[part]
    pred = np.array([0, 11, 21, 0])[part]  # B numbered 21, C missed
    r = challenge_metrics(m, pred, gt)
    # TSA = micro F1 = vertex accuracy: C's 4 of 16 vertices wrong (the tooth-class F1 would be 0.8)
    assert r["tsa"] == pytest.approx(12 / 16)
    # tooth size of a tetra (corners ±1): sqrt(4 · 1) = 2 per axis; C unmatched: 5 · ||(2,2,2)||
    assert r["tla"] == pytest.approx(5 * 2 * math.sqrt(3) / 3)
    assert r["tla_score"] == pytest.approx(math.exp(-10 * math.sqrt(3) / 3))
    # TIR over the 2 matched pairs: A right, B wrong number -> 1/2 (the missed C does not count)
    assert r["tir"] == pytest.approx(0.5)
    assert r["challenge_score"] == pytest.approx((0.75 + math.exp(-10 * math.sqrt(3) / 3) + 0.5) / 3)
    # corrected: F1 per GT tooth (1, 1, 0); TIR over the 3 GT teeth
    assert r["tsa_instance_f1"] == pytest.approx(2 / 3)
    assert r["tir_all_gt"] == pytest.approx(1 / 3)


def test_challenge_metrics_displaced_centroid_and_tooth_size() -> None:
    # A is an octahedron (6 vertices at ±1 on the axes): size sqrt(2) per axis, extent 2 per axis
    m, part = _solids([(TETRA, TETRA_F, (0, 0, -2)), (OCTA, OCTA_F, (0, 0, 0)),
                       (TETRA, TETRA_F, (10, 0, 0)), (TETRA, TETRA_F, (20, 0, 0))])
    gt = np.array([0, 11, 12, 13])[part]
    pred = np.array([11, 11, 12, 13])[part]  # the gingiva tetra joins A: centroid (0, 0, -0.8)
    r = challenge_metrics(m, pred, gt)
    assert r["tsa"] == pytest.approx(14 / 18)
    d = 0.8 / math.sqrt(2)  # 0.566 >= 0.5: A not identified by the script's rule
    assert r["tla"] == pytest.approx(d / 3)
    assert r["tir"] == pytest.approx(2 / 3)
    # corrected TIR: 0.8 / 2 = 0.4 < 0.5 -> A identified; F1(A) = 2·6 / (6 + 10)
    assert r["tir_all_gt"] == pytest.approx(1.0)
    assert r["tsa_instance_f1"] == pytest.approx((0.75 + 1 + 1) / 3)


def test_challenge_metrics_without_predicted_or_gt_teeth() -> None:
    m, part = _solids([(TETRA, TETRA_F, (0, 0, -20)), (TETRA, TETRA_F, (0, 0, 0))])
    gt = np.array([0, 11])[part]
    none = np.zeros(m.n_faces, int)
    r = challenge_metrics(m, none, gt)
    assert r["tsa"] == pytest.approx(0.5)
    assert r["tla"] == pytest.approx(5 * 2 * math.sqrt(3))
    assert r["tir"] == 0.0 and r["tir_all_gt"] == 0.0 and r["tsa_instance_f1"] == 0.0
    r = challenge_metrics(m, gt, none)
    assert r["tsa"] == pytest.approx(0.5)
    assert math.isnan(r["tla"]) and math.isnan(r["tir"])


def test_challenge_metrics_perfect_prediction() -> None:
    m, part = _solids([(TETRA, TETRA_F, (0, 0, -20)), (OCTA, OCTA_F, (0, 0, 0)), (TETRA, TETRA_F, (9, 1, 2))])
    gt = np.array([0, 31, 32])[part]
    r = challenge_metrics(m, gt, gt)
    assert r == {"tsa": 1.0, "tla": 0.0, "tla_score": 1.0, "tir": 1.0, "challenge_score": 1.0,
                 "tsa_instance_f1": 1.0, "tir_all_gt": 1.0}


# The two cases below are the committed check that `challenge_metrics` computes what the challenge
# computed. Expected values are worked out by hand from the formulas of the challenge's published
# evaluation script (abenhamadou/3DTeethSeg22_challenge, evaluation/evaluation.py, commit fd3bbdba,
# the code that ranked the entries), per jaw, on vertex labels:
#   centroid c = mean of the tooth's vertices; size s = sqrt(sum_i (c - p_i)^2), per axis (GT only);
#   pairs = Hungarian assignment on the GT-to-predicted centroid distances, no distance limit;
#   TLA = mean over GT teeth of ||(c_gt - c_pred) / s|| if paired, else 5 ||s||; scored as exp(-TLA);
#   TSA = f1_score(gt != 0, pred != 0, average="micro") = binary vertex accuracy;
#   TIR = #(pairs with ||(c_gt - c_pred) / s|| < 0.5 and the same label) / #pairs;
#   score = (TSA + exp(-TLA) + TIR) / 3.
# The challenge's prose (3dteethseg.grand-challenge.org/Evaluation and the script's docstrings)
# describes TSA as the mean F1 over tooth instances, TIR over all GT teeth and the pairing as "the
# closest" centroid; the script does otherwise, as above. `tsa_instance_f1` and `tir_all_gt` are the
# prose's versions (TIR with the GT tooth's bounding-box extent as its size). Tetra corners are
# centre + (±1, ±1, ±1): s = sqrt(4 · 1) = 2 on every axis, extent 2.


def test_challenge_metrics_by_hand_merged_and_spurious_teeth() -> None:
    # parts (4 vertices each): gingiva G (0,0,-20); GT teeth A = 11 (0,0,0), B = 12 (10,0,0),
    # C = 13 (20,0,0); gingiva S (20,30,0), buccal of C
    m, part = _solids([(TETRA, TETRA_F, (0, 0, -20)), (TETRA, TETRA_F, (0, 0, 0)), (TETRA, TETRA_F, (10, 0, 0)),
                       (TETRA, TETRA_F, (20, 0, 0)), (TETRA, TETRA_F, (20, 30, 0))])
    gt = np.array([0, 11, 12, 13, 0])[part]
    pred = np.array([0, 11, 11, 13, 14])[part]  # A and B merged as 11; C right; S a spurious 14
    r = challenge_metrics(m, pred, gt)
    # TSA: S's 4 of the 20 vertices wrong -> 16/20 (the tooth-class F1 would be 2·12 / (2·12 + 4) = 6/7)
    assert r["tsa"] == pytest.approx(0.8, abs=1e-12)
    # predicted centroids P11 (5,0,0), P13 (20,0,0), P14 (20,30,0); distances (rows A, B, C):
    #   A: 5, 20, sqrt(1300) = 36.06   B: 5, 10, sqrt(1000) = 31.62   C: 15, 0, 30
    # assignments: A-P11 B-P14 C-P13 = 36.62 (the least), A-P14 B-P11 C-P13 = 41.06, A-P11 B-P13 C-P14 = 45, ...
    # so B is paired with the spurious tooth although P11 is its closest centroid.
    # TLA terms: A ||(-5,0,0)/2|| = 2.5; B ||(-10,-30,0)/2|| = sqrt(250); C 0
    tla = (2.5 + math.sqrt(250.0) + 0.0) / 3  # = 6.103796100280633
    assert tla == pytest.approx(6.103796100280633, abs=1e-12)
    assert r["tla"] == pytest.approx(tla, abs=1e-12)
    assert r["tla_score"] == pytest.approx(math.exp(-6.103796100280633), rel=1e-12)
    # TIR: 3 pairs, only C-P13 within 0.5 and labelled alike -> 1/3
    assert r["tir"] == pytest.approx(1 / 3, abs=1e-12)
    assert r["challenge_score"] == pytest.approx((0.8 + math.exp(-tla) + 1 / 3) / 3, rel=1e-12)
    # prose versions: F1 per GT tooth with its pair: A 2·4/(4+8) = 2/3, B 0, C 1 -> 5/9;
    # TIR over the 3 GT teeth with extent 2: A 5/2 and B no, C yes -> 1/3
    assert r["tsa_instance_f1"] == pytest.approx(5 / 9, abs=1e-12)
    assert r["tir_all_gt"] == pytest.approx(1 / 3, abs=1e-12)


def test_challenge_metrics_by_hand_size_is_per_axis() -> None:
    # GT teeth A = 11 at (0,0,0) and B = 12 at (20,0,0), each an octahedron stretched along x:
    # vertices (±4,0,0), (0,±1,0), (0,0,±1): s = (sqrt(32), sqrt(2), sqrt(2)) = (4√2, √2, √2),
    # extent (8, 2, 2). Gingiva tetras GA at (3,0,0) and GB at (20,3,0) are predicted as part of A
    # and of B: each predicted centroid moves by 4·3/10 = 1.2 mm, along x for A, along y for B.
    o = OCTA * np.array([4.0, 1.0, 1.0])
    m, part = _solids([(o, OCTA_F, (0, 0, 0)), (o, OCTA_F, (20, 0, 0)),
                       (TETRA, TETRA_F, (3, 0, 0)), (TETRA, TETRA_F, (20, 3, 0))])
    gt = np.array([11, 12, 0, 0])[part]
    pred = np.array([11, 12, 11, 12])[part]
    r = challenge_metrics(m, pred, gt)
    # TSA: GA's and GB's 8 of the 20 vertices wrong -> 12/20
    assert r["tsa"] == pytest.approx(0.6, abs=1e-12)
    # pairs A-P11 (1.2 mm), B-P12 (1.2 mm); normalised: A 1.2/(4√2) = 0.2121, B 1.2/√2 = 0.8485
    # TLA = (0.2121 + 0.8485)/2 = 1.2 · (5 / (4√2)) / 2 = 0.75/√2 = 0.5303300858899106
    assert r["tla"] == pytest.approx(0.75 / math.sqrt(2), abs=1e-12)
    assert r["tla"] == pytest.approx(0.5303300858899106, abs=1e-12)
    assert r["tla_score"] == pytest.approx(math.exp(-0.75 / math.sqrt(2)), rel=1e-12)
    # TIR: the same 1.2 mm passes along x (0.21 < 0.5) and fails along y (0.85) -> 1/2
    assert r["tir"] == pytest.approx(0.5, abs=1e-12)
    assert r["challenge_score"] == pytest.approx((0.6 + math.exp(-0.75 / math.sqrt(2)) + 0.5) / 3, rel=1e-12)
    # prose versions: F1 = 2·6/(6+10) = 0.75 for both; extent: A 1.2/8 = 0.15 yes, B 1.2/2 = 0.6 no
    assert r["tsa_instance_f1"] == pytest.approx(0.75, abs=1e-12)
    assert r["tir_all_gt"] == pytest.approx(0.5, abs=1e-12)


# --- files and the command line ---------------------------------------------------------------


def test_cli_evaluate_json_and_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = _grid(np.arange(5.0), np.arange(5.0))
    cx = m.face_centroids[:, 0]
    write_ply(tmp_path / "gt.ply", m, np.where(cx < 2, 11, 0))
    write_ply(tmp_path / "pred.ply", m, np.where(cx < 1, 11, 0))
    assert main(["evaluate", str(tmp_path / "pred.ply"), str(tmp_path / "gt.ply"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["accuracy"] == pytest.approx(0.75)
    assert r["dcd_mean"] == pytest.approx(1.0)
    assert r["per_tooth"]["11"]["iou"] == pytest.approx(0.5)
    assert main(["evaluate", str(tmp_path / "pred.ply"), str(tmp_path / "gt.ply")]) == 0
    out = capsys.readouterr().out
    assert "accuracy" in out and "0.7500" in out and "tir_all_gt" in out


def test_cli_evaluate_missing_cut_is_null_in_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = _grid(np.arange(5.0), np.arange(5.0))
    write_ply(tmp_path / "gt.ply", m, np.where(m.face_centroids[:, 0] < 2, 11, 0))
    write_ply(tmp_path / "pred.ply", m, np.zeros(m.n_faces, int))
    assert main(["evaluate", str(tmp_path / "pred.ply"), str(tmp_path / "gt.ply"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["dcd_mean"] is None and r["tir"] == 0.0


def test_cli_evaluate_refuses_different_meshes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = _grid(np.arange(5.0), np.arange(5.0)), _grid(np.arange(6.0), np.arange(5.0))
    write_ply(tmp_path / "a.ply", a, np.zeros(a.n_faces, int))
    write_ply(tmp_path / "b.ply", b, np.zeros(b.n_faces, int))
    assert main(["evaluate", str(tmp_path / "a.ply"), str(tmp_path / "b.ply")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not the same mesh" in err[0]


def test_cli_evaluate_refuses_unlabelled_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = _grid(np.arange(5.0), np.arange(5.0))
    write_ply(tmp_path / "a.ply", m)
    write_ply(tmp_path / "b.ply", m, np.zeros(m.n_faces, int))
    assert main(["evaluate", str(tmp_path / "a.ply"), str(tmp_path / "b.ply")]) == 2
    assert "no face labels" in capsys.readouterr().err


def test_real_scan_against_itself_and_a_dropped_tooth(shared_data: Path) -> None:
    scan = read_scan(next(iter(sorted((shared_data / "ios3d").glob("*.ply")))))
    m, gt = scan.mesh, scan.face_labels
    r = evaluate(m, gt, gt)
    assert r["accuracy"] == pytest.approx(1.0) and r["dcd_mean"] == 0.0 and r["challenge_score"] == 1.0
    pred = gt.copy()
    pred[gt == gt.max()] = 0
    r = evaluate(m, pred, gt)
    assert r["identification_rate"] == pytest.approx((r["n_gt_teeth"] - 1) / r["n_gt_teeth"])
    assert r["tir"] == 1.0  # the challenge TIR ignores the missed tooth ...
    assert r["tir_all_gt"] < 1.0  # ... the corrected one does not
    assert r["dcd_pred_to_gt"] == 0.0 < r["dcd_gt_to_pred"]


def test_synthetic_arch_with_swapped_and_missing_teeth() -> None:
    synth = pytest.importorskip("toothseg.synth")
    arch = synth.make_arch("lower", n_faces=5000, seed=1)
    m, gt = arch.mesh, arch.labels
    teeth = np.unique(gt[gt > 0])
    assert {31, 41, 37} <= set(teeth.tolist())
    pred = gt.copy()
    pred[gt == 31], pred[gt == 41], pred[gt == 37] = 41, 31, 0  # two numbers swapped, one tooth missed
    a, n = m.face_areas, len(teeth)
    r = evaluate(m, pred, gt)
    assert r["accuracy"] == pytest.approx(1 - a[np.isin(gt, [31, 41, 37])].sum() / a.sum())
    assert r["teeth_gingiva_accuracy"] == pytest.approx(1 - a[gt == 37].sum() / a.sum())
    assert r["identification_rate"] == pytest.approx((n - 3) / n)
    assert r["mean_iou"] == pytest.approx((n - 3) / n)
    assert r["dcd_pred_to_gt"] == 0.0 < r["dcd_gt_to_pred"]  # the predicted cut is part of the true one
    # challenge: 13 matched pairs, the two swapped ones wrong; corrected TIR counts the missed tooth
    assert r["tir"] == pytest.approx((n - 3) / (n - 1))
    assert r["tir_all_gt"] == pytest.approx((n - 3) / n)
    assert r["tsa_instance_f1"] == pytest.approx((n - 1) / n)


def test_cli_evaluate_obj_with_teeth3ds_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from toothseg.io import write_mesh

    m = _grid(np.arange(5.0), np.arange(5.0))
    gt = np.where(m.face_centroids[:, 0] < 2, 11, 0)
    write_mesh(tmp_path / "pred.obj", m, gt, jaw="upper")  # OBJ + pred.json beside it
    write_ply(tmp_path / "gt.ply", m, gt)
    assert main(["evaluate", str(tmp_path / "pred.obj"), str(tmp_path / "gt.ply"), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["accuracy"] == 1.0 and r["dcd_mean"] == 0.0
