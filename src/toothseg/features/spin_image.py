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

from ..mesh import Mesh
from ._local import SurfaceSample, block_columns

__all__ = ["RADIUS_MM", "N_BINS", "DIM", "SUMS", "names", "from_sums", "compute"]

RADIUS_MM = 6.0
N_BINS = 10
DIM = N_BINS * N_BINS


def names() -> list[str]:
    return [f"SI.beta{r}.alpha{c}" for r in range(N_BINS) for c in range(N_BINS)]


SUMS = {"si_radius": RADIUS_MM, "si_bins": N_BINS}
"""The :func:`~toothseg.features._local.neighbourhood_sums` parameters of this block."""


def from_sums(sums: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """(Q, 100) float32 SI block: the images ``neighbourhood_sums(..., **SUMS)["SI"]`` flattened,
    column ``10*row + col``."""
    return sums.reshape(len(sums), DIM).astype(np.float32)


def compute(mesh: Mesh, sample: SurfaceSample | None = None, faces: np.ndarray | None = None) -> np.ndarray:
    """(Q, 100) float32 SI block of the query ``faces`` (None: all)."""
    return block_columns(mesh, sample, faces, "SI", SUMS, from_sums)
