"""COORD block (7 dims): the face centroid's position in the canonical frame (Xu et al. 2018, Sec. 4.2).

The paper's own addition to the features of Guo et al. 2015: teeth sit at typical places of an
aligned arch, so position helps tell them apart. The mesh must already be in the canonical
frame (:mod:`toothseg.orient`: z occlusal, y anterior, origin at the arch centre; mm).

Columns: ``x, y, z`` (mm); spherical ``rho = |c|`` (mm), ``theta = arccos(z / rho)`` (polar
angle from +z, rad, in [0, pi]), ``phi = atan2(x, y)`` (azimuth measured from the anterior
axis +y toward +x, rad, in (-pi, pi]); and ``|phi|``, which is the same for a tooth and its
mirror image across the y-z plane (the paper's left/right-symmetric coordinate). Measuring
``phi`` from +y is our choice (the paper does not say) and is what makes ``|phi|`` symmetric.
This block alone is, by design, not invariant to rigid motions.
"""

from __future__ import annotations

import numpy as np

from ..mesh import Mesh

__all__ = ["QUANTITIES", "DIM", "names", "compute"]

QUANTITIES = ("x", "y", "z", "rho", "theta", "phi", "abs_phi")
DIM = len(QUANTITIES)


def names() -> list[str]:
    return [f"COORD.{q}" for q in QUANTITIES]


def compute(mesh: Mesh, faces: np.ndarray | None = None) -> np.ndarray:
    """(Q, 7) float32 COORD block of the query ``faces`` (None: all)."""
    x, y, z = (mesh.face_centroids if faces is None else mesh.face_centroids[faces]).T
    rho = np.sqrt(x * x + y * y + z * z)
    theta = np.arccos(np.clip(np.divide(z, rho, out=np.ones_like(z), where=rho > 0), -1.0, 1.0))
    phi = np.arctan2(x, y)
    return np.stack([x, y, z, rho, theta, phi, np.abs(phi)], axis=1).astype(np.float32)
