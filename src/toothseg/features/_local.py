"""Shared machinery of the neighbourhood blocks (CUR, PCA, SC, SI): surface sample, ball queries, frames.

Every face is a query; what it sees is a :class:`SurfaceSample`, the surface clustered at a
fixed spacing of ``SAMPLE_SPACING_MM`` = 0.5 mm (greedy Poisson-disc selection of face
centroids in face order, every face joined to its nearest selected one; each cluster keeps its
total area, area-weighted centroid and area-weighted normal). The sample density is thus fixed
in mm^-2 whatever the mesh resolution, which keeps the cost linear in the number of faces and
the features nearly resolution independent; it is a function of distances only, so it moves
with the mesh under rigid motions. Neighbourhoods are Euclidean balls of a radius in
millimetres, found through a uniform grid of cell size radius/2 (numba). Every sample carries
its area as a weight, so sums over a ball are Riemann sums of surface integrals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numba
from numba import njit

# TBB is never wanted here: without this, an old system TBB makes numba warn on every run
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
from scipy.spatial import cKDTree

from ..mesh import Mesh

__all__ = [
    "SAMPLE_SPACING_MM", "SurfaceSample", "surface_sample", "poisson_select", "build_grid", "ball", "shell_offset", "tangent_frames",
    "query_faces",
]

SAMPLE_SPACING_MM = 0.5

Grid = tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]


def build_grid(points: np.ndarray, radius: float) -> Grid:
    """A grid over ``points`` for ball queries of radius up to ``radius``.

    Returns ``(start, order, lo, cell, dims)``: the points of cell ``k`` (linear index) are
    ``order[start[k]:start[k + 1]]``.
    """
    cell = max(float(radius) / 2.0, 1e-9)
    lo = points.min(axis=0) - 1e-9
    ijk = np.floor((points - lo) / cell).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    lin = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    order = np.argsort(lin, kind="stable")
    start = np.searchsorted(lin[order], np.arange(int(np.prod(dims)) + 1))
    return start.astype(np.int64), order.astype(np.int64), lo.astype(np.float64), cell, dims.astype(np.int64)


@njit(cache=True, inline="always")
def shell_offset(p, q, radii):  # pragma: no cover - numba
    """Offset ``p - q`` and the index of the first of the ascending ``radii`` above its length
    (the annulus of a multi-scale ball the point falls in)."""
    dx = p[0] - q[0]
    dy = p[1] - q[1]
    dz = p[2] - q[2]
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    s = 0
    while radii[s] <= d:
        s += 1
    return dx, dy, dz, s


@njit(cache=True)
def ball(start, order, lo, cell, dims, points, q, r):  # pragma: no cover - numba
    """Indices of ``points`` within distance ``r`` (strictly less) of ``q``, in grid order."""
    lo_c = np.empty(3, np.int64)
    hi_c = np.empty(3, np.int64)
    for k in range(3):
        lo_c[k] = max(int(np.floor((q[k] - r - lo[k]) / cell)), 0)
        hi_c[k] = min(int(np.floor((q[k] + r - lo[k]) / cell)), dims[k] - 1)
    n_cand = 0
    for i in range(lo_c[0], hi_c[0] + 1):
        for j in range(lo_c[1], hi_c[1] + 1):
            base = (i * dims[1] + j) * dims[2]
            n_cand += start[base + hi_c[2] + 1] - start[base + lo_c[2]] if hi_c[2] >= lo_c[2] else 0
    out = np.empty(n_cand, np.int64)
    n = 0
    r2 = r * r
    for i in range(lo_c[0], hi_c[0] + 1):
        for j in range(lo_c[1], hi_c[1] + 1):
            base = (i * dims[1] + j) * dims[2]
            if hi_c[2] < lo_c[2]:
                continue
            for s in range(start[base + lo_c[2]], start[base + hi_c[2] + 1]):
                p = order[s]
                dx = points[p, 0] - q[0]
                dy = points[p, 1] - q[1]
                dz = points[p, 2] - q[2]
                if dx * dx + dy * dy + dz * dz < r2:
                    out[n] = p
                    n += 1
    return out[:n]


def tangent_frames(normals: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal tangent vectors ``(t1, t2)`` per row of unit ``normals``.

    ``t1`` is ``reference`` (one vector per row, e.g. centroid -> first corner) projected on the
    tangent plane, so the frame moves with the mesh under rigid motions; where the projection
    vanishes an arbitrary perpendicular is used. ``t2 = n x t1``.
    """
    t1 = reference - np.einsum("ij,ij->i", reference, normals)[:, None] * normals
    norm = np.linalg.norm(t1, axis=1)
    bad = norm < 1e-12
    if bad.any():
        alt = np.where(np.abs(normals[bad, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        t1[bad] = np.cross(normals[bad], alt)
        norm[bad] = np.linalg.norm(t1[bad], axis=1)
    t1 = t1 / np.maximum(norm, 1e-300)[:, None]
    return t1, np.cross(normals, t1)


@njit(cache=True)
def _poisson_kernel(start, order, lo, cell, dims, points, spacing):  # pragma: no cover - numba
    """Greedy Poisson-disc selection in index order: keep a point unless a kept one is closer than ``spacing``."""
    keep = np.zeros(points.shape[0], np.bool_)
    for i in range(points.shape[0]):
        nb = ball(start, order, lo, cell, dims, points, points[i], spacing)
        ok = True
        for k in range(nb.shape[0]):
            if keep[nb[k]]:
                ok = False
                break
        keep[i] = ok
    return keep


def poisson_select(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of a greedy Poisson-disc subset of ``points`` (no two closer than ``spacing``), in index order."""
    return np.flatnonzero(_poisson_kernel(*build_grid(points, spacing), points, spacing))


@dataclass(frozen=True)
class SurfaceSample:
    """The mesh surface as area-weighted clusters (see the module docstring)."""

    points: np.ndarray  # (S, 3) area-weighted cluster centroids, mm
    normals: np.ndarray  # (S, 3) unit area-weighted cluster normals
    areas: np.ndarray  # (S,) cluster areas, mm^2


def query_faces(mesh: Mesh, faces: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids, unit normals and first corners of the query faces ``faces`` (None: every face):
    what a neighbourhood block sees of the faces it describes (the sample stays the whole surface)."""
    f = mesh.faces if faces is None else mesh.faces[faces]
    pick = (lambda a: a) if faces is None else (lambda a: a[faces])
    return pick(mesh.face_centroids), pick(mesh.face_normals), mesh.vertices[f[:, 0]]


def surface_sample(mesh: Mesh, spacing: float = SAMPLE_SPACING_MM) -> SurfaceSample:
    """Cluster the faces of ``mesh`` at ``spacing`` mm (module docstring)."""
    c, a = mesh.face_centroids, mesh.face_areas
    keep = poisson_select(c, spacing)
    _, owner = cKDTree(c[keep]).query(c)
    area = np.bincount(owner, weights=a, minlength=len(keep))
    wsum = np.where(area > 0, area, 1.0)
    pts = np.stack([np.bincount(owner, weights=a * c[:, k], minlength=len(keep)) for k in range(3)], 1)
    pts = np.where(area[:, None] > 0, pts / wsum[:, None], c[keep])
    nrm = np.stack([np.bincount(owner, weights=a * mesh.face_normals[:, k], minlength=len(keep)) for k in range(3)], 1)
    norm = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.divide(nrm, norm, out=np.zeros_like(nrm), where=norm > 0)
    return SurfaceSample(pts, nrm, area)
