"""The input check every scan passes before the first stage: reject what cannot be a jaw scan,
repair what can, and map the labels found on the repaired mesh back onto every input face.

Structural problems (NaN/inf coordinates, face indices out of range, no faces, non-triangles)
are caught earlier, by :mod:`toothseg.io`. Here (documented in the README's "Bad input"):

* errors (:class:`~toothseg.errors.InputError`): fewer than :data:`MIN_FACES` usable faces, zero
  total area, a largest extent below :data:`METRES_BELOW` (metres: the user scales by 1000, so that
  the canonical frame stays a rigid transform of the input) or outside :data:`EXTENT_MM`;
* repairs: zero-area faces and duplicate faces (same three vertices, either winding) are left out
  of the mesh the stages see — a duplicate takes the label of its first copy, a zero-area face the
  label of the nearest kept face; vertices without faces are left out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .errors import InputError
from .mesh import Mesh

__all__ = ["MIN_FACES", "METRES_BELOW", "EXTENT_MM", "CheckedScan", "check_scan"]

MIN_FACES = 1000
"""Fewest usable faces of a jaw scan (the scans of the paper have 100k or more)."""
METRES_BELOW = 1.0
"""A scan whose largest extent is below this is in metres (a jaw spans 40–100 mm)."""
EXTENT_MM = (15.0, 400.0)
"""Largest extent, in millimetres, that a jaw scan (intraoral or a cast with its base) can have."""


@dataclass(frozen=True)
class CheckedScan:
    """The mesh the stages see and how its faces map back to the input's.

    ``source`` (F_input,) is the index of the checked face whose label each input face takes;
    ``repairs`` lists what was done, one phrase each (empty when the input was used as is).
    """

    mesh: Mesh
    source: np.ndarray
    repairs: tuple[str, ...]

    def to_input(self, values: np.ndarray) -> np.ndarray:
        """Per-face values on the checked mesh (first axis) → per input face, in input order."""
        return np.asarray(values)[self.source]


def check_scan(mesh: Mesh) -> CheckedScan:
    """Check ``mesh`` as a jaw scan; raise :class:`InputError` (one line) or return it repaired."""
    f = mesh.faces
    if not np.isfinite(mesh.vertices).all():
        raise InputError("vertices with NaN or infinite coordinates")
    if mesh.n_faces < MIN_FACES:
        raise InputError(f"only {mesh.n_faces} faces; a jaw scan has at least {MIN_FACES}")
    if not mesh.area > 0:
        raise InputError("every face has zero area")
    s = np.sort(f, axis=1)
    degenerate = (s[:, 0] == s[:, 1]) | (s[:, 1] == s[:, 2]) | (mesh.face_areas <= 1e-12 * mesh.area / len(f))
    _, first, inv = np.unique(s, axis=0, return_index=True, return_inverse=True)
    copy_of = first[inv.reshape(-1)]  # each face's first face with the same three vertices
    keep = ~degenerate & (copy_of == np.arange(len(f)))
    if keep.sum() < MIN_FACES:
        raise InputError(f"only {int(keep.sum())} faces with non-zero area; a jaw scan has at least {MIN_FACES}")
    repairs = []
    n_zero, n_dup = int(degenerate.sum()), int((~degenerate & ~keep).sum())
    if n_zero:
        repairs.append(f"{n_zero} zero-area faces labelled like their nearest neighbour")
    if n_dup:
        repairs.append(f"{n_dup} duplicate faces labelled like their first copy")
    if np.bincount(f.reshape(-1), minlength=mesh.n_vertices).min() == 0:
        repairs.append(f"{mesh.n_vertices - len(np.unique(f))} vertices without faces ignored")
    clean, kept = mesh.submesh(keep) if repairs else (mesh, np.arange(len(f)))
    extent = float(np.ptp(clean.vertices, axis=0).max())
    if extent < METRES_BELOW:
        raise InputError(f"spans only {extent:.3g} units: looks like metres; scale it by 1000 to millimetres")
    lo, hi = EXTENT_MM
    if not lo <= extent <= hi:
        raise InputError(f"spans {extent:.3g} mm; a jaw scan in millimetres spans {lo:g}-{hi:g} mm")
    rank = np.full(len(f), -1, dtype=np.int64)
    rank[kept] = np.arange(len(kept))
    source = rank[copy_of]
    lost = np.flatnonzero(degenerate)
    if len(lost):
        source[lost] = cKDTree(mesh.face_centroids[kept]).query(mesh.face_centroids[lost])[1]
    return CheckedScan(clean, source, tuple(repairs))
