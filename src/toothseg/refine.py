"""Full-resolution refinement (paper sections 4.5-4.6, Eq. 10-11 and appendix Eq. 16).

0. (before this module) :func:`toothseg.simplify.backproject`: the ANN mapping of labels and
   probabilities from the simplified mesh to the original one (section 4.5).
1. :func:`reoptimize_band`: Eq. 8 label optimisation again, only in a band around the boundaries,
   the rest held fixed.
2. :func:`fuzzy_refine`: per tooth, the improved fuzzy clustering of Katz & Tal (paper ref. [10]):
   a binary min-cut inside a fuzzy region around the tooth's boundary with the capacities of
   Eq. 10-11, which prefer concave edges and, through the geodesic distance to the current
   boundary, stay near the network's boundary where geometry is featureless.
3. :func:`smooth_boundaries`: per tooth, the shortest closed path of Eq. 16 in a narrow ring
   around its boundary (appendix, Fig. 13).

:func:`refine_full_resolution` runs the three. Geodesic distances are Dijkstra distances over
the face adjacency graph with centroid-to-centroid edge lengths (scipy.sparse.csgraph), from
the midpoints of the boundary edges, limited to the band.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from .graphcut import LabelOptimizer, min_cut
from .mesh import Mesh

__all__ = [
    "SIGMA",
    "boundary_distance",
    "reoptimize_band",
    "angular_capacity",
    "fuzzy_refine",
    "smooth_boundaries",
    "refine_full_resolution",
]

SIGMA = 0.05  # Eq. 10
INNER_SHARE = 0.6  # the fuzzy region reaches at most this share of a tooth's inradius inward
ETA_CONVEX, ETA_CONCAVE = 0.05, 1.0  # Eq. 4 / Katz & Tal: angular distance weight
SMOOTH_LAMBDA, TAU2, ETA = 0.02, np.pi / 6, 4.0  # Eq. 16


def boundary_distance(mesh: Mesh, labels: np.ndarray, label: int | None = None, limit: float = np.inf) -> np.ndarray:
    """(F,) geodesic distance (mm) from each face centroid to the current boundary; inf beyond ``limit``.

    The boundary is the set of edges between faces of different labels (with ``label``: the
    edges between ``label`` and any other label). Distances run over the face graph (centroid to
    centroid) from the boundary edges' midpoints, through a virtual source joined to every face
    on the boundary by its centroid-to-midpoint distance.
    """
    lab = np.asarray(labels)
    fa = mesh.face_adjacency
    a, b = lab[fa[:, 0]], lab[fa[:, 1]]
    on = a != b if label is None else (a != b) & ((a == label) | (b == label))
    n = mesh.n_faces
    c = mesh.face_centroids
    e = mesh.face_adjacency_edges[on]
    mid = 0.5 * (mesh.vertices[e[:, 0]] + mesh.vertices[e[:, 1]])
    src_f = np.concatenate([fa[on, 0], fa[on, 1]])
    src_d = np.linalg.norm(c[src_f] - np.concatenate([mid, mid]), axis=1)
    d = np.linalg.norm(c[fa[:, 0]] - c[fa[:, 1]], axis=1)
    rows = np.concatenate([fa[:, 0], np.full(len(src_f), n)])
    cols = np.concatenate([fa[:, 1], src_f])
    g = sp.csr_matrix((np.concatenate([d, src_d]) + 1e-12, (rows, cols)), shape=(n + 1, n + 1))
    if not on.any():
        return np.full(n, np.inf)
    return dijkstra(g, directed=False, indices=n, limit=limit)[:n]


def reoptimize_band(
    mesh: Mesh,
    labels: np.ndarray,
    probs: np.ndarray,
    classes: np.ndarray,
    lam: float = 20.0,
    width: float = 1.0,
) -> np.ndarray:
    """Eq. 8 on the faces within ``width`` mm of a boundary (section 4.5); the rest keep ``labels``.

    ``probs`` (F, C) over ``classes`` (C,) (e.g. from :func:`toothseg.teeth.fdi_probabilities`
    carried by :func:`toothseg.simplify.backproject`); every label must be one of ``classes``.
    """
    cls = np.asarray(classes)
    lab = np.asarray(labels)
    col = np.searchsorted(cls, lab)
    band = boundary_distance(mesh, lab, limit=width) <= width
    out = LabelOptimizer(lam=lam).fit_predict(mesh, probs, free=band, init=col)
    return cls[out]


def angular_capacity(mesh: Mesh) -> np.ndarray:
    """(A,) Katz & Tal capacity ``1 / (1 + AD/avg(AD))`` of every adjacent pair (Eq. 11, Eq. 4):
    ``AD = η (1 - cos α)``, η = 0.05 on convex and 1 on concave edges, α the normals' angle."""
    eta = np.where(mesh.face_adjacency_convex, ETA_CONVEX, ETA_CONCAVE)
    ad = eta * (1.0 - np.cos(mesh.face_adjacency_angles))
    avg = ad.mean() if len(ad) and ad.mean() > 0 else 1.0
    return 1.0 / (1.0 + ad / avg)


