"""Corrections of a segmentation, one edit (a JSON object from the review page) at a time.

:func:`apply_edit` takes per-face FDI labels and returns new ones; it never mutates its inputs
and validates each edit fully (:class:`EditError`, one line for the user). The edits:

``renumber`` / ``swap`` / ``shift`` / ``merge`` / ``jaw``
    relabel whole teeth through one lookup table (exact; no geometry).
``split``
    the sticky-teeth cut of the appendix (Eq. 13-15, λ = 50) on the faces of one tooth, centred on
    the user's stroke instead of the tooth's barycentre (see :func:`_split`).
``brush``
    the brushed faces are hard seeds of label ``to``; one alpha-expansion move of the Eq. 8 energy
    (alpha = ``to``, pairwise weights Eq. 9) on the faces within ``radius`` mm of the stroke
    decides which other faces switch to ``to``, so the boundary snaps to the concave groove. The
    faces just outside that ball keep their labels and act as boundary conditions; faces farther
    away are never looked at (see :func:`_brush`).

Both cuts weight the data term of a face by its area relative to the face area of the mesh the
pipeline's λ were chosen on (the scan's area over :data:`toothseg.simplify.DEFAULT_TARGET_FACES`),
so λ keeps its meaning on a full-resolution scan (the pairwise term is already per millimetre).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..fdi import JAWS, Jaw, jaw_labels, quadrant, tooth_type
from ..graphcut import (binary_cut, dihedral_weights, expansion_move, split_probability,
                        unary_from_probabilities)
from ..mesh import Mesh
from ..simplify import DEFAULT_TARGET_FACES
from ..teeth import STICKY_LAMBDA

__all__ = ["EditError", "OPS", "BRUSH_RADIUS", "BRUSH_LAMBDA", "apply_edit", "changed_faces"]

BRUSH_RADIUS = 3.0  # mm: default reach of a brush stroke's graph cut beyond the brushed faces
MAX_RADIUS = 20.0  # mm: the largest ``radius`` a brush edit may ask for
BRUSH_LAMBDA = 20.0  # section 4.4: λ of the teeth/gingiva cut
KEEP_MIN, KEEP_MAX = 0.5, 0.9  # brush data term: a face keeps its label with its confidence clipped to this
SPLIT_END = 0.1  # share of the tooth's axis at either end held to its own part (as teeth.split_sticky)
MIN_SPLIT_SHARE = 0.05  # a split leaving a part with less of the tooth's area than this is refused


class EditError(ValueError):
    """A malformed or impossible edit; the message is one line for the user (the app answers 400)."""


# --- validation -------------------------------------------------------------------------------

def _int(edit: dict, key: str) -> int:
    """``edit[key]`` as an int; bools, floats and strings are refused."""
    v = edit[key]
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise EditError(f"'{key}' must be an integer, not {type(v).__name__} {v!r}")
    return int(v)


def _fdi(edit: dict, key: str, jaw: Jaw, gingiva: bool = False) -> int:
    """``edit[key]``: an FDI number of ``jaw`` (or 0 with ``gingiva``)."""
    v = _int(edit, key)
    if v not in jaw_labels(jaw) and not (gingiva and v == 0):
        raise EditError(f"'{key}': {v} is not {'0 (gingiva) or ' if gingiva else ''}an FDI number of the {jaw} jaw")
    return v


def _present(edit: dict, key: str, jaw: Jaw, labels: np.ndarray, gingiva: bool = False) -> int:
    """``edit[key]``: a tooth of ``jaw`` that ``labels`` contains (or 0 with ``gingiva``)."""
    v = _fdi(edit, key, jaw, gingiva)
    if v and not (labels == v).any():
        raise EditError(f"'{key}': there is no tooth {v} on this scan")
    return v


def _absent(edit: dict, key: str, jaw: Jaw, labels: np.ndarray) -> int:
    """``edit[key]``: an FDI number of ``jaw`` that no face carries yet."""
    v = _fdi(edit, key, jaw)
    if (labels == v).any():
        raise EditError(f"'{key}': tooth {v} already exists (swap or merge instead)")
    return v


def _faces(edit: dict, key: str, n_faces: int) -> np.ndarray:
    """``edit[key]``: a non-empty list of face ids in 0..n_faces-1, as sorted unique int64."""
    v = edit[key]
    if not isinstance(v, list) or not v:
        raise EditError(f"'{key}' must be a non-empty list of face ids")
    if any(isinstance(f, bool) or not isinstance(f, (int, np.integer)) for f in v):
        raise EditError(f"'{key}' must hold integer face ids only")
    lo, hi = min(v), max(v)  # before numpy, which cannot hold every JSON integer
    if lo < 0 or hi >= n_faces:
        raise EditError(f"'{key}': face id {lo if lo < 0 else hi} is out of range (0..{n_faces - 1})")
    return np.unique(np.asarray(v, dtype=np.int64))


def _radius(edit: dict) -> float:
    """The optional brush ``radius`` (mm), in (0, MAX_RADIUS]."""
    v = edit.get("radius", BRUSH_RADIUS)
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not 0 < v <= MAX_RADIUS:
        raise EditError(f"'radius' must be a number of millimetres in (0, {MAX_RADIUS:g}], not {v!r}")
    return float(v)


# --- relabelling ------------------------------------------------------------------------------

def _relabel(labels: np.ndarray, mapping: dict[int, int]) -> np.ndarray:
    """A copy of ``labels`` with every label ``k`` in ``mapping`` replaced by ``mapping[k]`` (one
    lookup table, so the mapping is applied simultaneously: a swap is ``{a: b, b: a}``)."""
    lut = np.arange(max(int(labels.max(initial=0)), *mapping) + 1, dtype=np.int64)
    lut[list(mapping)] = list(mapping.values())
    return lut[labels]


def _arch_position(fdi: int) -> int:
    """Signed position along the arch: -8..-1 on the patient's right, 1..8 on the left."""
    t = int(tooth_type(fdi))
    return t if int(quadrant(fdi)) in (2, 3) else -t


