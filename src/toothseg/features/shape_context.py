"""SC block (270 dims): shape-context histograms of distance x angle at 3 scales.

Kalogerakis et al. 2010 (via Guo et al. 2015; Xu et al. 2018, Sec. 4.2) histogram, around each
face, the surrounding surface by distance and by the angle between normals. Here, for face
``i`` and every surface sample ``j`` (:mod:`toothseg.features._local`) within a ball of radius
``R`` (Euclidean distance ``d = |c_j - c_i|`` instead of geodesic, which is close at these radii
and much cheaper; samples at the query point itself are skipped), the sample area ``a_j`` is
added to a 5 x 6 histogram (distance bin, angle bin), for three rotation-invariant angles:

- ``normal``: angle(n_i, n_j), how much the surface turns;
- ``elev_i``: angle(n_i, c_j - c_i), where the neighbour lies relative to face i's tangent
  plane (below 90 deg: on the side the normal points to, as around a concave crease);
- ``elev_j``: angle(n_j, c_j - c_i), the same seen from the neighbour.

Scales ``RADII_MM`` = 3, 6, 9 mm. Distance bins are equal-area rings, edges ``R sqrt(k/5)``
(each holds a fifth of a flat disc's area), i.e. uniform in ``d^2``; the rings of all three
scales are unions of the 1.8 mm^2-wide ``d^2`` rings of the 3 mm scale, so one pass bins them
all. Angle bins are 6 uniform bins over [0, pi], filled softly (linearly between bin centres):
a neighbour exactly on an edge, e.g. in the tangent plane (``elev = 90 deg``, a bin edge),
splits its area evenly instead of falling on one side by rounding, so the histograms are
continuous in the geometry. Each (angle, scale) histogram is divided by the total area inside
its ball, so it sums to 1 (0 for an isolated face). Order: angle-kind-major, then scale, then distance, angle fastest:
column ``90*k + 30*s + 6*b + t``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..mesh import Mesh
from ._local import SurfaceSample, ball, build_grid, query_faces, surface_sample

__all__ = ["RADII_MM", "ANGLES", "N_DIST", "N_ANGLE", "DIM", "names", "compute"]

RADII_MM = (3.0, 6.0, 9.0)  # (R / 3 mm)^2 must be integers: rings are merged from 3 mm ones
ANGLES = ("normal", "elev_i", "elev_j")
N_DIST = 5
N_ANGLE = 6
DIM = len(ANGLES) * len(RADII_MM) * N_DIST * N_ANGLE


def names() -> list[str]:
    return [
        f"SC.{k}.r{r:g}.d{b}.a{t}"
        for k in ANGLES for r in RADII_MM for b in range(N_DIST) for t in range(N_ANGLE)
    ]


@njit(cache=True)
def _soft(x, nb):  # pragma: no cover - numba
    """Linear split of bin coordinate ``x`` in [0, nb] between the two nearest bin centres (k + 0.5).

    Returns ``(k0, w0, k1, w1)``; at the outer half-bins the whole weight goes to the end bin.
    """
    y = min(max(x - 0.5, 0.0), nb - 1.0)
    k0 = min(int(y), nb - 2)
    f = y - k0
    return k0, 1.0 - f, k0 + 1, f


@njit(cache=True)
def _acos(x):  # pragma: no cover - numba
    """arccos to within 7e-5 rad (Abramowitz & Stegun 4.4.45), several times cheaper than libm."""
    ax = min(abs(x), 1.0)
    r = np.sqrt(1.0 - ax) * (1.5707288 + ax * (-0.2121144 + ax * (0.0742610 - 0.0187293 * ax)))
    return r if x >= 0.0 else np.pi - r


@njit(parallel=True, cache=True)
def _histograms(start, order, lo, cell, dims, cd, nd, ad, c, n, ratio2, fine):  # pragma: no cover - numba
    """(F, 3*S*30) histograms, each summing to 1 (or 0 when the ball holds no other sample).

    Distances are first binned in ``d^2`` steps of ``fine`` mm^2 (the innermost ring width of
    the smallest scale); scale ``s`` (radius^2 = ``ratio2[s] * 5 * fine``) merges ``ratio2[s]``
    fine rings per ring. Angles are soft-binned.
    """
    nf = c.shape[0]
    ns = ratio2.shape[0]
    n_fine = 5 * ratio2[ns - 1]
    rmax = np.sqrt(n_fine * fine)
    h = np.zeros((nf, 3 * ns * 30))
    a_scale = 6.0 / np.pi
    for i in prange(nf):
        nb = ball(start, order, lo, cell, dims, cd, c[i], rmax)
        acc = np.zeros((3, n_fine, 6))
        ring = np.zeros(n_fine)
        for k in range(nb.shape[0]):
            j = nb[k]
            dx = cd[j, 0] - c[i, 0]
            dy = cd[j, 1] - c[i, 1]
            dz = cd[j, 2] - c[i, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 <= 1e-12:
                continue
            fb = min(int(d2 / fine), n_fine - 1)
            inv = 1.0 / np.sqrt(d2)
            w = ad[j]
            ring[fb] += w
            for kind in range(3):
                if kind == 0:
                    cosine = n[i, 0] * nd[j, 0] + n[i, 1] * nd[j, 1] + n[i, 2] * nd[j, 2]
                elif kind == 1:
                    cosine = (n[i, 0] * dx + n[i, 1] * dy + n[i, 2] * dz) * inv
                else:
                    cosine = (nd[j, 0] * dx + nd[j, 1] * dy + nd[j, 2] * dz) * inv
                t0, w0, t1, w1 = _soft(_acos(cosine) * a_scale, 6)
                acc[kind, fb, t0] += w * w0
                acc[kind, fb, t1] += w * w1
        for s in range(ns):
            tot = 0.0
            for fb in range(5 * ratio2[s]):
                tot += ring[fb]
            if tot <= 0.0:
                continue
            for kind in range(3):
                base = (kind * ns + s) * 30
                for fb in range(5 * ratio2[s]):
                    b = fb // ratio2[s]
                    for t in range(6):
                        h[i, base + 6 * b + t] += acc[kind, fb, t] / tot
    return h


def compute(mesh: Mesh, sample: SurfaceSample | None = None, faces: np.ndarray | None = None) -> np.ndarray:
    """(Q, 270) float32 SC block of the query ``faces`` (None: all), column ``90*k + 30*s + 6*b + t``."""
    smp = sample if sample is not None else surface_sample(mesh)
    c, n, _ = query_faces(mesh, faces)
    r = np.asarray(RADII_MM, dtype=np.float64)
    grid = build_grid(smp.points, r[-1])
    ratio2 = np.rint((r / r[0]) ** 2).astype(np.int64)
    h = _histograms(*grid, smp.points, smp.normals, smp.areas, c, n, ratio2, r[0] ** 2 / N_DIST)
    return h.astype(np.float32)
