"""Rough teeth/gingiva regions (Eq. 1–4) on synthetic arches with known labels."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg.mesh import Mesh
from toothseg.regions import BOUNDARY, GINGIVA, TEETH, RoughRegions, rough_regions, sharp_points
from toothseg.synth import make_arch


@pytest.fixture(scope="module", params=["upper", "lower"])
def arch(request):
    return make_arch(request.param, n_faces=16000, seed=2)


@pytest.fixture(scope="module")
def regions(arch):
    return rough_regions(arch.mesh)


def test_cut_agrees_with_synthetic_labels(arch, regions):
    a = arch.mesh.face_areas
    agree = a[regions.teeth == (arch.labels > 0)].sum() / a.sum()
    assert agree > 0.85  # rough regions: the shared scans average 0.92 (docs/RESULTS.md)


def test_codes_and_band(arch, regions):
    codes = regions.codes
    assert set(np.unique(codes)) == {GINGIVA, TEETH, BOUNDARY}
    np.testing.assert_array_equal(codes == TEETH, regions.teeth & (codes != BOUNDARY))
    # every face on the cut is in the band
    fa = arch.mesh.face_adjacency
    cross = fa[regions.teeth[fa[:, 0]] != regions.teeth[fa[:, 1]]]
    assert (codes[cross.ravel()] == BOUNDARY).all()
    # no gingiva face touches a teeth face: the band separates them
    pair = codes[fa]
    assert not (((pair[:, 0] == GINGIVA) & (pair[:, 1] == TEETH)) | ((pair[:, 0] == TEETH) & (pair[:, 1] == GINGIVA))).any()


def test_band_grows_with_rings(arch):
    narrow = RoughRegions(band_rings=1).fit_predict(arch.mesh)
    wide = RoughRegions(band_rings=5).fit_predict(arch.mesh)
    assert (wide.codes == BOUNDARY).sum() > 2 * (narrow.codes == BOUNDARY).sum()
    assert ((narrow.codes == BOUNDARY) <= (wide.codes == BOUNDARY)).all()


def test_sharp_points_are_on_teeth(arch, regions):
    sharp = regions.sharp
    assert len(sharp) >= 10
    vf = arch.mesh.vertex_face_matrix[sharp]
    on_teeth = (vf @ (arch.labels > 0).astype(float)) > 0
    assert on_teeth.mean() > 0.9


def test_probability_is_higher_on_teeth(arch, regions):
    p, teeth = regions.probability, arch.labels > 0
    assert 0.0 <= p.min() and p.max() <= 1.0
    assert p[teeth].mean() > p[~teeth].mean() + 0.2


def test_concave_edges_are_cheaper_to_cut():
    # a zigzag strip, normals up: a ridge (convex) at y = 1, a valley (concave) at y = 2, same angle
    zs = [0.0, 0.5, 0.0, 0.5]
    v = np.array([[x, y, zs[y]] for y in range(4) for x in (0, 1)], float)
    f = [[2 * j, 2 * j + 1, 2 * j + 3] for j in range(3)] + [[2 * j, 2 * j + 3, 2 * j + 2] for j in range(3)]
    m = Mesh(v, f)
    e2 = RoughRegions().pairwise(m)
    y_edge = m.vertices[m.face_adjacency_edges].mean(axis=1)[:, 1]
    ridge, valley = np.isclose(y_edge, 1.0), np.isclose(y_edge, 2.0)
    assert m.face_adjacency_convex[ridge].all() and not m.face_adjacency_convex[valley].any()
    assert e2[valley].max() < e2[ridge].min() < 1.0


def test_alpha_must_sum_to_one():
    with pytest.raises(ValueError):
        RoughRegions(alpha=(0.5, 0.5, 0.5))


def test_sharp_points_of_a_bump_are_its_top():
    x, y = np.meshgrid(np.linspace(-5, 5, 41), np.linspace(-5, 5, 41))
    z = np.exp(-(x**2 + y**2) / 4.0)
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    i = np.arange(40)[:, None] * 41 + np.arange(40)[None, :]
    i = i.ravel()
    f = np.concatenate([np.stack([i, i + 1, i + 42], 1), np.stack([i, i + 42, i + 41], 1)])
    s = sharp_points(Mesh(v, f))
    np.testing.assert_array_equal(s, [int(np.argmax(z.ravel()))])
