"""CUR block (64 dims): principal curvatures and derived quantities at 8 scales.

Kalogerakis et al. 2010 / Guo et al. 2015 use curvature at several neighbourhood sizes; Xu et al.
2018, Sec. 4.2, keep that block. At each face centroid ``c_i`` with unit normal ``n_i`` and
tangent frame ``(t1, t2)``, the shape operator ``S`` (symmetric 2x2) is fitted by area-weighted
least squares to the variation of the normals of the surface samples ``j`` (see
:mod:`toothseg.features._local`) inside a ball of radius ``r``::

    P_t (n_j - n_i) ~= S [u_j, v_j]^T,   u_j = (c_j - c_i).t1,  v_j = (c_j - c_i).t2

Its eigenvalues ``k1 >= k2`` are the principal curvatures in 1/mm, positive where the surface
bends away from its normal (a sphere with outward normals has ``k1 = k2 = +1/r``).

Scales: ball radii ``RADII_MM`` = 1, 1.5, 2, 2.5, 3, 4, 5, 6 mm.
Per scale, 8 quantities (``QUANTITIES``): k1, k2 (1/mm), mean ``H = (k1+k2)/2`` (1/mm),
Gaussian ``K = k1 k2`` (1/mm^2), shape index ``(2/pi) atan2(k1+k2, k1-k2)`` in [-1, 1],
curvedness ``sqrt((k1^2+k2^2)/2)`` (1/mm), anisotropy ``k1-k2`` (1/mm), and normal deviation
``sum_j a_j (1 - n_i.n_j) / sum_j a_j`` (unitless, the fit-free bending measure).
Order: quantity-major, scale fastest: column ``8*q + s``. No normalisation here (see
:mod:`toothseg.features.normalize`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..mesh import Mesh
from ._local import SurfaceSample, ball, build_grid, query_faces, shell_offset, surface_sample, tangent_frames

__all__ = ["RADII_MM", "QUANTITIES", "DIM", "names", "compute"]

RADII_MM = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0)
QUANTITIES = ("k1", "k2", "mean", "gauss", "shape_index", "curvedness", "anisotropy", "normal_dev")
DIM = len(RADII_MM) * len(QUANTITIES)


def names() -> list[str]:
    return [f"CUR.{q}.r{r:g}" for q in QUANTITIES for r in RADII_MM]


@njit(parallel=True, cache=True)
def _moments(start, order, lo, cell, dims, cd, nd, ad, c, n, t1, t2, radii):  # pragma: no cover - numba
    """(F, S, 9) area-weighted sums per ball annulus: w, uu, uv, vv, u dnu, v dnu, u dnv, v dnv, w(1-n.n).

    Queries: face centroids ``c``, normals ``n``, frames ``t1, t2``; data: samples ``cd, nd, ad``.
    """
    nf = c.shape[0]
    ns = radii.shape[0]
    out = np.zeros((nf, ns, 9))
    rmax = radii[ns - 1]
    for i in prange(nf):
        nb = ball(start, order, lo, cell, dims, cd, c[i], rmax)
        acc = np.zeros((ns, 9))
        for k in range(nb.shape[0]):
            j = nb[k]
            dx, dy, dz, s = shell_offset(cd[j], c[i], radii)
            u = dx * t1[i, 0] + dy * t1[i, 1] + dz * t1[i, 2]
            v = dx * t2[i, 0] + dy * t2[i, 1] + dz * t2[i, 2]
            ex = nd[j, 0] - n[i, 0]
            ey = nd[j, 1] - n[i, 1]
            ez = nd[j, 2] - n[i, 2]
            du = ex * t1[i, 0] + ey * t1[i, 1] + ez * t1[i, 2]
            dv = ex * t2[i, 0] + ey * t2[i, 1] + ez * t2[i, 2]
            w = ad[j]
            acc[s, 0] += w
            acc[s, 1] += w * u * u
            acc[s, 2] += w * u * v
            acc[s, 3] += w * v * v
            acc[s, 4] += w * u * du
            acc[s, 5] += w * v * du
            acc[s, 6] += w * u * dv
            acc[s, 7] += w * v * dv
            acc[s, 8] += w * (1.0 - (n[i, 0] * nd[j, 0] + n[i, 1] * nd[j, 1] + n[i, 2] * nd[j, 2]))
        out[i] = acc
    return out


def principal_curvatures(
    mesh: Mesh, sample: SurfaceSample | None = None, radii: tuple[float, ...] = RADII_MM,
    faces: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(k1, k2, normal_dev)``, each (Q, len(radii)) for the query ``faces`` (None: all), from the
    normal-variation fit above."""
    smp = sample if sample is not None else surface_sample(mesh)
    c, n, corner = query_faces(mesh, faces)
    t1, t2 = tangent_frames(n, corner - c)
    r = np.asarray(radii, dtype=np.float64)
    grid = build_grid(smp.points, r[-1])
    m = np.cumsum(_moments(*grid, smp.points, smp.normals, smp.areas, c, n, t1, t2, r), axis=1)  # annuli -> balls
    w, uu, uv, vv, udu, vdu, udv, vdv, dev = np.moveaxis(m, 2, 0)
    ridge = 1e-9 * (uu + vv) + 1e-30
    A = np.zeros(w.shape + (3, 3))
    A[..., 0, 0], A[..., 0, 1] = uu + ridge, uv
    A[..., 1, 0], A[..., 1, 1], A[..., 1, 2] = uv, uu + vv + ridge, uv
    A[..., 2, 1], A[..., 2, 2] = uv, vv + ridge
    b = np.stack([udu, vdu + udv, vdv], axis=-1)
    s11, s12, s22 = np.moveaxis(np.linalg.solve(A, b[..., None])[..., 0], -1, 0)
    half_tr = 0.5 * (s11 + s22)
    disc = np.sqrt((0.5 * (s11 - s22)) ** 2 + s12**2)
    dev = np.divide(dev, w, out=np.zeros_like(dev), where=w > 0)
    return half_tr + disc, half_tr - disc, dev


def compute(mesh: Mesh, sample: SurfaceSample | None = None, faces: np.ndarray | None = None) -> np.ndarray:
    """(Q, 64) float32 CUR block of the query ``faces`` (None: all), column ``8*q + s`` (quantity q
    of ``QUANTITIES``, scale s)."""
    k1, k2, dev = principal_curvatures(mesh, sample, faces=faces)
    feats = [
        k1,
        k2,
        0.5 * (k1 + k2),
        k1 * k2,
        (2.0 / np.pi) * np.arctan2(k1 + k2, k1 - k2),
        np.sqrt(0.5 * (k1**2 + k2**2)),
        k1 - k2,
        dev,
    ]
    return np.concatenate(feats, axis=1).astype(np.float32)
