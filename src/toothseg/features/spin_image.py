"""SI block (100 dims): a 10 x 10 spin image per face (Johnson & Hebert 1999).

Used by Kalogerakis et al. 2010 and Guo et al. 2015 (kept by Xu et al. 2018, Sec. 4.2). For face
``i`` each surface sample ``j`` (:mod:`toothseg.features._local`) has cylindrical coordinates
about the axis ``(c_i, n_i)``: height ``beta = n_i . (c_j - c_i)`` and radius ``alpha = sqrt(|c_j - c_i|^2 - beta^2)`` (mm).
Support: ``alpha < R`` and ``|beta| < R`` with ``R = RADIUS_MM`` = 6 mm; 10 alpha bins of
0.6 mm and 10 beta bins of 1.2 mm. The sample area ``a_j`` is splatted bilinearly between bin
centres (smoother than nearest-bin counting, so nearly resolution independent) and the image
is divided by the total area in the support (sums to 1).
Order: row = beta bin from +R (top, the side the normal points to) down to -R, column = alpha
bin from the axis outwards: column ``10*row + col``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..mesh import Mesh
from ._local import SurfaceSample, ball, build_grid, query_faces, surface_sample

__all__ = ["RADIUS_MM", "N_BINS", "DIM", "names", "compute"]

RADIUS_MM = 6.0
N_BINS = 10
DIM = N_BINS * N_BINS


def names() -> list[str]:
    return [f"SI.beta{r}.alpha{c}" for r in range(N_BINS) for c in range(N_BINS)]


@njit(cache=True)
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


@njit(parallel=True, cache=True)
def _spin_images(start, order, lo, cell, dims, cd, ad, c, n, radius, nb):  # pragma: no cover - numba
    nf = c.shape[0]
    img = np.zeros((nf, nb, nb))
    da = radius / nb
    db = 2.0 * radius / nb
    for i in prange(nf):
        ids = ball(start, order, lo, cell, dims, cd, c[i], radius * np.sqrt(2.0))
        tot = 0.0
        acc = np.zeros((nb, nb))
        for k in range(ids.shape[0]):
            j = ids[k]
            dx = cd[j, 0] - c[i, 0]
            dy = cd[j, 1] - c[i, 1]
            dz = cd[j, 2] - c[i, 2]
            beta = n[i, 0] * dx + n[i, 1] * dy + n[i, 2] * dz
            alpha = np.sqrt(max(dx * dx + dy * dy + dz * dz - beta * beta, 0.0))
            if alpha >= radius or abs(beta) >= radius:
                continue
            w = ad[j]
            tot += w
            r0, wr0, r1, wr1 = _splat1((radius - beta) / db, nb)
            c0, wc0, c1, wc1 = _splat1(alpha / da, nb)
            # renormalise the clipped edge weights so every face contributes its full area
            sr = wr0 + wr1
            sc = wc0 + wc1
            wr0 /= sr
            wr1 /= sr
            wc0 /= sc
            wc1 /= sc
            acc[r0, c0] += w * wr0 * wc0
            acc[r0, c1] += w * wr0 * wc1
            acc[r1, c0] += w * wr1 * wc0
            acc[r1, c1] += w * wr1 * wc1
        if tot > 0.0:
            img[i] = acc / tot
    return img


def compute(mesh: Mesh, sample: SurfaceSample | None = None, faces: np.ndarray | None = None) -> np.ndarray:
    """(Q, 100) float32 SI block of the query ``faces`` (None: all), column ``10*row + col``."""
    smp = sample if sample is not None else surface_sample(mesh)
    c, n, _ = query_faces(mesh, faces)
    grid = build_grid(smp.points, RADIUS_MM * np.sqrt(2.0))
    img = _spin_images(*grid, smp.points, smp.areas, c, n, RADIUS_MM, N_BINS)
    return img.reshape(len(c), DIM).astype(np.float32)
