"""Mesh derived arrays and FDI numbering on hand-checked cases."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg import fdi
from toothseg.mesh import Mesh


def _tetra() -> Mesh:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])  # outward normals
    return Mesh(v, f)


def test_areas_normals_centroids() -> None:
    m = _tetra()
    np.testing.assert_allclose(m.face_areas, [0.5, 0.5, np.sqrt(3) / 2, 0.5])
    np.testing.assert_allclose(m.face_normals[0], [0, 0, -1])
    np.testing.assert_allclose(m.face_centroids[2], [1 / 3, 1 / 3, 1 / 3])
    np.testing.assert_allclose(m.vector_area, 0, atol=1e-12)  # closed surface


def test_adjacency_and_convexity() -> None:
    m = _tetra()
    assert len(m.edges_unique) == 6 and (m.edge_face_count == 2).all()
    assert len(m.face_adjacency) == 6
    assert m.face_adjacency_convex.all()  # a tetrahedron is convex everywhere
    # a concave fold: two faces bent upward along the x axis, normals up
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 1], [0.5, -1, 1]], float)
    fold = Mesh(v, [[0, 1, 2], [1, 0, 3]])
    assert fold.face_normals[:, 2].min() > 0
    assert not fold.face_adjacency_convex[0]
    np.testing.assert_allclose(fold.face_adjacency_angles[0], np.pi / 2)
    np.testing.assert_array_equal(np.sort(fold.face_adjacency_edges[0]), [0, 1])
    np.testing.assert_allclose(fold.face_adjacency_edge_lengths, [1.0])


def test_edge_lengths() -> None:
    m = _tetra()
    # three legs of length 1 from the origin, three hypotenuses of length sqrt 2
    np.testing.assert_allclose(np.sort(m.edge_lengths), [1, 1, 1, *[np.sqrt(2)] * 3])
    np.testing.assert_allclose(np.sort(m.face_adjacency_edge_lengths), np.sort(m.edge_lengths))


def test_components_submesh_transform() -> None:
    m = _tetra()
    two = Mesh(np.vstack([m.vertices, m.vertices + 5]), np.vstack([m.faces, m.faces + 4]))
    assert len(np.unique(two.face_components)) == 2
    sub, idx = two.submesh(two.face_components == two.face_components[-1])
    assert sub.n_vertices == 4 and (idx == np.arange(4, 8)).all()
    t = np.eye(4)
    t[:3, 3] = [1, 2, 3]
    np.testing.assert_allclose(m.transformed(t).vertices, m.vertices + [1, 2, 3])


def test_bad_faces_rejected() -> None:
    with pytest.raises(ValueError):
        Mesh(np.zeros((3, 3)), [[0, 1, 3]])


def test_fdi_numbering() -> None:
    assert fdi.jaw_labels("upper")[:2] == [11, 12] and fdi.jaw_labels("lower")[8] == 31
    labels = np.array([0, 11, 28, 31, 47])
    np.testing.assert_array_equal(fdi.tooth_type(labels), [0, 1, 8, 1, 7])
    np.testing.assert_array_equal(fdi.is_left(labels), [False, False, True, True, False])
    np.testing.assert_array_equal(fdi.mirror(labels), [0, 21, 18, 41, 37])
    np.testing.assert_array_equal(fdi.fdi_from("lower", [True, False, True], [1, 6, 0]), [31, 46, 0])
    np.testing.assert_array_equal(fdi.is_valid(np.array([0, 11, 19, 49, 50, -1, 300])), [1, 1, 0, 0, 0, 0, 0])
    assert fdi.jaw_of(np.array([0, 11, 25])) == "upper" and fdi.jaw_of(np.array([0, 11, 31])) is None


def test_palette_distinct_per_tooth() -> None:
    cols = {tuple(fdi.colors(np.array([t]))[0]) for t in fdi.all_labels()}
    assert len(cols) == len(fdi.all_labels())
