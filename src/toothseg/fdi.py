"""FDI tooth numbering: the one place that knows it.

Labels are FDI numbers: 0 = gingiva, 11–18 upper right, 21–28 upper left, 31–38 lower left,
41–48 lower right; the unit digit is the tooth type, 1 = central incisor … 8 = third molar.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

__all__ = [
    "GINGIVA", "Jaw", "JAWS", "left_sign", "TOOTH_NAMES", "jaw_labels", "all_labels", "is_valid", "jaw_of",
    "quadrant", "tooth_type", "is_left", "mirror", "fdi_from", "palette", "colors",
]

Jaw = Literal["upper", "lower"]
JAWS: tuple[Jaw, Jaw] = ("upper", "lower")
GINGIVA = 0
TOOTH_NAMES = {
    1: "central incisor", 2: "lateral incisor", 3: "canine", 4: "first premolar",
    5: "second premolar", 6: "first molar", 7: "second molar", 8: "third molar",
}
_QUADRANTS: dict[str, tuple[int, int]] = {"upper": (1, 2), "lower": (4, 3)}  # (right, left)


def left_sign(jaw: Jaw) -> int:
    """Sign of canonical ``x`` on the patient's left: +1 for an upper jaw, −1 for a lower jaw.

    The canonical frame (z occlusal, y anterior, right-handed) is reached by a rotation, never a
    reflection; superior × anterior = patient's left, so x points to the patient's left when z
    (occlusal) is inferior, i.e. on an upper jaw, and to the patient's right on a lower jaw.
    """
    return 1 if jaw == "upper" else -1


def jaw_labels(jaw: Jaw) -> list[int]:
    """The 16 FDI numbers of one jaw, right quadrant first (e.g. 11..18, 21..28)."""
    right, left = _QUADRANTS[jaw]
    return [10 * right + t for t in range(1, 9)] + [10 * left + t for t in range(1, 9)]


def all_labels() -> list[int]:
    """Gingiva and all 32 FDI numbers, ascending."""
    return [GINGIVA] + sorted(jaw_labels("upper") + jaw_labels("lower"))


_VALID = np.zeros(256, dtype=bool)
_VALID[all_labels()] = True


def is_valid(labels: np.ndarray) -> np.ndarray:
    """Element-wise: is each label 0 or a permanent-tooth FDI number?"""
    a = np.asarray(labels)
    out = np.zeros(a.shape, dtype=bool)
    ok = (a >= 0) & (a < 256)
    out[ok] = _VALID[a[ok].astype(np.int64)]
    return out


def quadrant(labels: np.ndarray) -> np.ndarray:
    """Tens digit (1–4; 0 for gingiva)."""
    return np.asarray(labels) // 10


def tooth_type(labels: np.ndarray) -> np.ndarray:
    """Unit digit, 1–8 (0 for gingiva)."""
    return np.asarray(labels) % 10


def is_left(labels: np.ndarray) -> np.ndarray:
    """True for teeth on the patient's left (quadrants 2 and 3)."""
    q = quadrant(labels)
    return (q == 2) | (q == 3)


def jaw_of(labels: np.ndarray) -> Jaw | None:
    """The jaw that the tooth labels in ``labels`` belong to, or None if there are none or both occur."""
    q = set(np.unique(quadrant(labels)).tolist()) - {0}
    if q and q <= {1, 2}:
        return "upper"
    if q and q <= {3, 4}:
        return "lower"
    return None


def mirror(labels: np.ndarray) -> np.ndarray:
    """Swap left and right (11↔21, 31↔41, …); gingiva stays 0. Used for mirrored-arch augmentation."""
    a = np.asarray(labels)
    swap = np.array([0, 2, 1, 4, 3])
    q = a // 10
    return np.where(a > 0, swap[np.clip(q, 0, 4)] * 10 + a % 10, a).astype(a.dtype)


def fdi_from(jaw: Jaw, left: np.ndarray, ttype: np.ndarray) -> np.ndarray:
    """FDI numbers from side and tooth type (1–8); type 0 means gingiva."""
    right_q, left_q = _QUADRANTS[jaw]
    q = np.where(np.asarray(left, dtype=bool), left_q, right_q)
    t = np.asarray(ttype)
    return np.where(t > 0, q * 10 + t, 0).astype(np.int64)


def _build_palette() -> np.ndarray:
    """(256, 3) uint8: one fixed colour per FDI number; gingiva pink, unknown grey.

    Each tooth type has its own hue and each quadrant its own lightness (jaws differ in
    saturation), so all 32 teeth differ and the same tooth type is recognisable across jaws.
    """
    import colorsys

    pal = np.full((256, 3), 128, dtype=np.uint8)
    pal[GINGIVA] = (230, 160, 160)
    hues = [0.58, 0.12, 0.33, 0.80, 0.02, 0.47, 0.70, 0.20]  # tooth types 1..8
    light = {1: 0.42, 2: 0.64, 3: 0.50, 4: 0.72}
    for q in range(1, 5):
        for t in range(1, 9):
            r, g, b = colorsys.hls_to_rgb(hues[t - 1], light[q], 0.75 if q <= 2 else 0.6)
            pal[10 * q + t] = (round(r * 255), round(g * 255), round(b * 255))
    pal.setflags(write=False)
    return pal


palette = _build_palette()


def colors(labels: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 RGB colour of each label."""
    return palette[np.clip(np.asarray(labels, dtype=np.int64), 0, 255)]
