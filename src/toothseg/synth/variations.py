"""Variations applied on top of the ideal arch: attachments chosen, air bubbles, scan noise."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .teeth import ToothPlan

__all__ = ["choose_attachments", "add_bubbles", "add_noise"]


def choose_attachments(plans: list[ToothPlan], n: int, rng: np.random.Generator) -> frozenset[int]:
    """FDI numbers of ``n`` present teeth that carry a bonded attachment, canines to second molars
    first (as in aligner treatment), then incisors."""
    present = [p.fdi for p in plans if p.present]
    order = rng.permutation(len(present))
    ranked = sorted((present[i] for i in order), key=lambda f: not 3 <= f % 10 <= 7)
    return frozenset(ranked[:n])


def add_bubbles(xy: np.ndarray, z: np.ndarray, centres: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Raise a hemispherical bead (0.25–0.7 mm radius) of plaster or scanner artefact at each centre."""
    tree = cKDTree(xy)
    z = z.copy()
    for c, r in zip(centres, rng.uniform(0.25, 0.7, len(centres))):
        near = np.asarray(tree.query_ball_point(c, r), dtype=np.int64)
        d2 = np.sum((xy[near] - c) ** 2, axis=1)
        z[near] += np.sqrt(np.maximum(r * r - d2, 0.0))
    return z


def add_noise(z: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian scan noise of ``sigma`` mm along z (keeps the surface a height field)."""
    return z + rng.normal(0.0, sigma, len(z)) if sigma > 0 else z
