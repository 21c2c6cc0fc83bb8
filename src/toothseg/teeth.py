"""From per-face tooth types to tooth instances (paper sections 4.3.1, 4.4, appendix Eq. 13-15).

The inter-teeth network predicts one of 8 tooth types per tooth face; its label optimisation
(:class:`~toothseg.graphcut.LabelOptimizer`, λ = 100) gives a type labelling. This module turns
that into tooth instances, on a mesh in the canonical frame (:mod:`toothseg.orient`):

1. :func:`tooth_instances`: connected regions of one type; slivers merge into a neighbour.
2. :func:`split_sticky`: a region whose longest breadth axis (PCA in the occlusal xy plane, the
   height axis left out) exceeds τ1 = 1.4 × the mean breadth of its type is split in two by a
   binary graph cut (Eq. 13-15, λ = 50), and the parts are checked again.
The instances then go to :mod:`toothseg.numbering` (the whole-arch model) for their FDI numbers;
:func:`segment_instances` runs 1 and 2. :func:`fdi_probabilities` turns the two networks'
probabilities and a numbering into probabilities over the FDI labels found, for the
full-resolution stage.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .fdi import Jaw, is_left, jaw_of, tooth_type
from .graphcut import binary_cut, dihedral_weights, split_probability, unary_from_probabilities
from .mesh import Mesh
from .orient import left_sign

__all__ = [
    "DEFAULT_BREADTH",
    "TAU1",
    "STICKY_LAMBDA",
    "breadth_axis",
    "breadth_statistics",
    "tooth_instances",
    "split_sticky",
    "cut_in_two",
    "MIN_PART",
    "segment_instances",
    "fdi_probabilities",
    "arch_parameter",
    "arch_order",
    "chain_tangents",
]

#: mean longest breadth (mm) per tooth type 1..8 (index 0 unused) over the 130 scans of the shared
#: train split in the canonical frame (:func:`breadth_statistics`, measured by
#: ``benchmarks/bench_labelopt.py breadth``); the training means of section 4.4
DEFAULT_BREADTH: dict[str, np.ndarray] = {
    "upper": np.array([np.nan, 8.8, 7.6, 8.8, 9.7, 9.7, 11.9, 11.6, 10.4]),
    "lower": np.array([np.nan, 6.6, 6.9, 7.7, 8.3, 9.3, 11.4, 11.4, 10.3]),
}
TAU1 = 1.4  # section 4.4: split a tooth longer than 1.4 × the mean breadth of its type
STICKY_LAMBDA = 50.0  # appendix, Eq. 13
#: a cut whose smaller part has less than this share of the area is rejected
MIN_PART = 0.2
_END = 0.1  # share of the breadth axis at each end held to its own tooth in a sticky split


def breadth_axis(mesh: Mesh, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre (3,), longest breadth direction (3,, z = 0) and its length (mm) of a face set.

    PCA of the area-weighted face centroids projected on the occlusal (xy) plane; the length is
    the extent of the centroids along the principal axis.
    """
    c = mesh.face_centroids[faces]
    a = mesh.face_areas[faces]
    w = a / a.sum() if a.sum() > 0 else np.full(len(a), 1.0 / len(a))
    centre = w @ c
    xy = c[:, :2] - centre[:2]
    cov = (xy * w[:, None]).T @ xy
    d2 = np.linalg.eigh(cov)[1][:, -1]
    proj = xy @ d2
    return centre, np.array([d2[0], d2[1], 0.0]), float(proj.max() - proj.min())