def _relabel_leaving(mesh: Mesh, labels: np.ndarray, leaving: np.ndarray, label: int) -> np.ndarray:
    """Faces in ``leaving`` (now labelled ``label``) take the label of their nearest neighbour
    with another label, growing ring by ring; any out of reach keep ``label``."""
    lab = labels.copy()
    unk = leaving.copy()
    source = ~unk & (lab != label)
    fa = mesh.face_adjacency
    while unk.any():
        grow = False
        for s, t in ((0, 1), (1, 0)):
            m = unk[fa[:, s]] & source[fa[:, t]]
            lab[fa[m, s]] = lab[fa[m, t]]
            grow |= bool(m.any())
            unk[fa[m, s]] = False
            source[fa[m, s]] = True
        if not grow:
            break
    return lab


def _tooth_labels(labels: np.ndarray) -> np.ndarray:
    return np.unique(labels[labels > 0])


def fuzzy_refine(mesh: Mesh, labels: np.ndarray, width: float = 2.0, sigma: float = SIGMA) -> np.ndarray:
    """Improved fuzzy clustering (section 4.6, Eq. 10-11), one binary min-cut per tooth.

    For tooth l the fuzzy region is the faces within ``width`` mm (geodesic) of l's boundary, on
    the tooth side at most ``INNER_SHARE`` of the tooth's largest inner distance, so that a core
    of the tooth stays outside the region. Its faces next to the rest of tooth l are tied to l
    (set S), those next to anything else to not-l (set T) (Eq. 11's infinite capacities), and
    the cut between minimises the sum of
    ``Cap_new = Cap / (1 + exp(-x²/σ))`` (Eq. 10) over the cut edges, x the mean geodesic
    distance (mm) of the edge's two faces to l's current boundary. Faces that leave l take the
    label of their nearest other neighbour.
    """
    out = np.asarray(labels, dtype=np.int64).copy()
    fa = mesh.face_adjacency
    cap0 = angular_capacity(mesh)
    for l in _tooth_labels(out):
        tooth = out == l
        if not tooth.any():  # absorbed by a neighbour refined before it
            continue
        x = boundary_distance(mesh, out, int(l), limit=width / INNER_SHARE)
        inside = x[tooth].max()  # inf when the tooth reaches beyond the limit
        region = np.where(tooth, x <= min(width, INNER_SHARE * inside), x <= width)
        ri, rj = region[fa[:, 0]], region[fa[:, 1]]
        s_set = np.zeros(mesh.n_faces, dtype=bool)
        t_set = np.zeros(mesh.n_faces, dtype=bool)
        for a, b, m in ((0, 1, ri & ~rj), (1, 0, rj & ~ri)):
            s_set[fa[m & tooth[fa[:, b]], a]] = True
            t_set[fa[m & ~tooth[fa[:, b]], a]] = True
        both = s_set & t_set
        s_set[both & ~tooth], t_set[both & tooth] = False, False
        if not s_set.any() or not t_set.any():
            continue
        idx = np.flatnonzero(region)
        pos = np.full(mesh.n_faces, -1, dtype=np.int64)
        pos[idx] = np.arange(len(idx))
        inner = ri & rj
        xm = 0.5 * (x[fa[inner, 0]] + x[fa[inner, 1]])
        cap = cap0[inner] / (1.0 + np.exp(-(xm**2) / sigma))
        big = cap.sum() + 1.0
        cost1 = np.where(s_set[idx], big, np.where(t_set[idx], -big, 0.0))
        not_l = min_cut(cost1, pos[fa[inner]], cap, cap)
        leaving = np.zeros(mesh.n_faces, dtype=bool)
        leaving[idx[not_l & tooth[idx]]] = True
        out[idx[~not_l]] = l
        out = _relabel_leaving(mesh, out, leaving, int(l))
    return out


