"""Teeth: sizes per FDI type, their layout along the arch, and each crown's height function.

A crown is a height field over its footprint, a superellipse in the tooth's own frame
(``a`` mesiodistal, +1 = distal edge; ``b`` buccolingual, +1 = buccal edge). Its side is a steep
wall ``1 - rho**8`` that dips 3 mm below the gingival margin at the footprint's edge, so the crown
meets the gingiva (and its neighbours) in a concave crease, as on a real scan. The occlusal
surface carries the type's morphology: an incisal edge (incisors), one pointed cusp (canine),
two cusps and a central groove (premolars), four or five cusps with a central, buccal and lingual
groove (molars).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..fdi import Jaw, fdi_from
from .arch import ArchCurve

__all__ = ["SIZES", "Tooth", "ToothPlan", "plan_teeth", "place_teeth", "crown_height", "DROP"]

# (mesiodistal width, buccolingual width, crown height) in mm for tooth types 1..8
SIZES: dict[str, dict[int, tuple[float, float, float]]] = {
    "upper": {1: (8.5, 7.0, 10.5), 2: (6.5, 6.0, 9.0), 3: (7.5, 8.0, 10.0), 4: (7.0, 9.0, 8.5),
              5: (6.5, 9.0, 7.5), 6: (10.0, 11.0, 7.5), 7: (9.0, 11.0, 7.0), 8: (8.5, 10.5, 7.0)},
    "lower": {1: (5.4, 6.0, 9.0), 2: (5.9, 6.5, 9.5), 3: (6.9, 7.5, 11.0), 4: (7.0, 7.5, 8.5),
              5: (7.0, 8.0, 8.0), 6: (11.0, 10.5, 7.5), 7: (10.5, 10.0, 7.0), 8: (10.0, 9.5, 7.0)},
}
# height of each type's tip relative to the occlusal plane (curve of Spee on the lower jaw)
_TIP = {
    "upper": {1: 0.0, 2: -0.6, 3: 0.2, 4: -0.2, 5: -0.3, 6: -0.4, 7: -0.8, 8: -1.2},
    "lower": {1: 0.0, 2: 0.0, 3: 0.4, 4: -0.6, 5: -1.0, 6: -1.1, 7: -0.7, 8: -0.3},
}
DROP = 3.0  # mm the crown wall reaches below the gingival margin at the footprint's edge
_WALL_EXP = 8.0
_FOOTPRINT_EXP = {1: 2.4, 2: 2.3, 3: 2.2, 4: 2.3, 5: 2.4, 6: 2.8, 7: 2.8, 8: 2.6}

# cusps (a, b, height mm, sigma_a, sigma_b) and the fossa depth they rise from, per jaw and type
_Cusp = tuple[float, float, float, float, float]
_CUSPS: dict[str, dict[int, tuple[float, list[_Cusp]]]] = {
    "upper": {
        4: (2.4, [(0.0, 0.42, 2.4, 0.50, 0.36), (0.0, -0.45, 1.8, 0.45, 0.33)]),
        5: (2.2, [(0.0, 0.42, 2.2, 0.50, 0.36), (0.0, -0.45, 2.0, 0.45, 0.33)]),
        6: (2.6, [(-0.45, 0.45, 2.5, 0.34, 0.32), (0.45, 0.45, 2.3, 0.32, 0.32),
                  (-0.32, -0.42, 2.7, 0.40, 0.36), (0.52, -0.50, 1.7, 0.28, 0.28)]),
        7: (2.4, [(-0.45, 0.45, 2.4, 0.34, 0.32), (0.42, 0.45, 2.1, 0.32, 0.32),
                  (-0.30, -0.42, 2.5, 0.42, 0.36), (0.55, -0.50, 1.1, 0.26, 0.26)]),
        8: (2.0, [(-0.40, 0.42, 2.0, 0.38, 0.34), (0.40, 0.42, 1.6, 0.34, 0.32),
                  (0.0, -0.42, 2.0, 0.50, 0.38)]),
    },
    "lower": {
        4: (2.4, [(-0.05, 0.35, 2.4, 0.50, 0.42), (0.0, -0.50, 0.9, 0.35, 0.30)]),
        5: (2.2, [(0.0, 0.38, 2.2, 0.50, 0.40), (0.0, -0.48, 1.6, 0.45, 0.33)]),
        6: (2.6, [(-0.55, 0.45, 2.4, 0.28, 0.32), (0.0, 0.50, 2.3, 0.28, 0.32), (0.62, 0.35, 1.8, 0.24, 0.28),
                  (-0.42, -0.45, 2.6, 0.34, 0.32), (0.42, -0.45, 2.4, 0.34, 0.32)]),
        7: (2.4, [(-0.45, 0.45, 2.3, 0.34, 0.32), (0.45, 0.45, 2.1, 0.34, 0.32),
                  (-0.45, -0.45, 2.5, 0.34, 0.32), (0.45, -0.45, 2.3, 0.34, 0.32)]),
        8: (2.0, [(-0.42, 0.42, 1.9, 0.36, 0.34), (0.42, 0.42, 1.7, 0.36, 0.34),
                  (-0.42, -0.42, 2.0, 0.36, 0.34), (0.42, -0.42, 1.8, 0.36, 0.34)]),
    },
}
# grooves: polylines (a0, b0, a1, b1) with depth and half-width (normalised units)
_Groove = tuple[float, float, float, float, float, float]
_CENTRAL = (-0.62, -0.04, 0.62, -0.04, 0.6, 0.09)
_GROOVES: dict[str, dict[int, list[_Groove]]] = {
    "upper": {4: [_CENTRAL], 5: [_CENTRAL],
              6: [(-0.65, 0.0, 0.65, 0.0, 0.7, 0.08), (0.0, 0.0, 0.0, 0.85, 0.5, 0.07), (0.15, 0.0, 0.3, -0.85, 0.5, 0.07)],
              7: [(-0.65, 0.0, 0.65, 0.0, 0.7, 0.08), (0.0, 0.0, 0.0, 0.85, 0.5, 0.07), (0.2, 0.0, 0.35, -0.85, 0.4, 0.07)],
              8: [(-0.6, 0.05, 0.6, 0.05, 0.6, 0.09)]},
    "lower": {4: [_CENTRAL], 5: [_CENTRAL],
              6: [(-0.7, 0.0, 0.7, 0.0, 0.7, 0.08), (-0.28, 0.0, -0.28, 0.85, 0.5, 0.07),
                  (0.33, 0.0, 0.38, 0.85, 0.45, 0.07), (0.0, 0.0, 0.0, -0.85, 0.5, 0.07)],
              7: [(-0.65, 0.0, 0.65, 0.0, 0.7, 0.08), (0.0, 0.0, 0.0, 0.85, 0.5, 0.07), (0.0, 0.0, 0.0, -0.85, 0.5, 0.07)],
              8: [(-0.6, 0.0, 0.6, 0.0, 0.6, 0.09), (0.0, -0.8, 0.0, 0.8, 0.4, 0.08)]},
}


@dataclass(frozen=True)
class ToothPlan:
    """A tooth slot before the curve is known: where along the arch and how big."""

    fdi: int
    s: float  # arc length of the centre (negative = patient's right)
    width: float  # mesiodistal, mm
    depth: float  # buccolingual, mm
    height: float  # clinical crown height, mm
    tip: float  # z of the crown's highest point
    margin: float  # z of the gingival margin on its buccal side (a partly erupted crown sits lower)
    rotation: float  # radians about z
    shift: float  # buccal displacement of the centre, mm
    present: bool


@dataclass(frozen=True)
class Tooth:
    """A placed tooth: centre and frame in the occlusal plane."""

    fdi: int
    jaw: Jaw
    centre: np.ndarray  # (2,)
    distal: np.ndarray  # (2,) unit, toward the distal neighbour
    buccal: np.ndarray  # (2,) unit, outward
    width: float
    depth: float
    height: float
    tip: float
    attachment: bool = False

    @property
    def kind(self) -> int:
        return self.fdi % 10

    @property
    def margin(self) -> float:
        """z of the gingival margin on the buccal side."""
        return self.tip - self.height

    @property
    def radius(self) -> float:
        """Radius of a disc in the occlusal plane that holds the footprint (and an attachment)."""
        return 0.5 * float(np.hypot(self.width, self.depth)) * 1.05 + 1.5


def plan_teeth(
    jaw: Jaw,
    rng: np.random.Generator,
    missing: frozenset[int],
    third_molars: bool,
    crowding: float,
    contact: float,
    eruption: float,
) -> list[ToothPlan]:
    """All tooth slots of one jaw (types 1–7, and 8 when ``third_molars``), right side first.

    Every random draw happens whatever the options, so one seed gives the same arch with or
    without missing teeth or third molars.
    """
    n = 8
    scale = float(np.clip(rng.normal(1.0, 0.035), 0.93, 1.07))
    per_type = rng.normal(1.0, 0.02, size=n)
    per_tooth = rng.normal(1.0, 0.01, size=(2, n))
    tip_jitter = rng.normal(0.0, 0.2, size=(2, n))
    height_jitter = rng.normal(1.0, 0.05, size=(2, n))
    gaps = rng.uniform(0.0, 0.2, size=(2, n))
    crowd_overlap = rng.uniform(0.2, 1.0, size=(2, n))
    rot = rng.normal(0.0, 1.0, size=(2, n))
    shift = rng.normal(0.0, 1.0, size=(2, n))
    extrude = rng.normal(0.0, 1.0, size=(2, n))

    types = list(range(1, 9 if third_molars else 8))
    plans: list[ToothPlan] = []
    for side, left in ((0, False), (1, True)):
        pos = 0.0
        for i, t in enumerate(types):
            w, d, h = SIZES[jaw][t]
            k = scale * per_type[i] * per_tooth[side, i]
            w, d, h = w * k, d * k, h * height_jitter[side, i]
            anterior = t <= 3
            # gap before this tooth (between the centrals for t = 1: half of it on each side)
            w_prev = w if t == 1 else SIZES[jaw][t - 1][0] * scale
            g = gaps[side, i] - contact * 0.16 * 0.5 * (w + w_prev)
            g -= crowding * crowd_overlap[side, i] * (1.0 if anterior else 0.3)
            pos += (0.5 * g if t == 1 else g) + 0.5 * w
            r = np.radians(np.clip(crowding * 14.0 * (1.0 if t <= 5 else 0.5) * rot[side, i], -35.0, 35.0))
            sh = crowding * (0.9 if anterior else 0.4) * shift[side, i]
            tip = _TIP[jaw][t] + tip_jitter[side, i] + crowding * 0.5 * extrude[side, i]
            margin = tip - h
            if t == 8:
                tip -= (1.0 - eruption) * h
            fdi = int(fdi_from(jaw, np.array(left), np.array(t)))
            plans.append(ToothPlan(fdi, pos if left else -pos, w, d, h, tip, margin, r, sh, fdi not in missing))
            pos += 0.5 * w
    return plans


def place_teeth(plans: list[ToothPlan], curve: ArchCurve, jaw: Jaw, attach: frozenset[int]) -> list[Tooth]:
    """Put the present teeth on the curve: centre, distal and buccal directions (rotated)."""
    out = []
    for p in plans:
        if not p.present:
            continue
        c, t, n = (x[0] for x in curve.frame(np.array([p.s])))
        distal = t if p.s > 0 else -t
        cr, sr = np.cos(p.rotation), np.sin(p.rotation)
        rot = np.array([[cr, -sr], [sr, cr]])
        out.append(Tooth(p.fdi, jaw, c + p.shift * n, rot @ distal, rot @ n, p.width, p.depth,
                         p.height, p.tip, p.fdi in attach))
    return out


def _segment_distance(a: np.ndarray, b: np.ndarray, g: _Groove) -> np.ndarray:
    a0, b0, a1, b1 = g[:4]
    da, db = a1 - a0, b1 - b0
    t = np.clip(((a - a0) * da + (b - b0) * db) / (da * da + db * db), 0.0, 1.0)
    return np.hypot(a - a0 - t * da, b - b0 - t * db)


def _occlusal(jaw: Jaw, kind: int, a: np.ndarray, b: np.ndarray, scale: float) -> np.ndarray:
    """Occlusal morphology in mm below the crown's top (<= about 0), per tooth type."""
    if kind <= 2:  # incisal edge slightly labial, sloping lingual surface with a shallow fossa
        wedge = np.where(b > 0.3, 0.4, 0.7) * (b - 0.3) ** 2
        return -scale * wedge - 1.5 * a**6 - 0.6 * np.exp(-((b + 0.3) / 0.3) ** 2 - (a / 0.6) ** 2)
    if kind == 3:  # one pointed cusp slightly mesial, cusp ridges falling to the corners
        return -4.0 * ((a + 0.05) ** 2 + 0.8 * (b - 0.12) ** 2) ** 0.6
    fossa, cusps = _CUSPS[jaw][kind]
    f = np.full(a.shape, -fossa)
    for ca, cb, ch, sa, sb in cusps:
        f += ch * np.exp(-(((a - ca) / sa) ** 2 + ((b - cb) / sb) ** 2))
    for g in _GROOVES[jaw][kind]:
        f -= g[4] * np.exp(-((_segment_distance(a, b, g) / g[5]) ** 2))
    return f