def breadth_statistics(scans: Iterable[tuple[Mesh, np.ndarray]]) -> dict[str, np.ndarray]:
    """Mean longest breadth per jaw and tooth type 1..8 over labelled canonical-frame scans.

    ``scans`` yields ``(mesh, fdi_face_labels)``; the jaw of each comes from its labels. Types
    never seen keep the :data:`DEFAULT_BREADTH` value.
    """
    sums = {j: np.zeros(9) for j in DEFAULT_BREADTH}
    counts = {j: np.zeros(9) for j in DEFAULT_BREADTH}
    for mesh, labels in scans:
        lab = np.asarray(labels)
        jaw = jaw_of(lab)
        if jaw is None:
            continue
        for fdi in np.unique(lab[lab > 0]):
            t = int(tooth_type(fdi))
            sums[jaw][t] += breadth_axis(mesh, np.flatnonzero(lab == fdi))[2]
            counts[jaw][t] += 1
    out = {}
    for j in DEFAULT_BREADTH:
        seen = counts[j] > 0
        out[j] = np.where(seen, sums[j] / np.maximum(counts[j], 1), DEFAULT_BREADTH[j])
        out[j][0] = np.nan
    return out


def _region_graph(mesh: Mesh, labels: np.ndarray) -> sp.csr_matrix:
    """Face graph keeping only the adjacencies between faces of the same (non-zero) label."""
    fa = mesh.face_adjacency
    keep = (labels[fa[:, 0]] == labels[fa[:, 1]]) & (labels[fa[:, 0]] > 0)
    e = fa[keep]
    n = mesh.n_faces
    return sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))


def _components(mesh: Mesh, labels: np.ndarray) -> np.ndarray:
    """(F,) 1..K: connected regions of equal non-zero label; 0 where the label is 0."""
    comp = connected_components(_region_graph(mesh, labels), directed=False)[1]
    tooth = labels > 0
    out = np.zeros(mesh.n_faces, dtype=np.int64)
    out[tooth] = np.unique(comp[tooth], return_inverse=True)[1] + 1
    return out


def _merge_small(mesh: Mesh, inst: np.ndarray, min_area: float) -> np.ndarray:
    """Merge instances smaller than ``min_area`` (mm²) into the neighbour (or gingiva, 0) with
    which they share the longest border, smallest first."""
    inst = inst.copy()
    k = int(inst.max()) + 1
    area = np.bincount(inst, weights=mesh.face_areas, minlength=k)
    fa = mesh.face_adjacency
    a, b = inst[fa[:, 0]], inst[fa[:, 1]]
    length = mesh.face_adjacency_edge_lengths
    m = a != b
    border = sp.coo_matrix((length[m], (a[m], b[m])), shape=(k, k)).toarray()
    border += border.T
    target = np.arange(k)
    for s in np.argsort(area):
        if s == 0 or area[s] >= min_area:
            continue
        if border[s].max() <= 0:
            continue
        t = int(border[s].argmax())
        target[s] = t
        area[t] += area[s]
        border[t] += border[s]
        border[:, t] += border[:, s]
        border[t, t] = 0.0
        border[s] = 0.0
        border[:, s] = 0.0
    # follow merge chains to their end
    for _ in range(k):
        nxt = target[target]
        if np.array_equal(nxt, target):
            break
        target = nxt
    uniq, inv = np.unique(target[inst], return_inverse=True)
    return inv + (0 if uniq[0] == 0 else 1)


def tooth_instances(mesh: Mesh, type_labels: np.ndarray, min_area: float = 5.0) -> np.ndarray:
    """(F,) tooth instance ids 1..K (0 = gingiva): connected regions of one tooth type.

    ``type_labels`` is 0 on gingiva and 1..8 on teeth. Regions under ``min_area`` mm² are merged
    into the neighbour sharing the longest border with them (gingiva included).
    """
    lab = np.asarray(type_labels, dtype=np.int64)
    return _merge_small(mesh, _components(mesh, lab), min_area)


