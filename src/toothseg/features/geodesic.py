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
least one source. The distances are taken on the surface decimated to ``SURFACE_FACES`` = 2,000
faces (plain quadric collapse) and the statistics carried to the mesh's vertices from the 3 nearest
of its vertices: AGD varies slowly over the surface, and on a 16k-face scan this is about 0.05 s
against 0.3–0.5 s for 265 solves on the whole mesh (0.11 s on 4,000 faces; docs/RESULTS.md, "Speed").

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
from ..simplify import carry, qem_decimate
from ._local import poisson_select

__all__ = ["SOURCE_SPACING_MM", "SURFACE_FACES", "PERCENTILES", "QUANTITIES", "DIM", "names", "sources",
           "VertexStatistics", "compute"]

SOURCE_SPACING_MM = 4.0
SURFACE_FACES = 2000
"""Faces of the surface the distances are taken on (a finer mesh is decimated to it; RESULTS.md "Speed")."""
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
    """(V, 15) ``QUANTITIES`` of the rows of ``d`` (V, K) with row weights ``w`` (V, K), rows summing to 1:
    ``(E d^p)^(1/p)``, then the percentiles at the mid-point plotting positions of the sorted
    weights (linear between them), then the largest ``d`` of positive weight. NumPy: on the
    decimated surface (about 2k vertices) 0.02 s, less than a compiled kernel's load."""
    order = np.argsort(d, axis=1)
    ds, ws = np.take_along_axis(d, order, axis=1), np.take_along_axis(w, order, axis=1)
    cw = np.cumsum(ws, axis=1) - 0.5 * ws
    out = [((ws * ds**p).sum(axis=1)) ** (1.0 / p) for p in (1, 2, 4)]
    rows, k_last = np.arange(len(d)), d.shape[1] - 1
    for p in PERCENTILES:
        q = p / 100.0
        hi = np.minimum((cw < q).sum(axis=1), k_last)
        lo = np.maximum(hi - 1, 0)
        c_lo, c_hi = cw[rows, lo], cw[rows, hi]
        f = np.clip(np.divide(q - c_lo, c_hi - c_lo, out=np.zeros(len(d)), where=c_hi > c_lo), 0.0, 1.0)
        out.append(ds[rows, lo] + f * (ds[rows, hi] - ds[rows, lo]))
    out.append(np.where(ws > 0, ds, 0.0).max(axis=1))
    return np.stack(out, axis=1)


class VertexStatistics:
    """The ``QUANTITIES`` of the vertices of ``mesh``, computed once per mesh and read for any
    vertices (:meth:`at`). With ``surface_faces`` (None: never) a mesh of more faces takes them from
    its QEM decimation to that many faces (:func:`toothseg.simplify.qem_decimate`), inverse-distance
    weighted from the 3 nearest of its vertices; else the distances from every :func:`sources`
    vertex (each weighted by its Voronoi area) are kept and the statistics taken per call."""

    def __init__(self, mesh: Mesh, surface_faces: int | None = SURFACE_FACES) -> None:
        self.mesh = mesh
        self.coarse = None if surface_faces is None or mesh.n_faces <= surface_faces else qem_decimate(mesh, surface_faces)
        surf = mesh if self.coarse is None else self.coarse
        src = sources(surf)
        comp = _vertex_components(surf)
        _, owner = cKDTree(surf.vertices[src]).query(surf.face_centroids)
        area = np.bincount(owner, weights=surf.face_areas, minlength=len(src))
        solver = pp3d.MeshHeatMethodDistanceSolver(surf.vertices, surf.faces)
        d = np.stack([solver.compute_distance(int(s)) for s in src], axis=1)  # (V, K)
        same = comp[:, None] == comp[src][None, :]
        w = np.where(same, np.maximum(area, 1e-12)[None, :], 0.0)
        self._w = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-30)
        self._d = np.where(same & np.isfinite(d), d, 0.0)
        self._coarse_stats = None if self.coarse is None else _weighted_stats(self._d, self._w)

    def at(self, vertices: np.ndarray) -> np.ndarray:
        """(U, 15) statistics at the mesh's ``vertices``."""
        if self._coarse_stats is None:
            return _weighted_stats(self._d[vertices], self._w[vertices])
        return carry(self.coarse.vertices, self.mesh.vertices[vertices], self._coarse_stats, k=3)

    def faces(self, faces: np.ndarray | None = None) -> np.ndarray:
        """(Q, 15) float32 AGD block of the query ``faces`` (None: all): each face's corners averaged."""
        corners = self.mesh.faces if faces is None else self.mesh.faces[faces]
        used, at = np.unique(corners, return_inverse=True)
        return self.at(used)[at.reshape(corners.shape)].mean(axis=1).astype(np.float32)


def compute(mesh: Mesh, faces: np.ndarray | None = None, surface_faces: int | None = SURFACE_FACES) -> np.ndarray:
    """(Q, 15) float32 AGD block of the query ``faces`` (None: all), columns in ``QUANTITIES`` order
    (:class:`VertexStatistics` of ``surface_faces``)."""
    return VertexStatistics(mesh, surface_faces).faces(faces)
