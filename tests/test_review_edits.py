"""Review edits (toothseg.review.edits) on synthetic arches with exact labels, and the review folder
store (toothseg.review.store)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from toothseg.review.edits import EditError, apply_edit, changed_faces
from toothseg.synth import make_arch


@pytest.fixture(scope="module")
def arch():
    """A lower arch (31-37, 41-47) whose neighbouring crowns touch in a crease (contact=1), so a
    merged pair of teeth is one connected region."""
    a = make_arch("lower", n_faces=16000, seed=2, contact=1.0)
    assert a.teeth == (31, 32, 33, 34, 35, 36, 37, 41, 42, 43, 44, 45, 46, 47)
    return a


def _frozen(a: np.ndarray) -> np.ndarray:
    """A read-only copy: an edit that wrote into its input would raise."""
    out = np.array(a)
    out.setflags(write=False)
    return out


def _edit(arch, edit: dict, labels: np.ndarray | None = None, jaw: str = "lower", confidence=None):
    lab = _frozen(arch.labels if labels is None else labels)
    before = lab.copy()
    new, new_jaw = apply_edit(arch.mesh, lab, jaw, edit, confidence)
    assert np.array_equal(lab, before)
    assert new is not lab and new.shape == lab.shape
    return new, new_jaw


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


# --- whole-tooth relabelling: exact maps -------------------------------------------------------

def test_renumber(arch):
    new, jaw = _edit(arch, {"op": "renumber", "tooth": 37, "to": 38})
    assert jaw == "lower"
    assert np.array_equal(new, np.where(arch.labels == 37, 38, arch.labels))
    with pytest.raises(EditError, match="already exists"):
        _edit(arch, {"op": "renumber", "tooth": 36, "to": 37})


def test_swap(arch):
    gt = arch.labels
    new, _ = _edit(arch, {"op": "swap", "a": 36, "b": 37})
    assert np.array_equal(new, np.select([gt == 36, gt == 37], [37, 36], gt))


def test_shift_moves_the_tooth_and_every_distal_one(arch):
    gt = arch.labels
    new, _ = _edit(arch, {"op": "shift", "tooth": 34, "by": 1})
    expect = np.where((gt >= 34) & (gt <= 37), gt + 1, gt)  # 34..37 -> 35..38; 31-33 and 4x unchanged
    assert np.array_equal(new, expect)
    new, _ = _edit(arch, {"op": "shift", "tooth": 44, "by": 1})
    assert np.array_equal(new, np.where((gt >= 44) & (gt <= 47), gt + 1, gt))


def test_shift_down_into_a_gap(arch):
    gt = arch.labels
    gap = np.where(gt == 33, 0, gt)  # 33 missing: 34..37 may move down one
    new, _ = _edit(arch, {"op": "shift", "tooth": 34, "by": -1}, gap)
    assert np.array_equal(new, np.where((gap >= 34) & (gap <= 37), gap - 1, gap))


@pytest.mark.parametrize("tooth, by, msg", [(34, -1, "onto 33"), (36, 2, "beyond"), (31, -1, "beyond"), (34, 0, "0")])
def test_shift_refused(arch, tooth, by, msg):
    with pytest.raises(EditError, match=msg):
        _edit(arch, {"op": "shift", "tooth": tooth, "by": by})


def test_merge(arch):
    gt = arch.labels
    new, _ = _edit(arch, {"op": "merge", "a": 36, "b": 37})
    assert np.array_equal(new, np.where(gt == 37, 36, gt))
    new, _ = _edit(arch, {"op": "merge", "a": 0, "b": 37})  # a = 0: the tooth becomes gingiva
    assert np.array_equal(new, np.where(gt == 37, 0, gt))


def test_jaw(arch):
    gt = arch.labels
    new, jaw = _edit(arch, {"op": "jaw", "to": "upper"})
    assert jaw == "upper"
    q, t = gt // 10, gt % 10
    assert np.array_equal(new, np.where(q == 3, 20 + t, np.where(q == 4, 10 + t, gt)))  # same side: 3x->2x, 4x->1x
    back, jaw = _edit(arch, {"op": "jaw", "to": "lower"}, new, jaw="upper")
    assert jaw == "lower" and np.array_equal(back, gt)
    with pytest.raises(EditError, match="already"):
        _edit(arch, {"op": "jaw", "to": "lower"})


# --- split: the sticky-teeth cut seeded by a stroke ---------------------------------------------

def _contact_stroke(arch, x: int, y: int, n: int = 10) -> np.ndarray:
    """Faces of tooth x within 1 mm of tooth y (where the two meet), n of them spread along it."""
    c, gt = arch.mesh.face_centroids, arch.labels
    fx = np.flatnonzero(gt == x)
    near = fx[cKDTree(c[gt == y]).query(c[fx])[0] < 1.0]
    assert len(near) >= n
    return near[np.linspace(0, len(near) - 1, n).astype(int)]


@pytest.mark.parametrize("x, y", [(36, 37), (37, 36), (31, 41), (34, 33)])
def test_split_two_merged_teeth(arch, x, y):
    """x and y merged into x; split by a stroke along their contact with to = y: each part matches its
    ground-truth tooth (IoU >= 0.9) and the part toward y along the arch gets y."""
    gt = arch.labels
    merged = np.where(gt == y, x, gt)
    from scipy.sparse.csgraph import connected_components

    sub, _ = arch.mesh.submesh(merged == x)
    assert connected_components(sub.face_adjacency_matrix)[0] == 1  # the cut is not just two components
    new, _ = _edit(arch, {"op": "split", "tooth": x, "stroke": _contact_stroke(arch, x, y).tolist(), "to": y}, merged)
    assert _iou(new == x, gt == x) >= 0.9
    assert _iou(new == y, gt == y) >= 0.9
    assert np.array_equal(new[merged != x], merged[merged != x])  # only the split tooth changes


def test_split_side_face_picks_the_part(arch):
    gt = arch.labels
    merged = np.where(gt == 37, 36, gt)
    side = int(np.flatnonzero(gt == 36)[0])  # a face of the mesial tooth: it gets 'to' = 37
    new, _ = _edit(arch, {"op": "split", "tooth": 36, "stroke": _contact_stroke(arch, 36, 37).tolist(),
                          "to": 37, "side_face": side}, merged)
    assert _iou(new == 37, gt == 36) >= 0.9 and _iou(new == 36, gt == 37) >= 0.9


def test_split_refused(arch):
    gt = arch.labels
    merged = np.where(gt == 37, 36, gt)
    stroke = _contact_stroke(arch, 36, 37).tolist()
    with pytest.raises(EditError, match="does not touch"):
        _edit(arch, {"op": "split", "tooth": 36, "stroke": np.flatnonzero(gt == 0)[:5].tolist(), "to": 37}, merged)
    with pytest.raises(EditError, match="already exists"):
        _edit(arch, {"op": "split", "tooth": 36, "stroke": stroke, "to": 35}, merged)
    with pytest.raises(EditError, match="not on tooth"):
        _edit(arch, {"op": "split", "tooth": 36, "stroke": stroke, "to": 37, "side_face": 0}, merged)


# --- brush: seeded binary cut on a neighbourhood of the stroke -----------------------------------

def _grow(arch, mask: np.ndarray, rings: int) -> np.ndarray:
    """``mask`` grown by ``rings`` vertex rings."""
    vf = arch.mesh.vertex_face_matrix
    for _ in range(rings):
        mask = (vf.T @ ((vf @ mask.astype(float)) > 0).astype(float)) > 0
    return mask


@pytest.mark.parametrize("direction", ["tooth into gingiva", "gingiva into tooth"])
def test_brush_snaps_back_to_the_boundary(arch, direction):
    """A stretch of 46's boundary corrupted by 3 rings (46 grown into the gingiva, or the gingiva
    into 46) within 3 mm of a point; a brush of 5 faces in the middle of it with the right label
    restores >= 90 % of the corrupted faces, and nothing beyond the brush's reach changes."""
    gt, c = arch.labels, arch.mesh.face_centroids
    if direction == "tooth into gingiva":
        strip, wrong, right = _grow(arch, gt == 46, 3) & (gt == 0), 46, 0
    else:
        strip, wrong, right = _grow(arch, gt != 46, 3) & (gt == 46), 0, 46
    centre = c[np.flatnonzero(strip)[strip.sum() // 3]]
    dist = np.linalg.norm(c - centre, axis=1)
    corrupt = strip & (dist < 3.0)
    labels = np.where(corrupt, wrong, gt)
    ci = np.flatnonzero(corrupt)
    stroke = ci[np.argsort(dist[ci])[:5]]
    new, _ = _edit(arch, {"op": "brush", "faces": stroke.tolist(), "to": right}, labels,
                   confidence=np.full(len(gt), 0.99))
    assert corrupt.sum() >= 30
    assert (new[corrupt] == right).mean() >= 0.9
    assert (new[stroke] == right).all()
    reach = cKDTree(c[stroke]).query(c)[0] > 3.0 + 1.0  # radius 3 mm + the ring of held faces
    assert np.array_equal(new[reach], labels[reach])
    assert (new[~corrupt] != gt[~corrupt]).sum() <= 0.1 * corrupt.sum()  # the rest stays where it was


def test_brush_radius_bounds_the_change(arch):
    gt, c = arch.labels, arch.mesh.face_centroids
    stroke = np.flatnonzero(gt == 46)[:3]
    new, _ = _edit(arch, {"op": "brush", "faces": stroke.tolist(), "to": 0, "radius": 1.0})
    moved = changed_faces(gt, new)
    assert set(stroke.tolist()) <= set(moved.tolist())
    assert cKDTree(c[stroke]).query(c[moved])[0].max() <= 1.0


# --- malformed edits ---------------------------------------------------------------------------

@pytest.mark.parametrize("edit, msg", [
    (["renumber"], "JSON object"),
    ({"op": "paint"}, "unknown edit op"),
    ({"tooth": 36, "to": 38}, "unknown edit op"),
    ({"op": "renumber", "tooth": 36}, "needs 'to'"),
    ({"op": "renumber", "tooth": 37, "to": 38, "colour": 1}, "does not take 'colour'"),
    ({"op": "renumber", "tooth": "37", "to": 38}, "integer"),
    ({"op": "renumber", "tooth": 37.0, "to": 38}, "integer"),
    ({"op": "renumber", "tooth": True, "to": 38}, "integer"),
    ({"op": "renumber", "tooth": 37, "to": 18}, "not an FDI number of the lower jaw"),
    ({"op": "renumber", "tooth": 38, "to": 48}, "no tooth 38"),
    ({"op": "renumber", "tooth": 37, "to": 0}, "not an FDI number"),
    ({"op": "swap", "a": 36, "b": 36}, "itself"),
    ({"op": "swap", "a": 16, "b": 36}, "lower jaw"),
    ({"op": "shift", "tooth": 34, "by": 1.0}, "integer"),
    ({"op": "merge", "a": 36, "b": 0}, "not an FDI number"),
    ({"op": "brush", "faces": [0, 1], "to": 19}, "not 0 \\(gingiva\\) or an FDI"),
    ({"op": "brush", "faces": [], "to": 0}, "non-empty list"),
    ({"op": "brush", "faces": 5, "to": 0}, "non-empty list"),
    ({"op": "brush", "faces": [1, True], "to": 0}, "integer face ids"),
    ({"op": "brush", "faces": [1, 2.0], "to": 0}, "integer face ids"),
    ({"op": "brush", "faces": [-1], "to": 0}, "out of range"),
    ({"op": "brush", "faces": [10 ** 9], "to": 0}, "out of range"),
    ({"op": "brush", "faces": [1], "to": 0, "radius": 0}, "radius"),
    ({"op": "brush", "faces": [1], "to": 0, "radius": "3"}, "radius"),
    ({"op": "brush", "faces": [1], "to": 0, "radius": True}, "radius"),
    ({"op": "split", "tooth": 36, "stroke": [1], "to": 37.5}, "integer"),
    ({"op": "split", "tooth": 36, "stroke": [1], "to": 38, "side_face": 10 ** 9}, "out of range"),
    ({"op": "jaw", "to": "middle"}, "'upper' or 'lower'"),
    ({"op": "jaw", "to": 1}, "'upper' or 'lower'"),
])
def test_malformed_edit_refused(arch, edit, msg):
    with pytest.raises(EditError, match=msg) as err:
        _edit(arch, edit)
    assert "\n" not in str(err.value)


def test_bad_arguments_are_value_errors(arch):
    with pytest.raises(ValueError, match="jaw"):
        apply_edit(arch.mesh, arch.labels, "both", {"op": "swap", "a": 36, "b": 37})
    with pytest.raises(ValueError, match="labels"):
        apply_edit(arch.mesh, arch.labels[:-1], "lower", {"op": "swap", "a": 36, "b": 37})


def test_changed_faces():
    assert changed_faces(np.array([0, 11, 11, 12]), np.array([0, 12, 11, 11])).tolist() == [1, 3]
    with pytest.raises(ValueError):
        changed_faces(np.zeros(3), np.zeros(4))
