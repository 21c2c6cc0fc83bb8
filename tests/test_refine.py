"""Full-resolution refinement: ANN mapping, band re-optimisation, fuzzy cuts (Eq. 10-11),
shortest-path smoothing (Eq. 16). A coarse synthetic arch plays the simplified mesh, the same arch
finely triangulated the original; mapped coarse labels are the perturbed boundary."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg.metrics import boundary_edges, cut_discrepancy, face_accuracy
from toothseg.mesh import Mesh
from toothseg.refine import (
    boundary_distance,
    fuzzy_refine,
    refine_full_resolution,
    reoptimize_band,
    smooth_boundaries,
)
from toothseg.simnet import simulate_probabilities
from toothseg.simplify import backproject
from toothseg.synth import make_arch


@pytest.fixture(scope="module")
def pair():
    coarse = make_arch("upper", n_faces=4000, seed=11)
    fine = make_arch("upper", n_faces=30000, seed=11)
    mapped = backproject(coarse.mesh, fine.mesh, coarse.labels)
    return coarse, fine, mapped


def _scores(mesh: Mesh, labels: np.ndarray, gt: np.ndarray) -> tuple[float, float, float]:
    return (face_accuracy(mesh, labels, gt), cut_discrepancy(mesh, labels, gt)["dcd_pred_to_gt"],
            float(boundary_edges(mesh, labels)[1].sum()))


def test_boundary_distance_on_flat_grid():
    n = 30
    xs, ys = np.meshgrid(np.linspace(-3, 3, n + 1), np.linspace(-3, 3, n + 1))
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    i = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
    q = np.stack([i, i + 1, i + n + 2, i + n + 1], -1).reshape(-1, 4)
    m = Mesh(v, np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]))
    labels = (m.face_centroids[:, 0] > 0).astype(np.int64)
    d = boundary_distance(m, labels, limit=2.0)
    x = np.abs(m.face_centroids[:, 0])
    near = x < 1.3
    assert np.all(np.isfinite(d[near])) and np.all(np.isinf(d[x > 2.3]))
    # graph distances overestimate straight lines by at most the zig-zag factor of the grid
    assert np.all(d[near] >= x[near] - 1e-9) and np.all(d[near] <= 1.42 * x[near] + 0.1)


def test_fuzzy_refine_moves_boundary_to_truth(pair):
    _, fine, mapped = pair
    m, g = fine.mesh, fine.labels
    acc0, dcd0, _ = _scores(m, mapped, g)
    acc1, dcd1, _ = _scores(m, fuzzy_refine(m, mapped, width=2.0), g)
    assert acc1 > acc0 + 0.01 and dcd1 < 0.5 * dcd0


def test_smoothing_shortens_and_improves(pair):
    _, fine, mapped = pair
    m, g = fine.mesh, fine.labels
    acc0, dcd0, len0 = _scores(m, mapped, g)
    acc1, dcd1, len1 = _scores(m, smooth_boundaries(m, mapped, rings=1), g)
    assert len1 < 0.7 * len0 and acc1 > acc0 and dcd1 < dcd0
    # a boundary already on the crease stays there
    assert face_accuracy(m, smooth_boundaries(m, g, rings=1), g) > 0.995


def test_band_reoptimisation(pair):
    _, fine, mapped = pair
    m, g = fine.mesh, fine.labels
    classes = np.unique(g)
    p = simulate_probabilities(m, g, classes, margin=3.0, noise=1.0, seed=0)
    out = reoptimize_band(m, mapped, p, classes, width=1.0)
    band = boundary_distance(m, mapped, limit=1.0) <= 1.0
    assert np.array_equal(out[~band], mapped[~band])
    assert face_accuracy(m, out, g) > face_accuracy(m, mapped, g)


def test_refine_full_resolution(pair):
    coarse, fine, mapped = pair
    m, g = fine.mesh, fine.labels
    classes = np.unique(coarse.labels)
    p = simulate_probabilities(coarse.mesh, coarse.labels, classes, margin=3.0, noise=1.0, seed=1)
    out = refine_full_resolution(m, mapped, backproject(coarse.mesh, m, p), classes)
    acc0, dcd0, _ = _scores(m, mapped, g)
    acc1, dcd1, _ = _scores(m, out, g)
    assert acc1 > acc0 + 0.01 and dcd1 < 0.5 * dcd0
