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

from ..mesh import Mesh
from ._local import SurfaceSample, block_columns

__all__ = ["RADII_MM", "ANGLES", "N_DIST", "N_ANGLE", "DIM", "SUMS", "names", "from_sums", "compute"]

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


SUMS = {"sc_ratio2": tuple(int(round((r / RADII_MM[0]) ** 2)) for r in RADII_MM), "sc_fine": RADII_MM[0] ** 2 / N_DIST}
"""The :func:`~toothseg.features._local.neighbourhood_sums` parameters of this block: scale ``s`` merges
``sc_ratio2[s]`` of the innermost scale's ``sc_fine`` mm^2-wide d^2 rings per ring."""


def from_sums(sums: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """(Q, 270) float32 SC block: the histograms ``neighbourhood_sums(..., **SUMS)["SC"]`` themselves,
    column ``90*k + 30*s + 6*b + t``."""
    return sums.astype(np.float32)


def compute(mesh: Mesh, sample: SurfaceSample | None = None, faces: np.ndarray | None = None) -> np.ndarray:
    """(Q, 270) float32 SC block of the query ``faces`` (None: all)."""
    return block_columns(mesh, sample, faces, "SC", SUMS, from_sums)
