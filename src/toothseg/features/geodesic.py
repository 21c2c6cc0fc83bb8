"""AGD block (15 dims): statistics of the geodesic distances from each face to the rest of the surface.

Average geodesic distance (Hilaga et al. 2001; used by Kalogerakis et al. 2010, Guo et al. 2015,
Xu et al. 2018, Sec. 4.2) is a global feature: small in the middle of the surface, large at its
extremities. The distance from a vertex to the whole surface is approximated by the distances
to source vertices spread over the surface by a Poisson-disc selection of face centroids,
``SOURCE_SPACING_MM`` = 4 mm apart (greedy in face order, so the choice moves with the mesh
and has no ties to break; about 230 sources on a 4,000 mm^2 jaw scan), each weighted by the area of
the faces nearest to it (its Euclidean Voronoi cell). Geodesic
distances come from the heat method (Crane et al. 2013, potpourri3d), one solve per source.
Sources only count for vertices of their own connected component; every component gets at
least one source.

The 15 features, in mm, per vertex and then averaged over each face's three corners
(``QUANTITIES``): the weighted mean ``(E d^p)^(1/p)`` for p = 1, 2, 4; the weighted
percentiles 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 95 (linear interpolation); the maximum.
No per-mesh normalisation (distances stay in mm; standardisation is done by
:mod:`toothseg.features.normalize`).
"""

from __future__ import annotations

import numpy as np
import potpourri3d as pp3d
from scipy.spatial import cKDTree

from ..mesh import Mesh
from ._local import poisson_select

__all__ = ["SOURCE_SPACING_MM", "PERCENTILES", "QUANTITIES", "DIM", "names", "sources", "compute"]

SOURCE_SPACING_MM = 4.0
PERCENTILES = (5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 95)
QUANTITIES = ("mean", "rms", "l4", *(f"p{p}" for p in PERCENTILES), "max")
DIM = len(QUANTITIES)


def names() -> list[str]:
    return [f"AGD.{q}" for q in QUANTITIES]


def _vertex_components(mesh: Mesh) -> np.ndarray:
    """(V,) component id per vertex (-1 for vertices in no face)."""
    comp = np.full(mesh.n_vertices, -1, dtype=np.int64)
    comp[mesh.faces.reshape(-1)] = np.repeat(mesh.face_components, 3)
    return comp


def sources(mesh: Mesh, spacing: float = SOURCE_SPACING_MM) -> np.ndarray:
    """Source vertices: a Poisson-disc sample of the face centroids at ``spacing`` mm, in face order.

    Each selected face gives its first corner; every connected component gets at least one
    source (its vertex nearest to its centroid).
    """
    c = mesh.face_centroids
    keep = poisson_select(c, spacing)
    chosen = list(mesh.faces[keep, 0])
    comp = _vertex_components(mesh)
    used = np.flatnonzero(comp >= 0)
    v = mesh.vertices
    for k in np.setdiff1d(np.unique(comp[used]), comp[chosen]):
        members = used[comp[used] == k]
        chosen.append(members[np.argmin(np.linalg.norm(v[members] - v[members].mean(0), axis=1))])
    return np.unique(np.array(chosen, dtype=np.int64))


def _weighted_stats(d: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(V, 15) ``QUANTITIES`` of the rows of ``d`` (V, K) with row weights ``w`` (V, K), rows summing to 1."""
    order = np.argsort(d, axis=1)
    ds = np.take_along_axis(d, order, axis=1)
    ws = np.take_along_axis(w, order, axis=1)
    cw = np.cumsum(ws, axis=1) - 0.5 * ws  # mid-point plotting positions
    out = [((ws * ds**p).sum(axis=1)) ** (1.0 / p) for p in (1, 2, 4)]
    rows = np.arange(len(d))
    k_last = d.shape[1] - 1
    for p in PERCENTILES:
        q = p / 100.0
        hi = np.minimum((cw < q).sum(axis=1), k_last)
        lo = np.maximum(hi - 1, 0)
        c_lo, c_hi = cw[rows, lo], cw[rows, hi]
        f = np.clip(np.divide(q - c_lo, c_hi - c_lo, out=np.zeros(len(d)), where=c_hi > c_lo), 0.0, 1.0)
        out.append(ds[rows, lo] + f * (ds[rows, hi] - ds[rows, lo]))
    out.append(np.where(ws > 0, ds, 0.0).max(axis=1))
    return np.stack(out, axis=1)


def compute(mesh: Mesh) -> np.ndarray:
    """(F, 15) float32 AGD block, columns in ``QUANTITIES`` order."""
    src = sources(mesh)
    comp = _vertex_components(mesh)
    _, owner = cKDTree(mesh.vertices[src]).query(mesh.face_centroids)
    area = np.bincount(owner, weights=mesh.face_areas, minlength=len(src))
    solver = pp3d.MeshHeatMethodDistanceSolver(mesh.vertices, mesh.faces)
    d = np.stack([solver.compute_distance(int(s)) for s in src], axis=1)  # (V, K)
    same = comp[:, None] == comp[src][None, :]
    w = np.where(same, np.maximum(area, 1e-12)[None, :], 0.0)
    w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-30)
    d = np.where(same & np.isfinite(d), d, 0.0)
    per_vertex = _weighted_stats(d, w)
    return per_vertex[mesh.faces].mean(axis=1).astype(np.float32)
