"""The arch surface as one height field: the highest of the gingiva and every crown.

Taking the maximum makes every tooth–gingiva and tooth–tooth junction a concave crease. The label
of a point is the tooth whose crown is highest there when it rises above the gingiva, else 0.
"""

from __future__ import annotations

import numpy as np

from .gingiva import Gingiva
from .teeth import Tooth, crown_height

__all__ = ["evaluate"]


def evaluate(xy: np.ndarray, s: np.ndarray, v: np.ndarray, gum: Gingiva, teeth: list[Tooth]) -> tuple[np.ndarray, np.ndarray]:
    """z and FDI label (0 = gingiva) at points ``xy`` with arch coordinates ``(s, v)``."""
    g = gum.height(s, v)
    best = np.full(len(xy), -np.inf)
    label = np.zeros(len(xy), dtype=np.int64)
    for tooth in teeth:
        near = np.flatnonzero(np.sum((xy - tooth.centre) ** 2, axis=1) < tooth.radius**2)
        zt = crown_height(tooth, xy[near])
        win = zt > best[near]
        best[near[win]] = zt[win]
        label[near[win]] = tooth.fdi
    return np.maximum(g, best), np.where(best > g, label, 0)
