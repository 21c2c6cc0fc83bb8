"""``make_arch``: put the pieces together into one labelled, canonical-frame mesh."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..fdi import JAWS, Jaw, jaw_labels, left_sign
from ..mesh import Mesh
from .arch import make_curve
from .base import add_base, wall_faces
from .domain import build_domain, grid_shape, palate_geometry, signed_area
from .gingiva import make_gingiva
from .surface import evaluate
from .teeth import place_teeth, plan_teeth
from .variations import add_bubbles, add_noise, choose_attachments

__all__ = ["SynthArch", "make_arch"]

_WALL_GUESS = 8.0  # mm, mean cast wall height assumed while choosing the resolution
_BASE_BELOW = 3.0  # mm from the lowest point of the top surface to the cast's flat bottom


@dataclass(frozen=True)
class SynthArch:
    """A synthetic jaw: mesh in the canonical frame, per-face FDI labels, and what made it."""

    mesh: Mesh
    labels: np.ndarray  # (F,) int64, 0 = gingiva
    jaw: Jaw
    teeth: tuple[int, ...]  # FDI numbers present, ascending
    params: dict = field(default_factory=dict)


def _check(jaw: str, n_faces: int, missing, crowding: float, contact: float, noise: float,
           bubbles: int, attachments: int, eruption: float) -> frozenset[int]:
    if jaw not in JAWS:
        raise InputError(f"jaw must be 'upper' or 'lower', not {jaw!r}")
    if not 2000 <= n_faces <= 5_000_000:
        raise InputError(f"n_faces must be between 2000 and 5,000,000, not {n_faces}")
    miss = frozenset(int(m) for m in missing)
    bad = sorted(miss - set(jaw_labels(jaw)))
    if bad:
        raise InputError(f"missing teeth {bad} are not FDI numbers of the {jaw} jaw")
    for name, val in (("crowding", crowding), ("contact", contact)):
        if not 0.0 <= val <= 1.0:
            raise InputError(f"{name} must be between 0 and 1, not {val}")
    if not 0.0 < eruption <= 1.0:
        raise InputError(f"third_molar_eruption must be in (0, 1], not {eruption}")
    if noise < 0 or bubbles < 0 or attachments < 0:
        raise InputError("noise, bubbles and attachments must not be negative")
    return miss


def make_arch(
    jaw: Jaw = "upper",
    n_faces: int = 20000,
    seed: int = 0,
    missing=(),
    third_molars: bool = False,
    base: bool = False,
    crowding: float = 0.0,
    noise: float = 0.0,
    bubbles: int = 0,
    attachments: int = 0,
    contact: float = 0.0,
    third_molar_eruption: float = 1.0,
) -> SynthArch:
    """A procedural dental arch with exact per-face FDI labels.

    Output frame (canonical): millimetres; z occlusal (gingiva toward the crown tips, for both
    jaws); y anterior (incisors at +y); right-handed, so x is the patient's left on an upper jaw and
    the patient's right on a lower jaw (:func:`toothseg.fdi.left_sign`); origin at the centre of the
    mesh's xy bounding box, z = 0 at the mean gingival-margin height.

    Parameters
    ----------
    jaw : "upper" (with palate) or "lower" (open tongue space).
    n_faces : target face count (met within a few per cent).
    seed : everything random follows from it; options do not change the rest of the arch.
    missing : FDI numbers of absent teeth (an edentulous ridge is left in their place).
    third_molars : add the 8s.  third_molar_eruption : visible fraction of their crowns (0–1].
    base : a plaster cast: closed, with a vertical side wall and a flat bottom; else an intraoral
        scan's open border.
    crowding : 0–1; teeth rotated (up to ~15° sd), displaced buccolingually and overlapping.
    contact : 0–1; 0 = neighbours touch only above a gingival papilla, 1 = tight contacts, the
        crowns meeting in a crease halfway up.
    noise : sd of scan noise along z, mm.  bubbles : number of air-bubble beads.
    attachments : number of teeth carrying a bonded composite attachment (labelled as the tooth).
    """
    miss = _check(jaw, n_faces, missing, crowding, contact, noise, bubbles, attachments, third_molar_eruption)
    r_teeth, r_curve, r_gum, r_attach, r_bubble, r_noise = (np.random.default_rng(x) for x in np.random.SeedSequence(seed).spawn(6))
    plans = plan_teeth(jaw, r_teeth, miss, third_molars, crowding, contact, third_molar_eruption)
    gum = make_gingiva(jaw, plans, r_gum)
    s_canine = float(np.mean([abs(p.s) + 0.5 * p.width for p in plans if p.fdi % 10 == 3]))  # distal edge
    curve = make_curve(gum.s_end + 1.0, s_canine, r_curve, jaw)
    teeth = place_teeth(plans, curve, jaw, choose_attachments(plans, attachments, r_attach))
    palate = palate_geometry(curve, gum) if jaw == "upper" else None

    def total(h: float) -> int:
        shape = grid_shape(gum, h, palate)
        if not base:
            return shape.n_faces
        bottom = grid_shape(gum, 3 * h, palate)
        rows = max(1, round(_WALL_GUESS / (2 * h)) - 1)
        return shape.n_faces + bottom.n_faces + wall_faces(shape.n_loop, bottom.n_loop, rows)

    h = 1.0
    for _ in range(6):
        h *= np.sqrt(total(h) / n_faces)
    shape = grid_shape(gum, h, palate)
    dom = build_domain(curve, gum, shape, palate,
                       height=lambda s, v: evaluate(curve.offset(s, v), s, v, gum, teeth)[0])
    z, vlabel = evaluate(dom.xy, dom.s, dom.v, gum, teeth)
    f = dom.faces
    # a face takes the label of its highest corner: the label border runs along the foot of the
    # crease between crown and gingiva, where the surface turns concave
    label = vlabel[f[np.arange(len(f)), np.argmax(z[f], axis=1)]]
    if bubbles:
        area = signed_area(dom.xy, f)
        pick = r_bubble.choice(len(f), size=bubbles, p=area / area.sum())
        z = add_bubbles(dom.xy, z, dom.xy[f[pick]].mean(1), r_bubble)
    z = add_noise(z, noise, r_noise)
    verts, faces = np.concatenate([dom.xy, z[:, None]], 1), f
    if base:
        bottom = build_domain(curve, gum, grid_shape(gum, 3 * h, palate), palate)
        n_bottom_loop = len(bottom.loop)
        rows = max(1, round((n_faces - len(f) - len(bottom.faces) - len(dom.loop) - n_bottom_loop) / (2 * len(dom.loop))))
        verts, faces = add_base(verts, faces, dom.loop, bottom, float(z.min()) - _BASE_BELOW, rows)
        label = np.concatenate([label, np.zeros(len(faces) - len(f), dtype=np.int64)])
    if left_sign(jaw) < 0:  # built with the left at +x: mirror a lower jaw into its true handedness
        verts, faces = verts * np.array([-1.0, 1.0, 1.0]), faces[:, ::-1]
    lo, hi = verts[:, :2].min(0), verts[:, :2].max(0)
    verts = verts - np.array([*(0.5 * (lo + hi)), gum.margin.mean()])
    params = dict(jaw=jaw, n_faces=n_faces, seed=seed, missing=tuple(sorted(miss)), third_molars=third_molars,
                  base=base, crowding=crowding, noise=noise, bubbles=bubbles, attachments=attachments,
                  contact=contact, third_molar_eruption=third_molar_eruption)
    return SynthArch(Mesh(verts, faces), label, jaw, tuple(sorted(t.fdi for t in teeth)), params)
