"""What each network predicts: the classification tasks of the hierarchy (Sec. 4.3.1) and of the
one-level Table 3 variants, as maps from FDI face labels to class indices.

- ``teeth``: TGCNN, 2 classes, 0 = gingiva, 1 = tooth; every face.
- ``type``: TTCNN, 8 classes, tooth type 1–8 → 0–7, left and right merged; tooth faces only.
- ``fdi17``: one-level 17 classes (Guo et al., WLF), 0 = gingiva, 1–8 = tooth types on the
  canonical ``-x`` side, 9–16 = on the ``+x`` side. The canonical frame is a rotation, so ``+x``
  is the patient's left on an upper jaw and the right on a lower one (:func:`toothseg.orient.left_sign`):
  the ``+x`` quadrants are 2 and 4, and the classes are jaw-agnostic, as the COORD block is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..fdi import Jaw, fdi_from, quadrant, tooth_type
from ..orient import left_sign

__all__ = ["Task", "TASKS"]


@dataclass(frozen=True)
class Task:
    """One classification problem over faces."""

    name: str
    n_classes: int
    teeth_only: bool

    def mask(self, labels: np.ndarray) -> np.ndarray:
        """(F,) bool: faces that take part (all, or tooth faces for ``type``)."""
        lab = np.asarray(labels)
        return lab > 0 if self.teeth_only else np.ones(lab.shape, dtype=bool)

    def targets(self, labels: np.ndarray) -> np.ndarray:
        """(F,) int64 class of each face (meaningless outside :meth:`mask`)."""
        lab = np.asarray(labels, dtype=np.int64)
        t = tooth_type(lab)
        if self.name == "teeth":
            return (lab > 0).astype(np.int64)
        if self.name == "type":
            return np.clip(t - 1, 0, 7)
        plus_x = quadrant(lab) % 2 == 0
        return np.where(lab > 0, t + 8 * plus_x, 0).astype(np.int64)

    def to_fdi(self, classes: np.ndarray, jaw: Jaw) -> np.ndarray:
        """FDI labels of ``fdi17`` classes on a jaw (the other tasks do not determine FDI numbers)."""
        if self.name != "fdi17":
            raise ValueError(f"task {self.name!r} does not give FDI numbers")
        c = np.asarray(classes, dtype=np.int64)
        return fdi_from(jaw, (c > 8) == (left_sign(jaw) > 0), np.where(c > 8, c - 8, c))


TASKS: dict[str, Task] = {
    t.name: t for t in (Task("teeth", 2, False), Task("type", 8, True), Task("fdi17", 17, False))
}