def _ring(mesh: Mesh, tooth: np.ndarray, rings: int) -> np.ndarray:
    """(F,) faces within ``rings`` vertex-rings of the boundary of the face set ``tooth``."""
    fa = mesh.face_adjacency
    cut = tooth[fa[:, 0]] != tooth[fa[:, 1]]
    verts = np.zeros(mesh.n_vertices, dtype=bool)
    verts[mesh.face_adjacency_edges[cut].reshape(-1)] = True
    vf = mesh.vertex_face_matrix
    ring = np.zeros(mesh.n_faces, dtype=bool)
    for _ in range(rings):
        ring = np.asarray(vf.T @ verts.astype(np.float64)).reshape(-1) > 0
        verts[mesh.faces[ring].reshape(-1)] = True
    return ring


def _transversal(mesh: Mesh, ring: np.ndarray, inner: np.ndarray, outer: np.ndarray) -> np.ndarray | None:
    """Indices into ``face_adjacency`` of the pairs crossed by a shortest dual path through the
    ring from an ``inner`` face to an ``outer`` face (Fig. 13b's cut V), or None if none exists."""
    fa = mesh.face_adjacency
    both = ring[fa[:, 0]] & ring[fa[:, 1]]
    pid = np.flatnonzero(both)
    n = mesh.n_faces
    g = sp.csr_matrix((np.ones(len(pid)), (fa[pid, 0], fa[pid, 1])), shape=(n, n))
    src = np.flatnonzero(inner)
    dist, pred, _ = dijkstra(g, directed=False, indices=src, min_only=True, return_predecessors=True)
    cand = np.flatnonzero(outer & np.isfinite(dist))
    if len(cand) == 0:
        return None
    f = int(cand[np.argmin(dist[cand])])
    path = [f]
    while pred[f] >= 0:
        f = int(pred[f])
        path.append(f)
    if len(path) < 2:
        return None
    p = np.sort(np.stack([path[:-1], path[1:]], axis=1), axis=1)
    lookup = sp.csr_matrix((pid + 1, (fa[pid, 0], fa[pid, 1])), shape=(n, n))
    return np.asarray(lookup[p[:, 0], p[:, 1]]).reshape(-1) - 1


def _edge_weights(mesh: Mesh, lam: float, tau2: float, eta: float) -> np.ndarray:
    """(A,) Eq. 16 weight of the mesh edge shared by each adjacent pair:
    ``|v1 - v2| + λ w(α)``, ``w(α) = η (1 + cos α)/2`` for α < τ2 and ``(1 + cos α)/2`` else."""
    alpha = mesh.face_adjacency_angles
    wa = 0.5 * (1.0 + np.cos(alpha)) * np.where(alpha < tau2, eta, 1.0)
    return mesh.face_adjacency_edge_lengths + lam * wa


def _shortest_loop(mesh: Mesh, pairs: np.ndarray, crossing: np.ndarray, weights: np.ndarray) -> np.ndarray | None:
    """Pair indices (into ``face_adjacency``) of the edges of the shortest closed path over the
    mesh edges of ``pairs`` (one pair per edge is kept) that crosses the transversal an odd number
    of times.

    The path is a shortest path from (v, 0) to (v, 1) in the two-sheeted cover of the ring, whose
    sheets are joined only across the transversal's edges (Fig. 13c-d: the ring cut open along
    V and V'); v runs over the transversal's vertices.
    """
    pairs = pairs[np.unique(np.sort(mesh.face_adjacency_edges[pairs], axis=1), axis=0, return_index=True)[1]]
    e = mesh.face_adjacency_edges[pairs]
    verts, loc = np.unique(e.reshape(-1), return_inverse=True)
    loc = loc.reshape(-1, 2)
    nv = len(verts)
    cross = np.isin(pairs, crossing)
    a, b = loc[:, 0], loc[:, 1]
    sa = np.concatenate([a, a + nv])
    sb = np.concatenate([np.where(cross, b + nv, b), np.where(cross, b, b + nv)])
    w = np.concatenate([weights[pairs], weights[pairs]])
    g = sp.csr_matrix((w, (sa, sb)), shape=(2 * nv, 2 * nv))
    cand = np.unique(loc[cross].reshape(-1))
    if len(cand) == 0:
        return None
    dist, pred = dijkstra(g, directed=False, indices=cand, return_predecessors=True)
    k = int(np.argmin(dist[np.arange(len(cand)), cand + nv]))
    if not np.isfinite(dist[k, cand[k] + nv]):
        return None
    node, path = int(cand[k] + nv), [int(cand[k] + nv)]
    while node != cand[k]:
        node = int(pred[k, node])
        path.append(node)
    pv = np.array(path) % nv
    key = np.sort(np.stack([pv[:-1], pv[1:]], axis=1), axis=1)
    edge_key = np.sort(loc, axis=1)
    lookup = sp.csr_matrix((np.arange(1, len(pairs) + 1), (edge_key[:, 0], edge_key[:, 1])), shape=(nv, nv))
    return pairs[np.asarray(lookup[key[:, 0], key[:, 1]]).reshape(-1) - 1]


