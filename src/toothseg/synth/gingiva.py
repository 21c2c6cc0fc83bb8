"""The gingiva: a height field in arch coordinates ``(s, v)``, and the scan's border.

Along the arch the gingival margin follows the teeth (``margin(s)``, lowered 1 mm over a missing
tooth's edentulous ridge) and rises into an interdental papilla between neighbouring teeth, so the
margin is scalloped as on a real jaw. Across the arch it falls away on both sides of the teeth:
buccally into the vestibule, lingually into the palate vault (upper, saturating to a flat vault
floor more than ~15 mm from the tooth line so the height is smooth across the midline) or the
floor of the mouth (lower, cut open for the tongue). Root eminences make low buccal ridges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..fdi import Jaw
from .teeth import ToothPlan

__all__ = ["Gingiva", "make_gingiva"]

_BUCCAL = (6.0, 9.0)  # (drop mm, over mm) from the margin to the scan border
_LINGUAL_LOWER = (7.0, 8.0)
_PALATE_RUN = 11.0  # mm over which the palate falls to its vault floor
_BORDER_OUT = 7.0  # scan border beyond the buccal half-width, mm
_BORDER_IN = 6.5  # lower: tongue-side border beyond the lingual half-width
_SEAM_IN = 2.5  # upper: where the band meets the palate patch, beyond the lingual half-width


def _smooth(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass(frozen=True)
class Gingiva:
    jaw: Jaw
    knots: np.ndarray  # (K,) s of the tooth slots, ascending
    margin: np.ndarray  # (K,) z of the margin there
    depth: np.ndarray  # (K,) buccolingual width there
    papillae: np.ndarray  # (P, 3) s, height, sigma of each interdental papilla
    roots: np.ndarray  # (R, 3) s, height, sigma of each buccal root eminence
    palate_depth: float
    wobble: np.ndarray  # (2, 3, 3) outer/inner border: amplitude, wavelength, phase
    s_end: float  # the scan ends at |s| = s_end

    def depth_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.knots, self.depth)

    def _wobble(self, s: np.ndarray, which: int) -> np.ndarray:
        amp, lam, ph = self.wobble[which].T
        return (amp * np.sin(2 * np.pi * s[..., None] / lam + ph)).sum(-1)

    def v_out(self, s: np.ndarray) -> np.ndarray:
        """Buccal border of the scan."""
        return 0.5 * self.depth_at(s) + _BORDER_OUT + self._wobble(s, 0)

    def v_in(self, s: np.ndarray) -> np.ndarray:
        """Lingual edge of the band: the tongue-side border (lower) or the seam with the palate (upper)."""
        if self.jaw == "upper":
            return -(0.5 * self.depth_at(s) + _SEAM_IN)
        return -(0.5 * self.depth_at(s) + _BORDER_IN) + self._wobble(s, 1)

    def height(self, s: np.ndarray, v: np.ndarray) -> np.ndarray:
        """z of the gingiva at arch coordinates ``(s, v)``."""
        dep = self.depth_at(s)
        z = np.interp(s, self.knots, self.margin)
        ps, ph, pw = self.papillae.T
        pap = (ph * np.exp(-(((s[:, None] - ps) / pw) ** 2))).sum(1) if len(ps) else 0.0
        z = z + pap * np.exp(-((v / (0.55 * dep)) ** 6))  # across the tooth row, not beyond
        rs, rh, rw = self.roots.T
        root = (rh * np.exp(-(((s[:, None] - rs) / rw) ** 2))).sum(1) if len(rs) else 0.0
        out = (v - 0.42 * dep) / _BUCCAL[1]
        z = z + root * np.exp(-(((out - 0.35) / 0.3) ** 2)) - _BUCCAL[0] * _smooth(out)
        inn = (-v - 0.42 * dep)
        if self.jaw == "upper":  # toward the vault floor the margin's course along the arch fades out
            vault = _smooth(inn / _PALATE_RUN)
            return z + vault * (self.margin.mean() - z) - self.palate_depth * vault
        return z - _LINGUAL_LOWER[0] * _smooth(inn / _LINGUAL_LOWER[1])


def make_gingiva(jaw: Jaw, plans: list[ToothPlan], rng: np.random.Generator) -> Gingiva:
    """The gingiva around the planned teeth (missing ones leave an edentulous ridge)."""
    plans = sorted(plans, key=lambda p: p.s)
    knots = np.array([p.s for p in plans])
    margin = np.array([p.margin - (0.0 if p.present else 1.0) for p in plans])
    depth = np.array([p.depth for p in plans])
    pap = []
    for p, q in zip(plans[:-1], plans[1:]):
        if p.present and q.present:
            kind = min(p.fdi % 10, q.fdi % 10)
            h = 2.8 if kind == 1 else 2.5 if kind <= 3 else 2.0 if kind <= 5 else 1.6
            edge = 0.5 * ((p.s + 0.5 * p.width) + (q.s - 0.5 * q.width))
            pap.append((edge, h, 0.16 * 0.5 * (p.width + q.width)))
    roots = [(p.s, 0.9 if p.fdi % 10 == 3 else 0.5, 0.25 * p.width) for p in plans if p.present]
    wobble = np.stack([rng.uniform(0.15, 0.35, (2, 3)), rng.uniform(12.0, 40.0, (2, 3)),
                       rng.uniform(0.0, 2 * np.pi, (2, 3))], axis=-1)
    ends = max(abs(p.s) + 0.5 * p.width for p in plans)
    return Gingiva(jaw, knots, margin, depth, np.array(pap).reshape(-1, 3), np.array(roots).reshape(-1, 3),
                   float(rng.uniform(8.0, 11.0)), wobble, ends + float(rng.uniform(2.5, 4.0)))
