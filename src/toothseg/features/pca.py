"""PCA block (48 dims): eigenvalue features of the neighbourhood covariance at 4 radii.

Kalogerakis et al. 2010 (kept by Guo et al. 2015 and Xu et al. 2018, Sec. 4.2) use ratios of the
singular values of the covariance of surface points around each face at several radii. Here
the area-weighted covariance of the surface samples (:mod:`toothseg.features._local`) inside a
ball of radius ``r`` around the centroid of face ``i`` is taken, its eigenvalues ``l1 >= l2 >= l3 >= 0`` (mm^2) and
``e_k = l_k / (l1 + l2 + l3)``.

Scales: ``RADII_MM`` = 2, 4, 6, 8 mm. Per scale, 12 unitless features (``QUANTITIES``):
e1, e2, e3; linearity ``(l1-l2)/l1``; planarity ``(l2-l3)/l1``; sphericity ``l3/l1``;
omnivariance ``(e1 e2 e3)^(1/3)``; anisotropy ``(l1-l3)/l1``; eigenentropy ``-sum e ln e``;
spread ``sqrt(l1+l2+l3)/r``; offset ``|mean - c_i|/r`` (large at borders and creases); and
normal variance ``n_i^T C n_i / (l1+l2+l3)``, the share of the spread along the face normal
(equal to e3 where the least-variance axis is the normal; unlike ``|v3 . n_i|`` it stays
well defined when eigenvalues coincide).
All are bounded (the classic raw ratios ``l1/l3`` are not, so they are replaced by the
linearity/planarity/sphericity family). Order: scale-major, quantity fastest: column
``12*s + q`` (so the 12 features of one radius sit side by side, radii in consecutive runs).
"""

from __future__ import annotations

import numpy as np

from ..mesh import Mesh
from ._local import SurfaceSample, block_columns

__all__ = ["RADII_MM", "QUANTITIES", "DIM", "SUMS", "names", "from_sums", "compute"]

RADII_MM = (2.0, 4.0, 6.0, 8.0)
QUANTITIES = (
    "e1", "e2", "e3", "linearity", "planarity", "sphericity", "omnivariance", "anisotropy",
    "eigenentropy", "spread", "offset", "normal_variance",
)
DIM = len(RADII_MM) * len(QUANTITIES)


def names() -> list[str]:
    return [f"PCA.{q}.r{r:g}" for r in RADII_MM for q in QUANTITIES]


SUMS = {"pca_radii": RADII_MM}
"""The :func:`~toothseg.features._local.neighbourhood_sums` parameters of this block."""


def from_sums(sums: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(Q, 48) float32 PCA block from its sums (``neighbourhood_sums(..., **SUMS)["PCA"]``) and the
    query faces' unit normals (Q, 3), column ``12*s + q``."""
    r = np.asarray(RADII_MM, dtype=np.float64)
    m = np.cumsum(sums, axis=1)
    w = np.maximum(m[..., 0], 1e-30)
    mean = m[..., 1:4] / w[..., None]
    second = m[..., [4, 5, 6, 5, 7, 8, 6, 8, 9]].reshape(m.shape[:2] + (3, 3)) / w[..., None, None]
    cov = second - mean[..., :, None] * mean[..., None, :]
    lam = np.linalg.eigvalsh(cov)  # ascending
    lam = np.maximum(lam[..., ::-1], 0.0)  # l1 >= l2 >= l3
    l1, l2, l3 = np.moveaxis(lam, -1, 0)
    tot = lam.sum(axis=-1)
    e = lam / np.maximum(tot, 1e-30)[..., None]
    l1s = np.maximum(l1, 1e-30)
    ent = -np.sum(e * np.log(np.maximum(e, 1e-30)), axis=-1)
    normal_var = np.einsum("fi,fsij,fj->fs", normals, cov, normals) / np.maximum(tot, 1e-30)
    feats = np.stack(
        [
            e[..., 0], e[..., 1], e[..., 2],
            (l1 - l2) / l1s, (l2 - l3) / l1s, l3 / l1s,
            np.cbrt(e[..., 0] * e[..., 1] * e[..., 2]),
            (l1 - l3) / l1s,
            ent,
            np.sqrt(tot) / r,
            np.linalg.norm(mean, axis=-1) / r,
            np.clip(normal_var, 0.0, 1.0),
        ],
        axis=-1,
    )  # (F, S, 12)
    return feats.reshape(len(sums), DIM).astype(np.float32)


def compute(mesh: Mesh, sample: SurfaceSample | None = None, faces: np.ndarray | None = None) -> np.ndarray:
    """(Q, 48) float32 PCA block of the query ``faces`` (None: all)."""
    return block_columns(mesh, sample, faces, "PCA", SUMS, from_sums)
