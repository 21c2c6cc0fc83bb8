"""Boundary-aware simplification and back-projection on synthetic arches."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg.mesh import Mesh
from toothseg.regions import BOUNDARY, GINGIVA, rough_regions
from toothseg.simplify import (
    DEFAULT_TARGET_FACES, Simplifier, backproject, carry, qem_decimate, quality_from_weights, simplify, subdivide, upsample,
)
from toothseg.synth import make_arch


@pytest.fixture(scope="module")
def arch():
    a = make_arch("upper", n_faces=60000, seed=6)
    return a, rough_regions(a.mesh).codes


@pytest.fixture(scope="module")
def simplified(arch):
    a, codes = arch
    return {mode: Simplifier(mode=mode, target_faces=8000).simplify(a.mesh, codes) for mode in ("boundary", "uniform")}


def _density(original: Mesh, codes: np.ndarray, simple: Mesh) -> np.ndarray:
    """Faces per mm² of the simplified mesh in each region (regions carried by nearest centroid)."""
    rc = backproject(original, simple, codes)
    return np.array([(rc == k).sum() / simple.face_areas[rc == k].sum() for k in range(3)])


def test_hits_target_face_count(simplified):
    for mode, s in simplified.items():
        assert abs(s.n_faces - 8000) <= 8, mode


def test_keeps_the_surface(arch, simplified):
    a, _ = arch
    for mode, s in simplified.items():
        assert abs(s.area / a.mesh.area - 1) < 0.01, mode
        # faces keep the orientation of the surface they replace (no folds)
        near = backproject(a.mesh, s, np.arange(a.mesh.n_faces))
        agree = np.einsum("ij,ij->i", s.face_normals, a.mesh.face_normals[near]) > 0
        assert s.face_areas[agree].sum() / s.area > 0.99, mode


def test_flat_subdivided_patches_do_not_fold():
    # exactly flat, finely subdivided regions once collapsed into folded faces of 100s of mm²
    import trimesh

    a = make_arch("lower", n_faces=5000, seed=3)
    v, f = trimesh.remesh.subdivide(*trimesh.remesh.subdivide(a.mesh.vertices, a.mesh.faces))
    m = Mesh(v, f)
    s = Simplifier("uniform", target_faces=8000).simplify(m)
    assert abs(s.area / m.area - 1) < 0.01
    assert s.face_areas.max() < 20 * a.mesh.face_areas.max()


def test_boundary_band_keeps_five_times_gingiva_density(arch, simplified):
    a, codes = arch
    d = _density(a.mesh, codes, simplified["boundary"])
    assert d[BOUNDARY] > 5 * d[GINGIVA]
    u = _density(a.mesh, codes, simplified["uniform"])
    assert d[BOUNDARY] / d[GINGIVA] > u[BOUNDARY] / u[GINGIVA]


def test_round_trip_keeps_labels(arch, simplified):
    a, _ = arch
    area = a.mesh.face_areas
    for mode, s in simplified.items():
        carried = backproject(a.mesh, s, a.labels)
        back = backproject(s, a.mesh, carried)
        assert area[back == a.labels].sum() / area.sum() > 0.98, mode


def test_no_op_at_or_below_target():
    a = make_arch("lower", n_faces=4000, seed=1)
    assert simplify(a.mesh, np.zeros(a.mesh.n_faces, dtype=np.int8)) is a.mesh
    assert Simplifier(target_faces=a.mesh.n_faces).simplify(a.mesh, np.zeros(a.mesh.n_faces)) is a.mesh


def test_target_by_ratio_and_default():
    assert Simplifier(ratio=0.2).target(250_000) == 50_000
    assert Simplifier().target(250_000) == DEFAULT_TARGET_FACES
    with pytest.raises(ValueError):
        Simplifier(ratio=0.2, target_faces=1000)
    with pytest.raises(ValueError):
        Simplifier(mode="fancy")


def test_boundary_mode_needs_codes(arch):
    a, _ = arch
    with pytest.raises(ValueError):
        Simplifier(target_faces=1000).simplify(a.mesh)


def test_quality_makes_pymeshlab_factor_equal_the_weight():
    w = np.array([1.0, 20.0, 100.0, 500.0])
    q = quality_from_weights(w)
    np.testing.assert_allclose(1 + 99 * q**2, [1.0, 20.0, 100.0, 100.0])
    assert q.max() == 1.0  # the [0, 1] rescaling leaves it unchanged


def test_backproject_is_exact_on_identical_meshes():
    a = make_arch("upper", n_faces=5000, seed=2)
    m = a.mesh
    for k in (1, 3):
        np.testing.assert_array_equal(backproject(m, m, a.labels, k=k), a.labels)
    probs = np.random.default_rng(0).dirichlet(np.ones(5), m.n_faces)
    np.testing.assert_allclose(backproject(m, m, probs, k=1), probs)
    out = backproject(m, m, probs, k=4)
    assert out.shape == probs.shape
    np.testing.assert_allclose(out.sum(axis=1), 1.0)


def test_backproject_checks_lengths():
    a = make_arch("upper", n_faces=5000, seed=2)
    with pytest.raises(ValueError):
        backproject(a.mesh, a.mesh, a.labels[:-1])


def test_upsample_keeps_the_surface_and_maps_back_exactly():
    a = make_arch("upper", n_faces=3000, seed=2)
    fine = upsample(a.mesh, 10000)
    assert fine.n_faces == a.mesh.n_faces * 4 >= 10000  # one level: each face into four
    assert fine.area == pytest.approx(a.mesh.area, rel=1e-9)
    labels = backproject(a.mesh, fine, a.labels)  # every sub-face takes its parent's label
    assert np.array_equal(backproject(fine, a.mesh, labels), a.labels)
    assert upsample(fine, 10000) is fine


def test_subdivide_carries_labels_to_the_children():
    import trimesh

    a = make_arch("lower", n_faces=2000, seed=3)
    fine, labels = subdivide(a.mesh, 2, a.labels)
    assert fine.n_faces == 16 * a.mesh.n_faces and len(labels) == fine.n_faces
    v, f, index = trimesh.remesh.subdivide(a.mesh.vertices, a.mesh.faces, return_index=True)
    parent = np.empty(len(f), dtype=np.int64)
    for k, new in index.items():  # trimesh's own record of which parent each new face has
        parent[new] = k
    once, once_labels = subdivide(a.mesh, 1, a.labels)
    assert np.array_equal(once.faces, f) and np.array_equal(once_labels, a.labels[parent])
    assert np.array_equal(backproject(fine, a.mesh, labels), a.labels)
    assert subdivide(a.mesh, 0, a.labels)[0] is a.mesh


def test_pre_decimation_only_above_threshold(arch):
    a, _ = arch  # 60k faces
    assert Simplifier(pre_decimate=4.0).pre_decimated(a.mesh) is a.mesh  # 60k ≤ 4 × 16k: untouched
    assert Simplifier(target_faces=8000, pre_decimate=None).pre_decimated(a.mesh) is a.mesh  # off
    small = Simplifier(target_faces=8000, pre_decimate=4.0).pre_decimated(a.mesh)
    assert abs(small.n_faces - 32000) <= 8
    with pytest.raises(ValueError):
        Simplifier(pre_decimate=1.0)


def test_pre_decimation_keeps_a_clean_surface_and_its_border(arch):
    a, _ = arch
    m = a.mesh
    s = qem_decimate(m, 20000)
    assert abs(s.n_faces - 20000) <= 8
    assert abs(s.area / m.area - 1) < 0.01
    assert s.face_areas.min() > 0
    assert np.unique(s.faces).size == s.n_vertices  # no unreferenced vertices
    edges = np.sort(s.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    assert count.max() <= 2  # edge-manifold
    # the open border is kept in place: the same border vertices, at the same positions
    border = lambda mesh: np.unique(np.round(mesh.vertices[np.unique(mesh.border_edges)], 9), axis=0)  # noqa: E731
    np.testing.assert_array_equal(border(s), border(m))
    near = backproject(m, s, np.arange(m.n_faces))
    agree = np.einsum("ij,ij->i", s.face_normals, m.face_normals[near]) > 0
    assert s.face_areas[agree].sum() / s.area > 0.99  # no folds


@pytest.mark.slow
def test_pre_decimated_scan_keeps_its_accuracy():
    """A 60k-face arch with pre-decimation forced on (2 × 16k: the regions and the weighted pass on
    32k faces): area accuracy 0.99625 against 0.99601 with it off when this floor was set."""
    from toothseg.pipeline import Segmenter

    a = make_arch("lower", n_faces=60000, seed=7)
    seg = Segmenter(pre_decimate=2.0).segment(a.mesh, jaw="lower")
    assert seg.labels.shape == (a.mesh.n_faces,)
    assert seg.teeth == sorted(set(np.unique(a.labels)) - {0})
    assert np.average(seg.labels == a.labels, weights=a.mesh.face_areas) >= 0.994  # off's 0.996 − 0.2 point


def test_nearest_faces_is_backproject():
    from toothseg.simplify import nearest_faces

    a = make_arch("upper", n_faces=6000, seed=2)
    small = Simplifier("uniform", target_faces=2000).simplify(a.mesh)
    vals = np.random.default_rng(0).random((small.n_faces, 3))
    np.testing.assert_array_equal(vals[nearest_faces(small, a.mesh)], backproject(small, a.mesh, vals))


def test_carry_with_fewer_points_than_neighbours():
    from toothseg.simplify import neighbours

    pts = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    to = np.array([[1.0, 0, 0], [9.0, 0, 0]])
    idx, w = neighbours(pts, to, k=3)
    assert idx.shape == w.shape == (2, 2) and np.allclose(w.sum(axis=1), 1.0)
    np.testing.assert_allclose(carry(pts, to, np.array([0.0, 1.0]), k=3), [0.1, 0.9])
    assert carry(pts, to, np.array([3, 7]), k=3).tolist() == [3, 7]
