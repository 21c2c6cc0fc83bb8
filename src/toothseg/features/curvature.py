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

from ..mesh import Mesh
from ._local import SurfaceSample, block_columns, neighbourhood_sums, surface_sample

__all__ = ["RADII_MM", "QUANTITIES", "DIM", "SUMS", "names", "principal_curvatures", "from_sums", "compute"]

RADII_MM = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0)
QUANTITIES = ("k1", "k2", "mean", "gauss", "shape_index", "curvedness", "anisotropy", "normal_dev")
DIM = len(RADII_MM) * len(QUANTITIES)


def names() -> list[str]:
    return [f"CUR.{q}.r{r:g}" for q in QUANTITIES for r in RADII_MM]


def principal_curvatures(
    mesh: Mesh, sample: SurfaceSample | None = None, radii: tuple[float, ...] = RADII_MM,
    faces: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(k1, k2, normal_dev)``, each (Q, len(radii)) for the query ``faces`` (None: all), from the
    normal-variation fit above."""
    smp = sample if sample is not None else surface_sample(mesh)
    return _fit(neighbourhood_sums(mesh, smp, faces, cur_radii=tuple(radii))["CUR"])


SUMS = {"cur_radii": RADII_MM}
"""The :func:`~toothseg.features._local.neighbourhood_sums` parameters of this block."""


def _fit(sums: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(k1, k2, normal_dev)`` from the per-annulus sums (Q, S, 9) of ``neighbourhood_sums``."""
    m = np.cumsum(sums, axis=1)  # annuli -> balls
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


def from_sums(sums: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """(Q, 64) float32 CUR block from its sums (``neighbourhood_sums(..., **SUMS)["CUR"]``; the
    query normals are not needed), column ``8*q + s`` (quantity q of ``QUANTITIES``, scale s)."""
    k1, k2, dev = _fit(sums)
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


def compute(mesh: Mesh, sample: SurfaceSample | None = None, faces: np.ndarray | None = None) -> np.ndarray:
    """(Q, 64) float32 CUR block of the query ``faces`` (None: all)."""
    return block_columns(mesh, sample, faces, "CUR", SUMS, from_sums)
