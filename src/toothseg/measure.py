"""Orthodontic measurements of a labelled jaw: what a clinician reads off a segmented scan.

Per tooth (:func:`measure_teeth`): the mesiodistal width (the caliper measure between its contact
points, parallel to the occlusal plane: the crown's extent along its own mesiodistal axis, taken as the
direction within :data:`CALIPER_TURN_DEG` of the arch's at the tooth along which that extent is least,
as a caliper closes on a tooth turned in the arch), the buccolingual width, the crown height, the crown's surface area, centroid and axis. Per jaw
(:func:`measure_arch`): the arch perimeter through the contact points from the mesial surface of one
first molar to the other's, the space the teeth between them need, the tooth-size–arch-length
discrepancy of the space analysis (negative = crowding), intercanine and intermolar widths and the
teeth absent. Between the two jaws of one patient (:func:`bolton`): the anterior (3–3) and overall
(6–6) tooth-size ratios of Bolton (1958) against his norms.

The occlusal plane is the one of the scan's canonical frame (:func:`toothseg.orient.canonical_frame`,
or the frame the segmentation used); the arch direction at a tooth runs from the previous to the next
tooth's centroid (:func:`toothseg.teeth.chain_tangents`). Lengths are millimetres, areas mm², points in
the input's own coordinates. Only labels are read: a ground truth, a prediction or a corrected file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fdi import Jaw, jaw_labels, jaw_of
from .mesh import Mesh
from .orient import Frame, canonical_frame
from .teeth import chain_tangents

__all__ = ["WIDTH_NORMS", "BOLTON_NORMS", "ARCH_CURVE", "ToothMeasurement", "ArchMeasurement", "Measurements",
           "chain_order", "measure_teeth", "measure_arch", "measure", "bolton", "bolton_by_patient", "natural_spline"]

#: mean mesiodistal crown width (mm) per jaw and tooth type 1–8 of the permanent dentition
#: (Ash & Nelson, *Wheeler's Dental Anatomy, Physiology and Occlusion*, 8th ed., 2003, the tables of
#: each tooth's measurements)
WIDTH_NORMS: dict[str, dict[int, float]] = {
    "upper": {1: 8.5, 2: 6.5, 3: 7.5, 4: 7.0, 5: 6.5, 6: 10.0, 7: 9.0, 8: 8.5},
    "lower": {1: 5.0, 2: 5.5, 3: 7.0, 4: 7.0, 5: 7.0, 6: 11.0, 7: 10.5, 8: 10.0},
}
#: Bolton (1958) ratios, per cent: mean and standard deviation of 55 cases of excellent occlusion
BOLTON_NORMS: dict[str, tuple[float, float]] = {"anterior": (77.2, 1.65), "overall": (91.3, 1.91)}
#: the teeth of each ratio, by type (both sides of each jaw)
_BOLTON_TYPES = {"anterior": (1, 2, 3), "overall": (1, 2, 3, 4, 5, 6)}
#: degrees a crown's mesiodistal axis may turn from the arch's direction at it (:func:`_caliper_axes`)
CALIPER_TURN_DEG = 20.0
#: a contact point is the mean of the crown's points within this (mm) of its extreme along the arch
CONTACT_BAND_MM = 0.3
#: how the arch perimeter is measured
ARCH_CURVE = ("natural cubic spline (chord-length parameter) in the occlusal plane through the contact points "
              "between neighbours (the middle of the two facing contacts; mid-space across a space), and on to "
              "the mesial contact of each first molar")


def chain_order(fdi: list[int] | np.ndarray) -> list[int]:
    """FDI numbers of one jaw in the order of the arch, the patient's right distal end first."""
    return sorted((int(t) for t in fdi), key=lambda t: -(t % 10) if t // 10 in (1, 4) else t % 10)


def _mesial_first(t: int) -> bool:
    """Whether the chain runs mesially at tooth ``t`` (the patient's right side, toward the midline)."""
    return t // 10 in (1, 4)


@dataclass
class ToothMeasurement:
    """One crown: widths and height (mm) in the occlusal frame, surface area (mm²), and in the input's
    coordinates its area-weighted centroid, its axis (the unit mean outward normal of its surface,
    pointing occlusally), its mesial and distal contact points (where the line along the arch through
    its centroid leaves the crown: its points within :data:`CONTACT_BAND_MM` of its extremes along that
    line, averaged) and its cusp tip (the crown's highest point;
    on a molar, that of its mesiobuccal quarter: the mesiobuccal cusp)."""

    fdi: int
    mesiodistal_mm: float
    buccolingual_mm: float
    crown_height_mm: float
    crown_area_mm2: float
    centroid: np.ndarray
    axis: np.ndarray
    mesial_contact: np.ndarray
    distal_contact: np.ndarray
    cusp_tip: np.ndarray

    def to_json(self) -> dict:
        """The JSON form (lengths rounded to 0.01 mm, the axis to 0.001, points as lists)."""
        out: dict = {k: round(float(getattr(self, k)), 2)
                     for k in ("mesiodistal_mm", "buccolingual_mm", "crown_height_mm", "crown_area_mm2")}
        out |= {k: np.round(getattr(self, k), 2).tolist()
                for k in ("centroid", "mesial_contact", "distal_contact", "cusp_tip")}
        return out | {"axis": np.round(self.axis, 3).tolist()}


@dataclass
class ArchMeasurement:
    """One jaw's figures (mm; None where the teeth they need are absent): ``perimeter_mm`` (the space
    available, :data:`ARCH_CURVE`), ``space_required_mm`` (the mesiodistal widths of the teeth between
    the first molars summed), ``discrepancy_mm`` (available − required: negative = crowding, positive =
    spacing), ``tooth_width_sum_mm`` (every crown's width summed), ``intercanine_mm`` (between the canine
    cusp tips), ``intermolar_mm`` (between the first molars' mesiobuccal cusp tips), ``present`` and
    ``missing`` (the jaw's FDI numbers 1–7 not in the scan; third molars are not counted missing)."""

    jaw: Jaw
    present: list[int]
    missing: list[int]
    tooth_width_sum_mm: float
    perimeter_mm: float | None
    space_required_mm: float | None
    discrepancy_mm: float | None
    intercanine_mm: float | None
    intermolar_mm: float | None
    curve: str = ARCH_CURVE

    def to_json(self) -> dict:
        """The JSON form (lengths rounded to 0.01 mm)."""
        lengths = ("tooth_width_sum_mm", "perimeter_mm", "space_required_mm", "discrepancy_mm", "intercanine_mm",
                   "intermolar_mm")
        out: dict = {"jaw": self.jaw, "present": self.present, "missing": self.missing}
        out |= {k: None if getattr(self, k) is None else round(float(getattr(self, k)), 2) for k in lengths}
        return out | {"curve": self.curve}


@dataclass
class Measurements:
    """A jaw's :class:`ToothMeasurement` per FDI number (``teeth``) and its :class:`ArchMeasurement`."""

    teeth: dict[int, ToothMeasurement]
    arch: ArchMeasurement

    def to_json(self) -> dict:
        """``{"teeth": {"FDI": {...}}, "arch": {...}}``, as written under ``measurements`` in the outputs."""
        return {"teeth": {str(t): m.to_json() for t, m in sorted(self.teeth.items())}, "arch": self.arch.to_json()}

    def widths(self) -> dict[int, float]:
        """FDI → mesiodistal width (mm)."""
        return {t: m.mesiodistal_mm for t, m in self.teeth.items()}


def _largest_piece(mesh: Mesh, mask: np.ndarray) -> np.ndarray:
    """The indices of the faces of ``mask`` (F,) joined to their largest piece by area (stray labels left out)."""
    sub, idx = mesh.submesh(mask)
    comp = sub.face_components
    return idx[comp == np.argmax(np.bincount(comp, weights=sub.face_areas))]


def _caliper_axes(xy: np.ndarray, distal: np.ndarray, buccal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The crown's own mesiodistal and buccolingual directions: of the directions within
    :data:`CALIPER_TURN_DEG` of the arch's at the tooth, the one along which the crown's extent (of
    points ``xy`` (N, 2)) is least, as a caliper closed on a tooth turned against the arch reads it
    (searched by the degree, then by the twentieth of one around the best)."""
    best = 0.0
    for step, half in ((1.0, CALIPER_TURN_DEG), (0.05, 1.0)):
        t = np.deg2rad(best + np.arange(-half, half + step / 2, step))
        dirs = np.cos(t)[:, None] * distal + np.sin(t)[:, None] * buccal
        best = float(np.rad2deg(t[np.argmin(np.ptp(xy @ dirs.T, axis=0))]))
    t = np.deg2rad(best)
    return np.cos(t) * distal + np.sin(t) * buccal, np.cos(t) * buccal - np.sin(t) * distal


def _contact(centre: np.ndarray, v: np.ndarray, u: np.ndarray, distal: np.ndarray, band: np.ndarray) -> np.ndarray:
    """A contact point (canonical frame): on the line along the arch through the crown's ``centre``, at
    the mean position along it of the crown's points ``v`` in ``band`` (their ``u``), at their mean height."""
    return np.array([*(centre[:2] + u[band].mean() * distal), v[band, 2].mean()])


def measure_teeth(mesh: Mesh, labels: np.ndarray, frame: Frame) -> dict[int, ToothMeasurement]:
    """:class:`ToothMeasurement` of every tooth labelled in ``labels`` (F,) (FDI, 0 = gingiva) on
    ``mesh`` (input coordinates), ``frame`` being its canonical frame (z occlusal)."""
    lab = np.asarray(labels, dtype=np.int64)
    canon = frame.apply(mesh)
    teeth = chain_order(np.unique(lab[lab > 0]))
    if not teeth:
        return {}
    pieces = [_largest_piece(canon, lab == t) for t in teeth]
    a, c = canon.face_areas, canon.face_centroids
    cent = np.array([np.average(c[f], axis=0, weights=a[f]) for f in pieces])
    middle = cent[:, :2].mean(axis=0)
    out = {}
    for t, faces, ct, tan in zip(teeth, pieces, cent, chain_tangents(cent[:, :2])):
        distal = -tan if _mesial_first(t) else tan  # the chain runs mesially on the patient's right
        buccal = np.array([-distal[1], distal[0]])
        buccal *= np.sign(buccal @ (ct[:2] - middle)) or 1.0
        vi = np.unique(canon.faces[faces])
        v = canon.vertices[vi]
        md, bl = _caliper_axes(v[:, :2], distal, buccal)
        u, w = (v[:, :2] - ct[:2]) @ distal, (v[:, :2] - ct[:2]) @ buccal  # along the arch, toward the cheek
        tip = (u < 0) & (w > 0) if t % 10 in (6, 7, 8) and ((u < 0) & (w > 0)).any() else np.ones(len(v), bool)
        vec = canon.face_normals[faces].T @ a[faces]
        out[t] = ToothMeasurement(
            t, float(np.ptp(v[:, :2] @ md)), float(np.ptp(v[:, :2] @ bl)), float(np.ptp(v[:, 2])), float(a[faces].sum()),
            frame.restore_points(ct[None])[0], frame.rotation.T @ (vec / max(float(np.linalg.norm(vec)), 1e-12)),
            *frame.restore_points(np.array([_contact(ct, v, u, distal, u.min() + CONTACT_BAND_MM > u),
                                            _contact(ct, v, u, distal, u.max() - CONTACT_BAND_MM < u)])),
            mesh.vertices[vi[tip][np.argmax(v[tip, 2])]])
    return out


def natural_spline(knots: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The natural cubic spline through ``values`` (N, D) at the increasing ``knots`` (N,), N >= 3,
    evaluated ``at`` (M,): second derivatives from the tridiagonal system with zero ends (as
    ``scipy.interpolate.CubicSpline(..., bc_type="natural")``; a few teeth need no import of it)."""
    h = np.diff(knots)
    slope = np.diff(values, axis=0) / h[:, None]
    n = len(knots)
    a = np.zeros((n, n))
    rhs = np.zeros_like(values, dtype=np.float64)
    a[0, 0] = a[-1, -1] = 1.0
    i = np.arange(1, n - 1)
    a[i, i - 1], a[i, i], a[i, i + 1] = h[:-1], 2.0 * (h[:-1] + h[1:]), h[1:]
    rhs[1:-1] = 6.0 * np.diff(slope, axis=0)
    m = np.linalg.solve(a, rhs)  # second derivatives at the knots
    k = np.clip(np.searchsorted(knots, at, side="right") - 1, 0, n - 2)
    t, hk = (at - knots[k])[:, None], h[k][:, None]
    return (values[k] + (slope[k] - hk * (2.0 * m[k] + m[k + 1]) / 6.0) * t + m[k] / 2.0 * t**2
            + (m[k + 1] - m[k]) / (6.0 * hk) * t**3)


def _arch_perimeter(teeth: list[ToothMeasurement], frame: Frame) -> float:
    """Length of the arch (:data:`ARCH_CURVE`) along ``teeth`` in arch order, from the first tooth's
    contact point toward the next to the last one's toward the one before (occlusal-plane xy)."""
    facing = [(m.distal_contact, m.mesial_contact) if _mesial_first(m.fdi) else (m.mesial_contact, m.distal_contact)
              for m in teeth]  # (toward the chain's start, toward its end)
    xy = frame.apply_points(np.array(facing).reshape(-1, 3))[:, :2].reshape(-1, 2, 2)
    mid = 0.5 * (xy[:-1, 1] + xy[1:, 0])  # the contact between each two neighbours (mid-space where apart)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(mid, axis=0), axis=1))])
    inner = s[-1]
    if len(mid) >= 3 and np.all(np.diff(s) > 0):
        curve = natural_spline(s, mid, np.linspace(0.0, s[-1], 50 * len(mid)))
        inner = float(np.linalg.norm(np.diff(curve, axis=0), axis=1).sum())
    return inner + float(np.linalg.norm(xy[0, 1] - mid[0]) + np.linalg.norm(xy[-1, 0] - mid[-1]))


def measure_arch(teeth: dict[int, ToothMeasurement], jaw: Jaw, frame: Frame) -> ArchMeasurement:
    """The :class:`ArchMeasurement` of one jaw from its teeth's measurements (:func:`measure_teeth`)."""
    q_right, q_left = (1, 2) if jaw == "upper" else (4, 3)
    present = chain_order(list(teeth))
    missing = sorted(t for t in jaw_labels(jaw) if t % 10 != 8 and t not in teeth)
    m6 = (10 * q_right + 6, 10 * q_left + 6)
    perimeter = required = None
    if all(t in teeth for t in m6):
        between = [teeth[t] for t in present if t % 10 < 6]
        chain = [teeth[m6[0]], *between, teeth[m6[1]]]
        perimeter = _arch_perimeter(chain, frame)
        required = float(sum(m.mesiodistal_mm for m in between))

    def span(kind: int) -> float | None:
        pair = (10 * q_right + kind, 10 * q_left + kind)
        return float(np.linalg.norm(teeth[pair[0]].cusp_tip - teeth[pair[1]].cusp_tip)) if all(
            t in teeth for t in pair) else None

    return ArchMeasurement(jaw, present, missing, float(sum(m.mesiodistal_mm for m in teeth.values())), perimeter,
                           required, None if perimeter is None else perimeter - required, span(3), span(6))


def measure(mesh: Mesh, labels: np.ndarray, jaw: Jaw | None = None, frame: Frame | None = None) -> Measurements:
    """Every measurement of a labelled jaw (``mesh`` in its own coordinates, ``labels`` (F,) FDI per
    face). ``jaw`` defaults to the one the labels' numbers say, ``frame`` to the mesh's canonical frame."""
    lab = np.asarray(labels, dtype=np.int64)
    jaw = jaw or jaw_of(lab) or "upper"
    frame = frame if frame is not None else canonical_frame(mesh)
    teeth = measure_teeth(mesh, lab, frame)
    return Measurements(teeth, measure_arch(teeth, jaw, frame))


def bolton(upper: dict[int, float], lower: dict[int, float]) -> dict[str, dict]:
    """Bolton's (1958) anterior and overall ratios from the mesiodistal widths (FDI → mm) of the two jaws
    of one patient: per ratio ``ratio_percent`` (100 × the lower sum over the upper sum), the norm's
    ``norm_percent`` and ``norm_sd``, the ``excess_mm`` against the norm and the jaw (``excess_in``) that
    has it; a ratio with teeth absent gives ``missing`` (their FDI numbers) instead."""
    out = {}
    for name, types in _BOLTON_TYPES.items():
        up = [10 * q + k for q in (1, 2) for k in types]
        lo = [10 * q + k for q in (3, 4) for k in types]
        absent = sorted(t for t in up + lo if t not in (upper if t < 30 else lower))
        norm, sd = BOLTON_NORMS[name]
        if absent:
            out[name] = {"missing": absent, "norm_percent": norm, "norm_sd": sd}
            continue
        su, sl = sum(upper[t] for t in up), sum(lower[t] for t in lo)
        ratio = 100.0 * sl / su
        excess_in, excess = ("lower", sl - norm * su / 100.0) if ratio > norm else ("upper", su - 100.0 * sl / norm)
        out[name] = {"ratio_percent": round(ratio, 2), "norm_percent": norm, "norm_sd": sd,
                     "upper_sum_mm": round(su, 2), "lower_sum_mm": round(sl, 2), "excess_in": excess_in,
                     "excess_mm": round(excess, 2)}
    return out


def bolton_by_patient(docs: list[dict]) -> dict[str, dict]:
    """:func:`bolton` of every patient with both jaws among ``docs`` (each with ``id_patient``, ``jaw``
    and ``measurements`` as :meth:`Measurements.to_json` writes them), by patient id."""
    jaws: dict[str, dict[str, dict]] = {}
    for d in docs:
        jaws.setdefault(str(d["id_patient"]), {})[d["jaw"]] = d["measurements"]["teeth"]
    return {p: bolton(*({int(t): m["mesiodistal_mm"] for t, m in j[w].items()} for w in ("upper", "lower")))
            for p, j in sorted(jaws.items()) if set(j) == {"upper", "lower"}}
