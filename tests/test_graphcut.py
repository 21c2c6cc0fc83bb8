"""Label optimisation (Eq. 8-9, 13-15): exactness on small problems, monotone energy, cleaning."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from toothseg.graphcut import (
    P_MIN,
    LabelOptimizer,
    alpha_expansion,
    binary_cut,
    dihedral_weights,
    energy,
    split_probability,
    unary_from_probabilities,
)
from toothseg.mesh import Mesh
from toothseg.simnet import simulate_probabilities
from toothseg.synth import make_arch


def _random_problem(rng: np.random.Generator, n: int, n_labels: int):
    edges = np.array([(i, j) for i in range(n) for j in range(i + 1, n) if rng.random() < 0.4]).reshape(-1, 2)
    return rng.random((n, n_labels)) * 3.0, edges, rng.random(len(edges)) * 2.0


def _brute_force(unary, edges, w):
    n, n_labels = unary.shape
    return min(energy(np.array(lab), unary, edges, w) for lab in itertools.product(range(n_labels), repeat=n))


def test_two_labels_are_optimal():
    rng = np.random.default_rng(0)
    for _ in range(40):
        u, e, w = _random_problem(rng, 8, 2)
        best = _brute_force(u, e, w)
        assert energy(binary_cut(u, e, w), u, e, w) == pytest.approx(best, abs=1e-9)
        assert energy(alpha_expansion(u, e, w), u, e, w) == pytest.approx(best, abs=1e-9)


def test_multi_label_is_expansion_optimal_and_within_bound():
    """No single expansion move improves the result, and E <= 2 E* (the Potts bound)."""
    rng = np.random.default_rng(1)
    for _ in range(25):
        u, e, w = _random_problem(rng, 6, 3)
        lab = alpha_expansion(u, e, w)
        en = energy(lab, u, e, w)
        for alpha in range(3):
            for mask in itertools.product([False, True], repeat=6):
                moved = np.where(np.array(mask), alpha, lab)
                assert energy(moved, u, e, w) >= en - 1e-9
        assert en <= 2.0 * _brute_force(u, e, w) + 1e-9


def test_energy_never_increases():
    rng = np.random.default_rng(2)
    u = rng.random((300, 6)) * 4.0
    e = np.stack([np.arange(299), np.arange(1, 300)], axis=1)
    e = np.concatenate([e, rng.integers(0, 300, (600, 2))])
    e = e[e[:, 0] != e[:, 1]]
    w = rng.random(len(e)) * 2.0
    hist: list[float] = []
    lab = alpha_expansion(u, e, w, n_iter=10, init=rng.integers(0, 6, 300), history=hist)
    assert len(hist) > 2
    assert np.all(np.diff(hist) <= 1e-9)
    assert hist[-1] == pytest.approx(energy(lab, u, e, w))


@pytest.fixture(scope="module")
def arch():
    return make_arch("upper", n_faces=16000, seed=3)


def test_noisy_probabilities_are_cleaned(arch):
    m, g = arch.mesh, arch.labels
    tg = (g > 0).astype(np.int64)
    p2 = simulate_probabilities(m, tg, np.array([0, 1]), noise=2.0, seed=0)
    before = np.mean(p2.argmax(1) == tg)
    after = np.mean(LabelOptimizer(lam=20).fit_predict(m, p2) == tg)
    assert after > before + 0.1 and after > 0.93

    cls = np.unique(g)
    p = simulate_probabilities(m, g, cls, noise=1.5, seed=1)
    opt = LabelOptimizer(lam=20)
    lab = cls[opt.fit_predict(m, p)]
    before = np.mean(cls[p.argmax(1)] == g)
    assert np.mean(lab == g) > before + 0.2
    assert np.all(np.diff(opt.energies_) <= 1e-9)


def test_free_faces_only(arch):
    m, g = arch.mesh, arch.labels
    cls = np.unique(g)
    p = simulate_probabilities(m, g, cls, noise=1.5, seed=2)
    start = p.argmax(1)
    free = np.zeros(m.n_faces, dtype=bool)
    free[: m.n_faces // 2] = True
    lab = LabelOptimizer(lam=20).fit_predict(m, p, free=free, init=start)
    assert np.array_equal(lab[~free], start[~free])
    assert np.mean(cls[lab[free]] == g[free]) > np.mean(cls[start[free]] == g[free])


def _folded_strip(angle: float) -> Mesh:
    """Two triangles sharing edge (0, 1) along x, the second bent by ``angle`` (positive: down,
    i.e. convex with normals up)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -np.cos(angle), -np.sin(angle)]], float)
    return Mesh(v, np.array([[0, 1, 2], [1, 0, 3]]))


def test_dihedral_weights_favour_concave_creases():
    flat, convex, concave = _folded_strip(0.0), _folded_strip(0.6), _folded_strip(-0.6)
    assert convex.face_adjacency_convex[0] and not concave.face_adjacency_convex[0]
    w_flat, w_cx, w_cc = (dihedral_weights(m)[0] for m in (flat, convex, concave))
    assert np.isfinite(w_flat) and w_flat > w_cx > w_cc > 0
    assert dihedral_weights(convex, lam=20.0)[0] == pytest.approx(20.0 * w_cx)
    # Eq. 9: the convex cost is β = 1 + |n_i·n_j| times the concave one at the same angle
    assert w_cx / w_cc == pytest.approx(1.0 + np.cos(0.6))


def test_split_probability_eq15():
    pts = np.stack([np.linspace(-6, 6, 13), np.zeros(13), np.zeros(13)], axis=1)
    p = split_probability(pts, np.zeros(3), np.array([2.0, 0, 0]), 10.0)
    assert p[6] == pytest.approx(0.5)
    assert np.all(np.diff(p) >= 0) and p.min() == P_MIN and p.max() == 1 - P_MIN
    assert np.all(np.isfinite(unary_from_probabilities(np.stack([p, 1 - p], 1))))