def crown_height(tooth: Tooth, xy: np.ndarray) -> np.ndarray:
    """z of the crown surface above each point ``xy`` (N, 2); ``-inf`` outside the footprint."""
    d = xy - tooth.centre
    a = (d @ tooth.distal) / (0.5 * tooth.width)
    b = (d @ tooth.buccal) / (0.5 * tooth.depth)
    p = _FOOTPRINT_EXP[tooth.kind]
    rho = (np.abs(a) ** p + np.abs(b) ** p) ** (1.0 / p)
    wall = 1.0 - rho**_WALL_EXP
    scale = tooth.height + DROP
    if tooth.kind <= 3:  # incisal edge and canine cusp shape the whole crown
        weight = np.clip(wall, 0.0, 1.0)
    else:  # cusps and grooves stay on the occlusal table, inside the marginal ridges
        x = np.clip((rho - 0.55) / 0.3, 0.0, 1.0)
        weight = 1.0 - x * x * (3.0 - 2.0 * x)
    z = tooth.tip - scale + scale * wall + _occlusal(tooth.jaw, tooth.kind, a, b, scale) * weight
    z = np.where(rho < 1.15, z, -np.inf)
    return np.maximum(z, _attachment(tooth, d)) if tooth.attachment else z


def _attachment(tooth: Tooth, d: np.ndarray) -> np.ndarray:
    """A bonded composite attachment: a 3 mm wide block standing 1.2 mm off the buccal surface,
    its top at 60 % of the crown height; ``-inf`` outside it."""
    u = d @ tooth.distal
    w = d @ tooth.buccal
    lo, hi = 0.5 * tooth.depth - 1.5, 0.5 * tooth.depth + 1.2
    q = (np.abs(u / 1.5) ** 6 + np.abs((w - 0.5 * (lo + hi)) / (0.5 * (hi - lo))) ** 6) ** (1 / 6)
    top = tooth.margin + 0.6 * tooth.height
    return np.where(q < 1.0, top - 0.6 * q**8, -np.inf)