def _instance_types(inst: np.ndarray, type_probs: np.ndarray, areas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K+1, 8) area-weighted mean type probabilities of every instance, and (K+1,) their argmax
    type 1..8 (row 0, gingiva, is zero)."""
    k = int(inst.max()) + 1
    w = np.bincount(inst, weights=areas, minlength=k)
    mean = np.stack([np.bincount(inst, weights=areas * type_probs[:, t], minlength=k) for t in range(8)], 1)
    mean = mean / np.maximum(w, 1e-300)[:, None]
    mean[0] = 0.0
    types = mean.argmax(axis=1) + 1
    types[0] = 0
    return mean, types


def cut_in_two(mesh: Mesh, mask: np.ndarray, lam: float = STICKY_LAMBDA) -> tuple[np.ndarray, float]:
    """Eq. 13-15: two-way graph cut of the faces in ``mask`` along their breadth axis; the part
    (0/1) of each of them in index order, and the smaller part's share of their area.

    The faces in the outer ``_END`` of the axis at either end are held to their own tooth: the
    breadth test has already decided that these are two teeth, and without the constraint a
    cut costlier than the Eq. 14 data term it saves (large λ, coarse mesh) leaves them joined.
    """
    sub, faces = mesh.submesh(mask)
    centre, direction, length = breadth_axis(mesh, faces)
    p = split_probability(sub.face_centroids, centre, direction, length)
    unary = unary_from_probabilities(np.stack([p, 1.0 - p], axis=1))
    w = dihedral_weights(sub, lam)
    big = unary.sum() + w.sum() + 1.0
    end = np.abs(p - 0.5) >= 0.5 - _END
    unary[end & (p > 0.5), 1] = big
    unary[end & (p < 0.5), 0] = big
    part = binary_cut(unary, sub.face_adjacency, w)
    return part, float((np.bincount(part, weights=sub.face_areas, minlength=2) / sub.area).min())


def split_sticky(
    mesh: Mesh,
    inst: np.ndarray,
    types: np.ndarray,
    jaw: Jaw,
    breadth: dict[str, np.ndarray] | None = None,
    tau1: float = TAU1,
    lam: float = STICKY_LAMBDA,
    max_depth: int = 3,
) -> np.ndarray:
    """Split sticky teeth (section 4.4, appendix Eq. 13-15); returns new instance ids.

    ``inst`` (F,) instance ids (0 = gingiva), ``types`` (K+1,) the tooth type of each instance.
    An instance whose longest breadth exceeds ``tau1 ×`` the mean breadth of its type is cut in
    two (unless its smaller part holds under :data:`MIN_PART` of the area) and both parts are checked
    again, at most ``max_depth`` times. The result is renumbered as connected regions.
    """
    mean = (DEFAULT_BREADTH if breadth is None else breadth)[jaw]
    out = np.asarray(inst, dtype=np.int64).copy()
    todo = [(int(i), int(types[i]), 0) for i in range(1, int(out.max()) + 1)]
    while todo:
        i, t, depth = todo.pop()
        mask = out == i
        faces = np.flatnonzero(mask)
        if len(faces) < 8 or depth >= max_depth:
            continue
        if breadth_axis(mesh, faces)[2] <= tau1 * mean[t]:
            continue
        part, share = cut_in_two(mesh, mask, lam)
        if share < MIN_PART:
            continue
        new = int(out.max()) + 1
        out[faces[part == 1]] = new
        todo += [(i, t, depth + 1), (new, t, depth + 1)]
    return _components(mesh, out)


def segment_instances(
    mesh: Mesh,
    type_labels: np.ndarray,
    type_probs: np.ndarray,
    jaw: Jaw,
    breadth: dict[str, np.ndarray] | None = None,
    min_area: float = 5.0,
) -> np.ndarray:
    """(F,) tooth instance ids (0 = gingiva) from a type labelling (0 gingiva, 1..8) and (F, 8)
    type probabilities: :func:`tooth_instances`, then :func:`split_sticky` (the breadths of
    ``jaw``), slivers merged. ``mesh`` is in the canonical frame."""
    probs = np.asarray(type_probs, dtype=np.float64)
    inst = tooth_instances(mesh, type_labels, min_area)
    _, types = _instance_types(inst, probs, mesh.face_areas)
    return _merge_small(mesh, split_sticky(mesh, inst, types, jaw, breadth), min_area)


def fdi_probabilities(
    mesh: Mesh,
    fdi_labels: np.ndarray,
    tooth_prob: np.ndarray,
    type_probs: np.ndarray,
    jaw: Jaw,
    side_width: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Probabilities over the labels of a numbering, for label optimisation at full resolution.

    Returns ``classes`` (C,) = 0 and the FDI numbers in ``fdi_labels``, and (F, C) probabilities:
    gingiva ``1 - p_tooth``; tooth ``k`` of type t on side s ``p_tooth · p_type(t) · σ_s(x)``
    normalised over the teeth present, with ``σ_s`` a logistic step of width ``side_width`` mm
    across x = 0 (so the two central incisors share the midline).
    """
    lab = np.asarray(fdi_labels)
    classes = np.unique(np.concatenate([[0], lab[lab > 0]]))
    teeth = classes[1:]
    pt = np.clip(np.asarray(tooth_prob, dtype=np.float64).reshape(-1), 0.0, 1.0)
    x = mesh.face_centroids[:, 0] * left_sign(jaw)
    s_left = 1.0 / (1.0 + np.exp(-x / side_width))
    side = np.where(is_left(teeth)[None, :], s_left[:, None], 1.0 - s_left[:, None])
    q = np.asarray(type_probs, dtype=np.float64)[:, tooth_type(teeth) - 1] * side
    q = q / np.maximum(q.sum(axis=1, keepdims=True), 1e-300)
    return classes, np.concatenate([(1.0 - pt)[:, None], pt[:, None] * q], axis=1)


