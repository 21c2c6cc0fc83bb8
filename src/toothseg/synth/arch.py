"""The arch curve: the line through the crown centres, seen from the occlusal side.

The curve is built from its curvature as a function of arc length ``s`` (``s = 0`` between the
central incisors, ``s > 0`` toward the patient's left, i.e. +x): a tighter anterior segment
(incisors and canines) and an almost straight posterior one (premolars and molars), each turning
by a random angle. Integrating gives a smooth, convex U whose molar-to-molar width lands in the
anatomical range (about 45–55 mm upper, 40–50 mm lower at the first molars).

Arch coordinates of a point are ``(s, v)``: ``s`` the arc length of its nearest curve point, ``v``
its signed distance, positive on the buccal (outer) side.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["ArchCurve", "make_curve"]

_STEP = 0.05  # mm between the dense samples of the curve


@dataclass(frozen=True)
class ArchCurve:
    """A symmetric-parameter plane curve sampled densely; ``s`` runs from ``-s_max`` to ``s_max``."""

    s: np.ndarray  # (K,) arc length
    points: np.ndarray  # (K, 2)
    angle: np.ndarray  # (K,) tangent = (cos a, -sin a); outward normal = (sin a, cos a)
    curvature: np.ndarray  # (K,) 1/mm, positive = turning toward the inside (lingual)

    @property
    def s_max(self) -> float:
        return float(self.s[-1])

    def frame(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Point, unit tangent (toward +s) and outward unit normal at arc lengths ``s``."""
        s = np.asarray(s, dtype=np.float64)
        p = np.stack([np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])], -1)
        a = np.interp(s, self.s, self.angle)
        t = np.stack([np.cos(a), -np.sin(a)], -1)
        n = np.stack([np.sin(a), np.cos(a)], -1)
        return p, t, n

    def offset(self, s: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(N, 2) points at arch coordinates ``(s, v)``."""
        p, _, n = self.frame(s)
        return p + np.asarray(v, dtype=np.float64)[..., None] * n

    @cached_property
    def _tree(self) -> cKDTree:
        return cKDTree(self.points)

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arch coordinates ``(s, v)`` of points ``xy`` (N, 2): nearest sample, refined along its tangent.

        Beyond the curve's ends ``s`` is extrapolated along the end tangent.
        """
        xy = np.asarray(xy, dtype=np.float64)
        _, k = self._tree.query(xy)
        d = xy - self.points[k]
        a = self.angle[k]
        ds = d[:, 0] * np.cos(a) - d[:, 1] * np.sin(a)
        v = d[:, 0] * np.sin(a) + d[:, 1] * np.cos(a)
        return self.s[k] + ds, v


def make_curve(s_max: float, s_anterior: float, rng: np.random.Generator, jaw: str) -> ArchCurve:
    """A random arch curve reaching ``s_max`` on each side.

    ``s_anterior`` is the arc length from the midline to the distal side of the canine, where the
    tight anterior curvature hands over to the flat posterior one.
    """
    turn_ant = np.radians(rng.uniform(60.0, 72.0) if jaw == "upper" else rng.uniform(58.0, 70.0))
    turn_post = np.radians(rng.uniform(8.0, 18.0))
    asym = rng.uniform(-0.03, 0.03)  # left/right difference in curvature
    s = np.arange(0.0, s_max + _STEP, _STEP)
    w = 1.0 / (1.0 + np.exp((s - s_anterior) / 2.0))  # 1 anteriorly, 0 posteriorly
    k_ant = turn_ant / s_anterior
    k_post = turn_post / max(s_max - s_anterior, 1.0)
    kappa = k_post + (k_ant - k_post) * w

    def half(scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = kappa * scale
        ang = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * _STEP)])
        tx, ty = np.cos(ang), -np.sin(ang)
        x = np.concatenate([[0.0], np.cumsum(0.5 * (tx[1:] + tx[:-1]) * _STEP)])
        y = np.concatenate([[0.0], np.cumsum(0.5 * (ty[1:] + ty[:-1]) * _STEP)])
        return np.stack([x, y], -1), ang, k

    pl, al, kl = half(1.0 + asym)  # left side, s > 0
    pr, ar, kr = half(1.0 - asym)  # right side, mirrored
    pr = pr * np.array([-1.0, 1.0])
    return ArchCurve(
        s=np.concatenate([-s[:0:-1], s]),
        points=np.concatenate([pr[:0:-1], pl]),
        angle=np.concatenate([-ar[:0:-1], al]),
        curvature=np.concatenate([kr[:0:-1], kl]),
    )