def _shift_map(labels: np.ndarray, tooth: int, by: int) -> dict[int, int]:
    """``tooth`` and the teeth distal to it in its quadrant, each moved ``by`` positions."""
    if by == 0:
        raise EditError("'by' must not be 0")
    q, pos = int(quadrant(tooth)), int(tooth_type(tooth))
    present = {int(t) for t in np.unique(labels[labels > 0])}
    moved = sorted(t for t in present if t // 10 == q and t % 10 >= pos)
    mapping = {t: t + by for t in moved}
    out = [t for t in moved if not 1 <= t % 10 + by <= 8]
    if out:
        raise EditError(f"shifting {tooth} by {by:+d} moves {out[0]} beyond the quadrant (positions 1..8)")
    hit = sorted(set(mapping.values()) & (present - set(moved)))
    if hit:
        raise EditError(f"shifting {tooth} by {by:+d} moves a tooth onto {hit[0]}, which is not moved")
    return mapping


def _other_jaw(jaw: Jaw, to: str) -> dict[int, int]:
    """Every FDI number of ``jaw`` to the other jaw on the same side (1x<->4x, 2x<->3x)."""
    if to not in JAWS:
        raise EditError(f"'to' must be 'upper' or 'lower', not {to!r}")
    if to == jaw:
        raise EditError(f"the scan is already the {jaw} jaw")
    return dict(zip(jaw_labels(jaw), jaw_labels(to)))  # both lists: right quadrant first, by type


# --- cuts -------------------------------------------------------------------------------------

def _unary_scale(mesh: Mesh, areas: np.ndarray) -> np.ndarray:
    """(N,) data-term weight of faces of ``areas``: area over the pipeline's working face area."""
    return areas * (DEFAULT_TARGET_FACES / mesh.area)


def _principal_axis(points: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(3,) unit direction of largest weighted variance of ``points``."""
    w = weights / weights.sum()
    x = points - w @ points
    return np.linalg.eigh((x * w[:, None]).T @ x)[1][:, -1]


def _split(mesh: Mesh, labels: np.ndarray, tooth: int, stroke: np.ndarray) -> np.ndarray:
    """(F,) bool: the faces of ``tooth`` on one side of a two-way cut along ``stroke``.

    Appendix Eq. 13-15 on the tooth's faces: Eq. 15's probability rises along the tooth's principal
    axis (area-weighted 3-D PCA, as the scan is in its own frame; the stroke's own direction is
    taken out of it, so the cut plane contains the stroke) and is 0.5 at the stroke's centroid
    rather than the barycentre; the outer ``SPLIT_END`` of the axis at either end is held to its
    part; one binary cut, λ = 50, area-weighted data term. :func:`_to_side` says which part gets ``to``.
    """
    mask = labels == tooth
    on = stroke[mask[stroke]]
    if len(on) == 0:
        raise EditError(f"the stroke does not touch tooth {tooth}")
    sub, faces = mesh.submesh(mask)
    local = np.searchsorted(faces, on)
    c, a = sub.face_centroids, sub.face_areas
    centre = a[local] @ c[local] / a[local].sum()
    axis = _principal_axis(c, a)
    if len(local) > 1:
        s = _principal_axis(c[local], a[local])
        axis = axis - (axis @ s) * s
        if np.linalg.norm(axis) < 0.3:
            raise EditError("draw the stroke across the tooth, where the two teeth meet")
    axis /= np.linalg.norm(axis)
    proj = (c - centre) @ axis
    length = float(proj.max() - proj.min())
    p = split_probability(c, centre, axis, length)
    unary = unary_from_probabilities(np.stack([p, 1.0 - p], axis=1)) * _unary_scale(mesh, a)[:, None]
    w = dihedral_weights(sub, STICKY_LAMBDA)
    big = unary.sum() + w.sum() + 1.0
    unary[proj >= proj.max() - SPLIT_END * length, 1] = big
    unary[proj <= proj.min() + SPLIT_END * length, 0] = big
    part = binary_cut(unary, sub.face_adjacency, w).astype(bool)
    share = float(a[part].sum() / a.sum())
    if min(share, 1.0 - share) < MIN_SPLIT_SHARE:
        raise EditError(f"the cut along the stroke leaves {100 * min(share, 1 - share):.0f} % of tooth {tooth} "
                        "on one side; draw the stroke across the tooth, where the two teeth meet")
    out = np.zeros(len(labels), dtype=bool)
    out[faces] = part
    return out


def _to_side(mesh: Mesh, labels: np.ndarray, part: np.ndarray, tooth: int, to: int,
             side_face: int | None) -> np.ndarray:
    """(F,) bool: the faces of the split ``tooth`` that get ``to``.

    With ``side_face``, the part holding it. Otherwise the part toward ``to`` along the arch: with
    ``s`` the signed arch position (-8..-1 right, 1..8 left), the other teeth are grouped into
    those on ``to``'s side of ``tooth`` (``s`` beyond ``s(tooth)`` in the direction of ``s(to)``)
    and the rest; each part scores the distance from its centroid to the nearest centroid of the
    first group minus that to the nearest of the second (a missing group counts 0), and the part
    with the lower score gets ``to``. E.g. 36 split into 36 + 37: the part farther from 35 gets 37.
    """
    tooth_faces = labels == tooth
    if side_face is not None:
        if not tooth_faces[side_face]:
            raise EditError(f"'side_face' {side_face} is not on tooth {tooth}")
        return tooth_faces & (part == part[side_face])
    others = [int(t) for t in np.unique(labels[(labels > 0) & ~tooth_faces])]
    if not others:
        raise EditError(f"tooth {tooth} is the only tooth; give 'side_face' to say which part gets {to}")
    c, a = mesh.face_centroids, mesh.face_areas
    sel = (labels > 0) & ~tooth_faces
    ids = np.searchsorted(others, labels[sel])
    wsum = np.bincount(ids, weights=a[sel], minlength=len(others))
    cent = np.stack([np.bincount(ids, weights=a[sel] * c[sel, k], minlength=len(others)) for k in range(3)], 1)
    cent /= wsum[:, None]
    s0, direction = _arch_position(tooth), np.sign(_arch_position(to) - _arch_position(tooth))
    toward = np.array([np.sign(_arch_position(t) - s0) == direction for t in others])
    score = np.zeros(2)
    for k, m in enumerate((tooth_faces & ~part, tooth_faces & part)):
        pc = a[m] @ c[m] / a[m].sum()
        d = np.linalg.norm(cent - pc, axis=1)
        score[k] = (d[toward].min() if toward.any() else 0.0) - (d[~toward].min() if (~toward).any() else 0.0)
    return tooth_faces & (part if score[1] < score[0] else ~part)


def _brush(mesh: Mesh, labels: np.ndarray, confidence: np.ndarray | None, seeds: np.ndarray, to: int,
           radius: float) -> np.ndarray:
    """(F,) labels after a brush stroke of label ``to`` over the faces ``seeds``.

    The ball: faces whose centroid lies within ``radius`` mm of a seed's centroid and that are
    connected to a seed inside it; the faces sharing a vertex with it (and the ball's faces not
    connected to a seed) are held at their labels. On the ball, one alpha-expansion move
    (:func:`toothseg.graphcut.expansion_move`, alpha = ``to``) of Eq. 8: data term ``-log q`` for
    keeping the current label and ``-log(1 - q)`` for ``to``, ``q`` = the face's confidence clipped
    to [KEEP_MIN, KEEP_MAX] (KEEP_MAX without confidences), area-weighted; pairwise Eq. 9 with
    λ = BRUSH_LAMBDA. The seeds start at ``to`` and so stay there (the move only adds faces to alpha).
    """
    c = mesh.face_centroids
    lo, hi = c[seeds].min(axis=0) - radius, c[seeds].max(axis=0) + radius
    box = np.flatnonzero(np.all((c >= lo) & (c <= hi), axis=1))
    near = box[np.isfinite(cKDTree(c[seeds]).query(c[box], distance_upper_bound=radius)[0])]
    touched = np.zeros(mesh.n_vertices, dtype=bool)
    touched[mesh.faces[near]] = True
    region = touched[mesh.faces].any(axis=1)  # the ball and every face sharing a vertex with it
    sub, faces = mesh.submesh(region)
    in_ball = np.isin(faces, near)
    is_seed = np.isin(faces, seeds)
    fa = sub.face_adjacency
    inner = fa[in_ball[fa[:, 0]] & in_ball[fa[:, 1]]]
    n = len(faces)
    graph = sp.coo_matrix((np.ones(len(inner)), (inner[:, 0], inner[:, 1])), shape=(n, n))
    comp = connected_components(graph, directed=False)[1]
    free = in_ball & np.isin(comp, comp[is_seed])

    cur = labels[faces]
    classes = np.unique(np.concatenate([cur, [to]]))
    lab = np.searchsorted(classes, cur)
    alpha = int(np.searchsorted(classes, to))
    q = np.full(n, KEEP_MAX) if confidence is None else np.clip(confidence[faces], KEEP_MIN, KEEP_MAX)
    wt = _unary_scale(mesh, sub.face_areas)
    unary = np.zeros((n, len(classes)))
    rows = np.arange(n)
    unary[rows, alpha] = -np.log(1.0 - q) * wt
    unary[rows, lab] = -np.log(q) * wt
    w = dihedral_weights(sub, BRUSH_LAMBDA)
    unary[~free, alpha] = unary.sum() + w.sum() + 1.0
    lab[is_seed] = alpha
    out = labels.copy()
    out[faces] = classes[expansion_move(unary, fa, w, lab, alpha)]
    return out


# --- the edits --------------------------------------------------------------------------------

Op = Callable[[Mesh, np.ndarray, np.ndarray | None, Jaw, dict], tuple[np.ndarray, Jaw]]


def _op_renumber(mesh: Mesh, labels: np.ndarray, conf: np.ndarray | None, jaw: Jaw, e: dict) -> tuple[np.ndarray, Jaw]:
    return _relabel(labels, {_present(e, "tooth", jaw, labels): _absent(e, "to", jaw, labels)}), jaw


def _op_swap(mesh: Mesh, labels: np.ndarray, conf: np.ndarray | None, jaw: Jaw, e: dict) -> tuple[np.ndarray, Jaw]:
    a, b = _present(e, "a", jaw, labels), _present(e, "b", jaw, labels)
    if a == b:
        raise EditError(f"cannot swap {a} with itself")
    return _relabel(labels, {a: b, b: a}), jaw


def _op_shift(mesh: Mesh, labels: np.ndarray, conf: np.ndarray | None, jaw: Jaw, e: dict) -> tuple[np.ndarray, Jaw]:
    return _relabel(labels, _shift_map(labels, _present(e, "tooth", jaw, labels), _int(e, "by"))), jaw


def _op_merge(mesh: Mesh, labels: np.ndarray, conf: np.ndarray | None, jaw: Jaw, e: dict) -> tuple[np.ndarray, Jaw]:
    a, b = _present(e, "a", jaw, labels, gingiva=True), _present(e, "b", jaw, labels)
    if a == b:
        raise EditError(f"cannot merge {a} with itself")
    return _relabel(labels, {b: a}), jaw


def _op_split(mesh: Mesh, labels: np.ndarray, conf: np.ndarray | None, jaw: Jaw, e: dict) -> tuple[np.ndarray, Jaw]:
    tooth, to = _present(e, "tooth", jaw, labels), _absent(e, "to", jaw, labels)
    stroke = _faces(e, "stroke", mesh.n_faces)
    side = None
    if "side_face" in e:
        side = _int(e, "side_face")
        if not 0 <= side < mesh.n_faces:
            raise EditError(f"'side_face': face id {side} is out of range (0..{mesh.n_faces - 1})")
    part = _split(mesh, labels, tooth, stroke)
    out = labels.copy()
    out[_to_side(mesh, labels, part, tooth, to, side)] = to
    return out, jaw


def _op_brush(mesh: Mesh, labels: np.ndarray, conf: np.ndarray | None, jaw: Jaw, e: dict) -> tuple[np.ndarray, Jaw]:
    seeds, to = _faces(e, "faces", mesh.n_faces), _fdi(e, "to", jaw, gingiva=True)
    return _brush(mesh, labels, conf, seeds, to, _radius(e)), jaw


def _op_jaw(mesh: Mesh, labels: np.ndarray, conf: np.ndarray | None, jaw: Jaw, e: dict) -> tuple[np.ndarray, Jaw]:
    to = e["to"]
    return _relabel(labels, _other_jaw(jaw, to)), to


#: op name -> (function, required keys, optional keys)
OPS: dict[str, tuple[Op, tuple[str, ...], tuple[str, ...]]] = {
    "renumber": (_op_renumber, ("tooth", "to"), ()),
    "swap": (_op_swap, ("a", "b"), ()),
    "shift": (_op_shift, ("tooth", "by"), ()),
    "merge": (_op_merge, ("a", "b"), ()),
    "split": (_op_split, ("tooth", "stroke", "to"), ("side_face",)),
    "brush": (_op_brush, ("faces", "to"), ("radius",)),
    "jaw": (_op_jaw, ("to",), ()),
}


def apply_edit(mesh: Mesh, labels: np.ndarray, jaw: str, edit: dict[str, Any],
               confidence: np.ndarray | None = None) -> tuple[np.ndarray, str]:
    """One edit on per-face FDI labels (F,) int; returns (new labels (a copy), jaw). Never mutates
    its inputs. Validates ``edit`` fully (a dict with a known ``op``, exactly its keys, integer
    FDI numbers of this jaw, face ids in range) and raises :class:`EditError` otherwise.
    ``confidence`` (F,), the per-face confidence of the labels, weights the brush's data term.

    Edits (the keys in brackets are optional):
    ``{"op": "renumber", "tooth": 36, "to": 37}`` (``to`` must not exist yet);
    ``{"op": "swap", "a": 36, "b": 37}``;
    ``{"op": "shift", "tooth": 34, "by": 1}`` (34 and every tooth distal to it in quadrant 3 move
    one position; refused if one leaves 1..8 or lands on a tooth not moved);
    ``{"op": "merge", "a": 36, "b": 37}`` (b's faces become a; ``a`` = 0 deletes tooth b);
    ``{"op": "split", "tooth": 36, "stroke": [face ids], "to": 37, ["side_face": id]}``
    (:func:`_split`, :func:`_to_side`);
    ``{"op": "brush", "faces": [face ids], "to": 0 | FDI, ["radius": mm]}`` (:func:`_brush`);
    ``{"op": "jaw", "to": "upper" | "lower"}`` (1x<->4x, 2x<->3x; returns the new jaw).
    """
    if jaw not in JAWS:
        raise ValueError(f"jaw must be 'upper' or 'lower', not {jaw!r}")
    lab = np.asarray(labels)
    if lab.shape != (mesh.n_faces,) or not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"labels must be ({mesh.n_faces},) integers, not {lab.shape} {lab.dtype}")
    if confidence is not None and np.shape(confidence) != (mesh.n_faces,):
        raise ValueError(f"confidence must be ({mesh.n_faces},), not {np.shape(confidence)}")
    if not isinstance(edit, dict):
        raise EditError(f"an edit must be a JSON object, not {type(edit).__name__}")
    op = edit.get("op")
    if not isinstance(op, str) or op not in OPS:
        raise EditError(f"unknown edit op {op!r} (one of {', '.join(OPS)})")
    fn, required, optional = OPS[op]
    missing = [k for k in required if k not in edit]
    if missing:
        raise EditError(f"'{op}' needs {', '.join(repr(k) for k in missing)}")
    extra = sorted(set(edit) - {"op", *required, *optional})
    if extra:
        raise EditError(f"'{op}' does not take {', '.join(repr(k) for k in extra)}")
    conf = None if confidence is None else np.asarray(confidence, dtype=np.float64)
    new, new_jaw = fn(mesh, lab.astype(np.int64), conf, jaw, edit)
    return new, new_jaw


def changed_faces(old: np.ndarray, new: np.ndarray) -> np.ndarray:
    """Indices where they differ (the app sends diffs)."""
    a, b = np.asarray(old), np.asarray(new)
    if a.shape != b.shape:
        raise ValueError(f"label arrays of shapes {a.shape} and {b.shape}")
    return np.flatnonzero(a != b)
