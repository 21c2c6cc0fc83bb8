"""Label optimisation by graph cuts (paper section 4.4, Eq. 8-9; appendix Eq. 13-15).

The energy of a face labelling ``l`` is a Potts model over the face adjacency graph::

    E(l) = sum_i U[i, l_i] + sum_{(i,j) in A} w_ij [l_i != l_j]

with ``U = -log p`` (Eq. 8) and ``w_ij = λ ξ_S(i, j)`` (Eq. 9). The sum ``i ∈ F, j ∈ N_i`` of
Eq. 8 is read as one term per adjacent pair, as a GCO neighbourhood (``setNeighbors``) holds it;
read literally it counts every pair twice, i.e. doubles λ, which on the 10k-16k-face scans in
millimetres over-smooths (docs/RESULTS.md).

Multi-label minimisation is alpha-expansion (Boykov, Veksler & Zabih 2001, the paper's ref. [76])
built on PyMaxflow: each expansion move is one max-flow on a graph assembled from numpy arrays.
Two labels are solved exactly by one min-cut.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import maxflow
import numpy as np

from .mesh import Mesh

__all__ = [
    "THETA_MIN",
    "P_MIN",
    "unary_from_probabilities",
    "dihedral_weights",
    "split_probability",
    "energy",
    "min_cut",
    "binary_cut",
    "expansion_move",
    "alpha_expansion",
    "LabelOptimizer",
]

#: smallest dihedral angle (rad) used in Eq. 9, so that a flat edge costs -log(THETA_MIN/π) ≈ 9.2 · φ
THETA_MIN = np.pi * 1e-4
#: appendix, Eq. 15: probabilities are kept in [P_MIN, 1 - P_MIN]
P_MIN = 1e-8


def unary_from_probabilities(probs: np.ndarray, p_min: float = P_MIN) -> np.ndarray:
    """Eq. 8 data term ``ξ_U = -log p`` of an (F, L) probability array, p clipped to [p_min, 1]."""
    p = np.asarray(probs, dtype=np.float64)
    return -np.log(np.clip(p, p_min, 1.0))


def dihedral_weights(mesh: Mesh, lam: float = 1.0, theta_min: float = THETA_MIN) -> np.ndarray:
    """(A,) Potts weights ``λ ξ_S`` of the pairs in ``mesh.face_adjacency`` (Eq. 9).

    ``ξ_S = -log(θ/π) φ`` on concave edges and ``-β log(θ/π) φ`` on convex ones, with
    ``β = 1 + |n_i · n_j|`` and ``φ`` the distance between the two face centroids (mm).

    Reading of θ: θ is the angle between the two face normals (the *exterior* dihedral angle:
    0 on a flat edge, growing with the sharpness of the crease), ``mesh.face_adjacency_angles``.
    Only this reading does what section 4.4 says the term is for. With the interior angle
    (π on a flat edge) a flat edge would cost -log(1) = 0, so cuts would be free exactly where
    there is no geometric evidence for a boundary and fragments would not be removed, and a
    concave crease (interior angle > π) would get a negative weight, which is no longer a
    metric and breaks alpha-expansion. With the exterior angle a flat edge is expensive
    (-log θ/π → ∞), a sharp crease cheap (→ 0 at θ = π), and β ∈ [1, 2] makes a convex crease
    up to twice as expensive as a concave one of the same sharpness, "to favor concave regions".
    θ → 0 is handled by clipping θ to ``[theta_min, π]`` (a flat edge then costs 9.2 φ).
    """
    theta = np.clip(mesh.face_adjacency_angles, theta_min, np.pi)
    fa = mesh.face_adjacency
    c, n = mesh.face_centroids, mesh.face_normals
    phi = np.linalg.norm(c[fa[:, 0]] - c[fa[:, 1]], axis=1)
    beta = 1.0 + np.abs(np.einsum("ij,ij->i", n[fa[:, 0]], n[fa[:, 1]]))
    xi = -np.log(theta / np.pi) * phi * np.where(mesh.face_adjacency_convex, beta, 1.0)
    return lam * xi


def split_probability(points: np.ndarray, centre: np.ndarray, direction: np.ndarray, length: float) -> np.ndarray:
    """Appendix Eq. 15: (N,) probability that each point belongs to the first of two sticky teeth.

    ``p = 0.5 + (c - C)·d / |L|`` clipped to ``[P_min, P_max]`` (``P_max = 1 - P_min``): 0.5 at the
    barycentre ``C`` of the sticky teeth, rising linearly along the breadth axis ``d`` and
    saturating at its two ends (|L| is the axis length). The printed formula clips γ itself to
    [P_min, P_max] and then maps it to [0.5, 1.5), which cannot be a probability; clipping γ to
    ±(P_max - P_min)/2 instead, as here, is the reading that keeps ``p`` in [P_min, P_max].
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    gamma = (np.asarray(points, dtype=np.float64) - centre) @ d / float(length)
    return np.clip(0.5 + gamma, P_MIN, 1.0 - P_MIN)