def arch_parameter(xy: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(K,) position of K tooth centroids along the arch: arc length (mm, from the −x end) of their
    nearest point on the parabola ``y = c0 + c1 x + c2 x²`` fitted to them (weighted least squares).
    A tooth pushed out of the arch (palatally, buccally) keeps its place between its neighbours,
    which an angle around a centre or the x order would not give it. Fewer than 3 teeth: x."""
    if len(xy) < 3:
        return xy[:, 0].astype(np.float64)
    sw = np.sqrt(np.asarray(weights, dtype=np.float64))
    coef = np.linalg.lstsq(np.c_[np.ones(len(xy)), xy[:, 0], xy[:, 0] ** 2] * sw[:, None], xy[:, 1] * sw, rcond=None)[0]
    xs = np.linspace(xy[:, 0].min() - 15.0, xy[:, 0].max() + 15.0, 2001)
    curve = np.c_[xs, coef[0] + coef[1] * xs + coef[2] * xs ** 2]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))]
    nearest = np.argmin(((xy[:, None, :] - curve[None]) ** 2).sum(-1), axis=1)
    return arc[nearest]


def arch_order(mesh: Mesh, inst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The instance ids of ``inst`` (F,) (0 = gingiva) in arch order (:func:`arch_parameter`, −x end
    first) and their (K, 3) area-weighted centroids."""
    inst = np.asarray(inst, dtype=np.int64)
    k = int(inst.max()) + 1 if inst.size else 1
    a, c = mesh.face_areas, mesh.face_centroids
    area = np.bincount(inst, weights=a, minlength=k)
    ids = np.flatnonzero(area > 0)
    ids = ids[ids > 0]
    w = np.maximum(area, 1e-300)
    cent = np.stack([np.bincount(inst, weights=a * c[:, d], minlength=k) / w for d in range(3)], axis=1)[ids]
    order = np.argsort(arch_parameter(cent[:, :2], area[ids]), kind="stable")
    return ids[order], cent[order]


def chain_tangents(xy: np.ndarray) -> np.ndarray:
    """(K, 2) unit mesiodistal direction of each of K arch-ordered tooth centroids (K, 2): from the
    previous to the next tooth (one-sided at the ends; +x for a single tooth)."""
    k = len(xy)
    if k < 2:
        return np.tile([1.0, 0.0], (k, 1))
    i = np.arange(k)
    md = xy[np.minimum(i + 1, k - 1)] - xy[np.maximum(i - 1, 0)]
    return md / np.maximum(np.linalg.norm(md, axis=1, keepdims=True), 1e-12)
