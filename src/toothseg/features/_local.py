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

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numba
from numba import njit, prange

# TBB is never wanted here: without this, an old system TBB makes numba warn on every run
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
from scipy.spatial import cKDTree

from ..mesh import Mesh

__all__ = [
    "SAMPLE_SPACING_MM", "SurfaceSample", "surface_sample", "poisson_select", "build_grid", "ball", "tangent_frames",
    "query_faces", "neighbourhood_sums", "block_columns",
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
    start = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
    np.cumsum(np.bincount(lin, minlength=len(start) - 1), out=start[1:])
    return start, order.astype(np.int64), lo.astype(np.float64), cell, dims.astype(np.int64)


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
    """Indices of a greedy Poisson-disc subset of ``points`` (no two closer than ``spacing``), in index order.
    The grid's cells are twice ``spacing`` (a ball spans 2-3 cells a side): a finer grid costs more to
    build than it saves in distance tests (the cells only find the candidates; the subset is the same)."""
    return np.flatnonzero(_poisson_kernel(*build_grid(points, 4.0 * spacing), points, spacing))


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


@njit(cache=True, inline="always")
def _annulus(d, radii):  # pragma: no cover - numba
    """Index of the first of the ascending ``radii`` above ``d`` (``d`` below the last)."""
    s = 0
    while radii[s] <= d:
        s += 1
    return s


@njit(cache=True, inline="always")
def _soft(x, nb):  # pragma: no cover - numba
    """Linear split of bin coordinate ``x`` in [0, nb] between the two nearest bin centres (k + 0.5).

    Returns ``(k0, w0, k1, w1)``; at the outer half-bins the whole weight goes to the end bin.
    """
    y = min(max(x - 0.5, 0.0), nb - 1.0)
    k0 = min(int(y), nb - 2)
    f = y - k0
    return k0, 1.0 - f, k0 + 1, f


@njit(cache=True, inline="always")
def _acos(x):  # pragma: no cover - numba
    """arccos to within 7e-5 rad (Abramowitz & Stegun 4.4.45), several times cheaper than libm."""
    ax = min(abs(x), 1.0)
    r = np.sqrt(1.0 - ax) * (1.5707288 + ax * (-0.2121144 + ax * (0.0742610 - 0.0187293 * ax)))
    return r if x >= 0.0 else np.pi - r


@njit(cache=True, inline="always")
def _splat1(x, nb):  # pragma: no cover - numba
    """Bilinear split of continuous bin coordinate ``x`` (bin centres at k + 0.5): (k0, w0, k1, w1)."""
    y = x - 0.5
    k0 = int(np.floor(y))
    f = y - k0
    w0, w1 = 1.0 - f, f
    k1 = k0 + 1
    if k0 < 0:
        k0, w0 = 0, 0.0
    if k1 > nb - 1:
        k1, w1 = nb - 1, 0.0
    return k0, w0, k1, w1


@njit(parallel=True, cache=True, nogil=True)
def _sums(start, order, lo, cell, dims, cd, nd, ad, c, n, t1, t2, rmax,
          cur_radii, pca_radii, sc_ratio2, sc_fine, si_radius, si_bins):  # pragma: no cover - numba
    """Every neighbourhood block's sums from one ball of radius ``rmax`` per query face; a block
    whose radii are empty is skipped (its output has no rows). See :func:`neighbourhood_sums`."""
    nq = c.shape[0]
    n_cur, n_pca, n_sc = cur_radii.shape[0], pca_radii.shape[0], sc_ratio2.shape[0]
    cur_r = cur_radii[n_cur - 1] if n_cur else 0.0
    pca_r = pca_radii[n_pca - 1] if n_pca else 0.0
    n_fine = 5 * sc_ratio2[n_sc - 1] if n_sc else 0
    sc_r2 = n_fine * sc_fine
    si_r2 = 2.0 * si_radius * si_radius if si_bins else 0.0
    cur = np.zeros((nq if n_cur else 0, n_cur, 9))
    pca = np.zeros((nq if n_pca else 0, n_pca, 10))
    sc = np.zeros((nq if n_sc else 0, 3 * n_sc * 30))
    si = np.zeros((nq if si_bins else 0, si_bins, si_bins))
    a_scale = 6.0 / np.pi
    da = si_radius / max(si_bins, 1)
    db = 2.0 * si_radius / max(si_bins, 1)
    for i in prange(nq):
        nb = ball(start, order, lo, cell, dims, cd, c[i], rmax)
        acc_cur = np.zeros((n_cur, 9))
        acc_pca = np.zeros((n_pca, 10))
        acc_sc = np.zeros((3, n_fine, 6))
        ring = np.zeros(n_fine)
        acc_si = np.zeros((si_bins, si_bins))
        si_tot = 0.0
        for k in range(nb.shape[0]):
            j = nb[k]
            dx = cd[j, 0] - c[i, 0]
            dy = cd[j, 1] - c[i, 1]
            dz = cd[j, 2] - c[i, 2]
            d2 = dx * dx + dy * dy + dz * dz
            d = np.sqrt(d2)
            w = ad[j]
            if d < cur_r:  # CUR: normal variation in the tangent frame, per annulus
                s = _annulus(d, cur_radii)
                u = dx * t1[i, 0] + dy * t1[i, 1] + dz * t1[i, 2]
                v = dx * t2[i, 0] + dy * t2[i, 1] + dz * t2[i, 2]
                ex = nd[j, 0] - n[i, 0]
                ey = nd[j, 1] - n[i, 1]
                ez = nd[j, 2] - n[i, 2]
                du = ex * t1[i, 0] + ey * t1[i, 1] + ez * t1[i, 2]
                dv = ex * t2[i, 0] + ey * t2[i, 1] + ez * t2[i, 2]
                acc_cur[s, 0] += w
                acc_cur[s, 1] += w * u * u
                acc_cur[s, 2] += w * u * v
                acc_cur[s, 3] += w * v * v
                acc_cur[s, 4] += w * u * du
                acc_cur[s, 5] += w * v * du
                acc_cur[s, 6] += w * u * dv
                acc_cur[s, 7] += w * v * dv
                acc_cur[s, 8] += w * (1.0 - (n[i, 0] * nd[j, 0] + n[i, 1] * nd[j, 1] + n[i, 2] * nd[j, 2]))
            if d < pca_r:  # PCA: first and second moments, per annulus
                s = _annulus(d, pca_radii)
                acc_pca[s, 0] += w
                acc_pca[s, 1] += w * dx
                acc_pca[s, 2] += w * dy
                acc_pca[s, 3] += w * dz
                acc_pca[s, 4] += w * dx * dx
                acc_pca[s, 5] += w * dx * dy
                acc_pca[s, 6] += w * dx * dz
                acc_pca[s, 7] += w * dy * dy
                acc_pca[s, 8] += w * dy * dz
                acc_pca[s, 9] += w * dz * dz
            if d2 < sc_r2 and d2 > 1e-12:  # SC: three angles, fine d^2 rings
                fb = min(int(d2 / sc_fine), n_fine - 1)
                inv = 1.0 / d
                ring[fb] += w
                for kind in range(3):
                    if kind == 0:
                        cosine = n[i, 0] * nd[j, 0] + n[i, 1] * nd[j, 1] + n[i, 2] * nd[j, 2]
                    elif kind == 1:
                        cosine = (n[i, 0] * dx + n[i, 1] * dy + n[i, 2] * dz) * inv
                    else:
                        cosine = (nd[j, 0] * dx + nd[j, 1] * dy + nd[j, 2] * dz) * inv
                    a0, w0, a1, w1 = _soft(_acos(cosine) * a_scale, 6)
                    acc_sc[kind, fb, a0] += w * w0
                    acc_sc[kind, fb, a1] += w * w1
            if d2 < si_r2:  # SI: cylindrical coordinates about the normal, splatted
                beta = n[i, 0] * dx + n[i, 1] * dy + n[i, 2] * dz
                alpha = np.sqrt(max(d2 - beta * beta, 0.0))
                if alpha < si_radius and abs(beta) < si_radius:
                    si_tot += w
                    r0, wr0, r1, wr1 = _splat1((si_radius - beta) / db, si_bins)
                    c0, wc0, c1, wc1 = _splat1(alpha / da, si_bins)
                    sr = wr0 + wr1  # clipped edge weights renormalised: every sample adds its full area
                    sc_ = wc0 + wc1
                    wr0 /= sr
                    wr1 /= sr
                    wc0 /= sc_
                    wc1 /= sc_
                    acc_si[r0, c0] += w * wr0 * wc0
                    acc_si[r0, c1] += w * wr0 * wc1
                    acc_si[r1, c0] += w * wr1 * wc0
                    acc_si[r1, c1] += w * wr1 * wc1
        if n_cur:
            cur[i] = acc_cur
        if n_pca:
            pca[i] = acc_pca
        for s in range(n_sc):  # SC: rings merged per scale, each histogram over its ball's area
            tot = 0.0
            for fb in range(5 * sc_ratio2[s]):
                tot += ring[fb]
            if tot <= 0.0:
                continue
            for kind in range(3):
                base = (kind * n_sc + s) * 30
                for fb in range(5 * sc_ratio2[s]):
                    b = fb // sc_ratio2[s]
                    for t in range(6):
                        sc[i, base + 6 * b + t] += acc_sc[kind, fb, t] / tot
        if si_bins and si_tot > 0.0:
            si[i] = acc_si / si_tot
    return cur, pca, sc, si


def neighbourhood_sums(
    mesh: Mesh, sample: SurfaceSample, faces: np.ndarray | None = None, *,
    cur_radii: tuple[float, ...] = (), pca_radii: tuple[float, ...] = (), sc_ratio2: tuple[int, ...] = (),
    sc_fine: float = 0.0, si_radius: float = 0.0, si_bins: int = 0,
) -> dict[str, np.ndarray]:
    """The sums of the neighbourhood blocks given parameters, for the query ``faces`` (None: all),
    from one ball query per face (the largest radius asked for) over ``sample``:

    - ``CUR`` (Q, S, 9) per annulus of ``cur_radii``: w, uu, uv, vv, u dnu, v dnu, u dnv, v dnv,
      w(1 - n.n) in the face's tangent frame (:mod:`.curvature`);
    - ``PCA`` (Q, S, 10) per annulus of ``pca_radii``: w, w d (3), w d d^T (xx, xy, xz, yy, yz, zz) (:mod:`.pca`);
    - ``SC`` (Q, 3 S 30) the shape-context histograms, scale ``s`` of ``5 sc_ratio2[s]`` rings of
      ``sc_fine`` mm^2 in d^2, each summing to 1 (:mod:`.shape_context`);
    - ``SI`` (Q, B, B) the spin images of radius ``si_radius``, ``si_bins`` bins, summing to 1 (:mod:`.spin_image`).
    """
    c, n, corner = query_faces(mesh, faces)
    t1, t2 = tangent_frames(n, corner - c) if cur_radii else (n, n)
    cur = np.asarray(cur_radii, dtype=np.float64)
    pca = np.asarray(pca_radii, dtype=np.float64)
    ratio2 = np.asarray(sc_ratio2, dtype=np.int64)
    reach = [*cur_radii[-1:], *pca_radii[-1:], *([np.sqrt(5 * sc_ratio2[-1] * sc_fine)] if sc_ratio2 else []),
             *([si_radius * np.sqrt(2.0)] if si_bins else [])]
    if not reach:
        return {}
    rmax = float(max(reach))
    out = _sums(*build_grid(sample.points, rmax), sample.points, sample.normals, sample.areas, c, n, t1, t2, rmax,
                cur, pca, ratio2, float(sc_fine), float(si_radius), int(si_bins))
    asked = (bool(cur_radii), bool(pca_radii), bool(sc_ratio2), bool(si_bins))
    return {name: arr for name, arr, on in zip(("CUR", "PCA", "SC", "SI"), out, asked) if on}


def block_columns(
    mesh: Mesh, sample: SurfaceSample | None, faces: np.ndarray | None, name: str, params: dict,
    from_sums: Callable[[np.ndarray, np.ndarray], np.ndarray],
) -> np.ndarray:
    """One neighbourhood block alone: its ``name``'s :func:`neighbourhood_sums` of ``params``
    turned into its columns by ``from_sums(sums, query normals)`` (the sample made when not given)."""
    smp = sample if sample is not None else surface_sample(mesh)
    return from_sums(neighbourhood_sums(mesh, smp, faces, **params)[name], query_faces(mesh, faces)[1])