def energy(labels: np.ndarray, unary: np.ndarray, edges: np.ndarray, weights: np.ndarray) -> float:
    """Potts energy ``sum_i U[i, l_i] + sum_(i,j) w_ij [l_i != l_j]`` (Eq. 8)."""
    lab = np.asarray(labels, dtype=np.int64)
    u = unary[np.arange(len(lab)), lab].sum()
    cut = lab[edges[:, 0]] != lab[edges[:, 1]]
    return float(u + weights[cut].sum())


def min_cut(cost1: np.ndarray, edges: np.ndarray, caps: np.ndarray, rev_caps: np.ndarray) -> np.ndarray:
    """(N,) bool x minimising ``sum_i cost1_i x_i + sum_e caps_e [x_i=0, x_j=1] + rev_caps_e [x_i=1, x_j=0]``.

    ``cost1`` is the cost of x_i = 1 relative to x_i = 0; x = True is max-flow's sink side.
    """
    if len(cost1) == 0:
        return np.zeros(0, dtype=bool)
    g = maxflow.Graph[float]()
    nodes = g.add_nodes(len(cost1))
    if len(edges):
        g.add_edges(edges[:, 0].astype(np.int64), edges[:, 1].astype(np.int64),
                    np.maximum(caps, 0.0), np.maximum(rev_caps, 0.0))
    g.add_grid_tedges(np.asarray(nodes), np.maximum(cost1, 0.0), np.maximum(-cost1, 0.0))
    g.maxflow()
    return g.get_grid_segments(np.asarray(nodes))