def smooth_boundaries(
    mesh: Mesh,
    labels: np.ndarray,
    rings: int = 1,
    lam: float = SMOOTH_LAMBDA,
    tau2: float = TAU2,
    eta: float = ETA,
) -> np.ndarray:
    """Shortest-path boundary smoothing (section 4.6, appendix Eq. 16, Fig. 13), tooth by tooth.

    For tooth l, the ring R is the faces within ``rings`` vertex-rings of l's boundary. The new
    boundary is the closed path over R's inner edges, going once around the tooth, of least total
    Eq. 16 weight ``|v1 - v2| + λ w(α)``, which favours short paths along grooves (α ≥ τ2). Ring
    faces inside the new path become l; ring faces of l outside it take their nearest other
    label. Teeth whose ring is not an annulus around a core of the tooth are left as they are.
    """
    out = np.asarray(labels, dtype=np.int64).copy()
    fa = mesh.face_adjacency
    weights = _edge_weights(mesh, lam, tau2, eta)
    for l in _tooth_labels(out):
        tooth = out == l
        if not tooth.any():
            continue
        ring = _ring(mesh, tooth, rings)
        ri, rj = ring[fa[:, 0]], ring[fa[:, 1]]
        inner = np.zeros(mesh.n_faces, dtype=bool)
        outer = np.zeros(mesh.n_faces, dtype=bool)
        for a, b, m in ((0, 1, ri & ~rj), (1, 0, rj & ~ri)):
            inner[fa[m & tooth[fa[:, b]], a]] = True
            outer[fa[m & ~tooth[fa[:, b]], a]] = True
        if not inner.any() or not outer.any():
            continue
        crossing = _transversal(mesh, ring, inner, outer)
        if crossing is None:
            continue
        pairs = np.flatnonzero(ri & rj)
        loop = _shortest_loop(mesh, pairs, crossing, weights)
        if loop is None:
            continue
        keep = np.setdiff1d(pairs, loop)
        n = mesh.n_faces
        g = sp.csr_matrix((np.ones(len(keep)), (fa[keep, 0], fa[keep, 1])), shape=(n, n))
        comp = connected_components(g, directed=False)[1]
        k = int(comp.max()) + 1
        touches_in = np.bincount(comp[inner], minlength=k) > 0
        touches_out = np.bincount(comp[outer], minlength=k) > 0
        new_in = ring & touches_in[comp] & ~touches_out[comp]
        new_out = ring & touches_out[comp] & ~touches_in[comp]
        leaving = new_out & tooth
        out[new_in] = l
        out = _relabel_leaving(mesh, out, leaving, int(l))
    return out


def refine_full_resolution(
    full: Mesh,
    labels: np.ndarray,
    probs: np.ndarray,
    classes: np.ndarray,
    lam: float = 20.0,
    band_width: float = 1.0,
    fuzzy_width: float = 2.0,
    rings: int = 1,
) -> np.ndarray:
    """Refined labels of the ``full`` mesh (sections 4.5-4.6).

    ``labels`` (F,) with values in ``classes`` and ``probs`` (F, C) over ``classes``, both already
    carried to ``full`` (:func:`toothseg.simplify.backproject`). Eq. 8 in a ``band_width`` band
    (:func:`reoptimize_band`), fuzzy clustering (:func:`fuzzy_refine`) and shortest-path
    smoothing (:func:`smooth_boundaries`).
    """
    lab = reoptimize_band(full, np.asarray(labels), np.asarray(probs), classes, lam, band_width)
    lab = fuzzy_refine(full, lab, fuzzy_width)
    return smooth_boundaries(full, lab, rings)