def binary_cut(unary: np.ndarray, edges: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Exact minimiser (labels 0/1) of the two-label Potts energy, by one min-cut."""
    u = np.asarray(unary, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    return min_cut(u[:, 1] - u[:, 0], edges, w, w).astype(np.int64)


def expansion_move(unary: np.ndarray, edges: np.ndarray, w: np.ndarray, labels: np.ndarray, alpha: int) -> np.ndarray:
    """The optimal alpha-expansion of ``labels`` (every face may keep its label or switch to alpha).

    Faces already labelled alpha are left out of the graph; their edges to the others become data
    terms. For two free faces with labels a, b the move energy E(x_i, x_j) (x = 1: switch) is
    E00 = w[a≠b], E01 = E10 = w, E11 = 0, written as the linear terms x_i (w - E00) and -x_j w
    plus the edge (x_i = 0, x_j = 1) with capacity 2w - E00 ≥ 0 (Kolmogorov & Zabih 2004).
    """
    free = labels != alpha
    idx = np.flatnonzero(free)
    if len(idx) == 0:
        return labels.copy()
    pos = np.full(len(labels), -1, dtype=np.int64)
    pos[idx] = np.arange(len(idx))
    cost1 = unary[idx, alpha] - unary[idx, labels[idx]]
    i, j = edges[:, 0], edges[:, 1]
    fi, fj = free[i], free[j]
    both = fi & fj
    e00 = np.where(labels[i] != labels[j], w, 0.0)
    lin = np.zeros(len(idx))
    lin += np.bincount(pos[i[both]], weights=(w - e00)[both], minlength=len(idx))
    lin -= np.bincount(pos[j[both]], weights=w[both], minlength=len(idx))
    # an edge to a face fixed at alpha costs w until the free face switches too
    lin -= np.bincount(pos[i[fi & ~fj]], weights=w[fi & ~fj], minlength=len(idx))
    lin -= np.bincount(pos[j[fj & ~fi]], weights=w[fj & ~fi], minlength=len(idx))
    pair = np.stack([pos[i[both]], pos[j[both]]], axis=1)
    cap = 2.0 * w[both] - e00[both]
    x = min_cut(cost1 + lin, pair, cap, np.zeros_like(cap))
    out = labels.copy()
    out[idx[x]] = alpha
    return out


def alpha_expansion(
    unary: np.ndarray,
    edges: np.ndarray,
    pairwise_weights: np.ndarray,
    n_iter: int = 5,
    init: np.ndarray | None = None,
    history: list[float] | None = None,
) -> np.ndarray:
    """(F,) labels (column indices of ``unary``) minimising the Potts energy by alpha-expansion.

    Parameters
    ----------
    unary : (F, L) data costs.
    edges : (A, 2) face pairs; pairwise_weights : (A,) non-negative Potts weights.
    n_iter : maximum number of cycles over all labels; stops early after a cycle with no change.
    init : starting labelling (default: the per-face minimum of ``unary``).
    history : if given, the energy of the start and after every accepted move is appended.

    Two labels are solved exactly by :func:`binary_cut`. Each move is accepted only if it lowers
    the energy, so the energy never increases.
    """
    u = np.asarray(unary, dtype=np.float64)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    w = np.asarray(pairwise_weights, dtype=np.float64)
    if np.any(w < 0):
        raise ValueError("pairwise weights must be non-negative")
    if u.shape[1] == 2:
        lab = binary_cut(u, e, w)
        if history is not None:
            history.append(energy(lab, u, e, w))
        return lab
    lab = u.argmin(axis=1) if init is None else np.asarray(init, dtype=np.int64).copy()
    best = energy(lab, u, e, w)
    if history is not None:
        history.append(best)
    for _ in range(n_iter):
        changed = False
        for alpha in range(u.shape[1]):
            cand = expansion_move(u, e, w, lab, alpha)
            en = energy(cand, u, e, w)
            if en < best - 1e-9 * max(1.0, abs(best)):
                lab, best, changed = cand, en, True
                if history is not None:
                    history.append(best)
        if not changed:
            break
    return lab


@dataclass
class LabelOptimizer:
    """Eq. 8 label optimisation of network probabilities on a mesh.

    ``LabelOptimizer(lam=20).fit_predict(mesh, probs)`` returns the (F,) column index of the label
    of every face; λ = 20 after the teeth-gingiva network, 100 after the inter-teeth network
    (section 4.4), 50 for splitting sticky teeth (appendix). ``init`` is the starting labelling
    (default: the most probable label); ``free`` restricts the optimisation to some faces (e.g. a
    boundary band): the others keep ``init`` and act as boundary conditions.
    After a call, ``energy_`` is the final energy and ``energies_`` its history.
    """

    lam: float = 20.0
    n_iter: int = 5
    energy_: float = field(default=float("nan"), init=False)
    energies_: list[float] = field(default_factory=list, init=False)

    def fit_predict(
        self,
        mesh: Mesh,
        probs: np.ndarray,
        free: np.ndarray | None = None,
        init: np.ndarray | None = None,
    ) -> np.ndarray:
        """(F,) optimised labels for (F, L) probabilities ``probs`` on ``mesh``."""
        p = np.asarray(probs, dtype=np.float64)
        if p.ndim != 2 or len(p) != mesh.n_faces:
            raise ValueError(f"probabilities of shape {p.shape} for {mesh.n_faces} faces")
        unary = unary_from_probabilities(p)
        edges, w = mesh.face_adjacency, dihedral_weights(mesh, self.lam)
        start = unary.argmin(axis=1) if init is None else np.asarray(init, dtype=np.int64)
        if free is not None:
            unary, edges, w, idx = _restrict(unary, edges, w, start, np.asarray(free, dtype=bool))
        self.energies_ = []
        init_sub = start if free is None else start[idx]
        sub = alpha_expansion(unary, edges, w, self.n_iter, init_sub, self.energies_)
        self.energy_ = energy(sub, unary, edges, w)
        if free is None:
            return sub
        out = start.copy()
        out[idx] = sub
        return out


def _restrict(
    unary: np.ndarray, edges: np.ndarray, w: np.ndarray, labels: np.ndarray, free: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The energy over the ``free`` faces with the others fixed at ``labels``.

    An edge from a free face to a fixed face with label b adds ``w [l != b]`` to the free face's
    data term. Returns the reduced unary, edges (renumbered), weights and the free face indices.
    """
    idx = np.flatnonzero(free)
    pos = np.full(len(free), -1, dtype=np.int64)
    pos[idx] = np.arange(len(idx))
    u = unary[idx].copy()
    fi, fj = free[edges[:, 0]], free[edges[:, 1]]
    for a, b, m in ((0, 1, fi & ~fj), (1, 0, fj & ~fi)):
        rows, fixed_lab = pos[edges[m, a]], labels[edges[m, b]]
        np.add.at(u, rows, w[m][:, None])
        np.add.at(u, (rows, fixed_lab), -w[m])
    both = fi & fj
    return u, pos[edges[both]], w[both], idx
