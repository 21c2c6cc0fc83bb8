"""From per-face tooth types to FDI-numbered teeth (paper sections 4.3.1, 4.4, appendix Eq. 13-15).

The inter-teeth network predicts one of 8 tooth types per tooth face; its label optimisation
(:class:`~toothseg.graphcut.LabelOptimizer`, λ = 100) gives a type labelling. This module turns
that into FDI numbers, on a mesh in the canonical frame (:mod:`toothseg.orient`):

1. :func:`tooth_instances`: connected regions of one type; slivers merge into a neighbour.
2. :func:`split_sticky`: a region whose longest breadth axis (PCA in the occlusal xy plane, the
   height axis left out) exceeds τ1 = 1.4 × the mean breadth of its type is split in two by a
   binary graph cut (Eq. 13-15, λ = 50), and the parts are checked again.
3. :func:`assign_fdi`: the teeth are ordered along the arch, split into the patient's right and
   left (x = 0 of the frame, the side :func:`toothseg.orient.left_sign` gives, and the type
   probabilities together) and on each side matched to types 1..8 by a monotone dynamic
   programme over their mean type probabilities, so that a missing tooth leaves a gap in the
   numbers instead of shifting its neighbours; a gap between two teeth costs a little
   (:data:`SKIP_PENALTY`), so that an unsure type network cannot invent one, and the midline
   falls where the two sides mirror each other best (:data:`SYMMETRY_MM`).

:func:`number_teeth` runs the three. :func:`fdi_probabilities` turns the two networks'
probabilities into probabilities over the FDI labels found, for the full-resolution stage.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .fdi import Jaw, fdi_from, is_left, jaw_of, tooth_type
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
    "arch_order",
    "SKIP_PENALTY",
    "GAP_MM",
    "SYMMETRY_MM",
    "match_types",
    "assign_fdi",
    "number_teeth",
    "fdi_probabilities",
]

#: mean longest breadth (mm) per tooth type 1..8 (index 0 unused) over the 130 scans of the shared
#: train split in the canonical frame (:func:`breadth_statistics`, measured by
#: ``benchmarks/bench_labelopt.py breadth``); the training means of section 4.4
DEFAULT_BREADTH: dict[str, np.ndarray] = {
    "upper": np.array([np.nan, 8.8, 7.6, 8.8, 9.7, 9.7, 11.9, 11.6, 10.4]),
    "lower": np.array([np.nan, 6.6, 6.9, 7.7, 8.3, 9.3, 11.4, 11.4, 10.3]),
}
#: log-cost of each tooth type skipped between two touching teeth of one side in
#: :func:`match_types`: a missing tooth with no space left for it is rarer than a type network that
#: sees a premolar as a molar. The cost falls linearly to zero as the two teeth's nearest faces move
#: :data:`GAP_MM` apart (the space a missing tooth leaves). Both tuned on the shared val split
#: (docs/RESULTS.md, "FDI numbering: the cost of a gap").
SKIP_PENALTY = -6.0
GAP_MM = 5.0
#: scale (mm) of the left/right symmetry term of :func:`assign_fdi`: two teeth of one type on the two
#: sides whose distances from the midline differ by this much cost log 2; tuned on the shared val
#: split with the gap cost above (docs/RESULTS.md, "FDI numbering"); 0 switches the term off
SYMMETRY_MM = 3.0
_FIRST = (None, 1, 2)  # typings tried per side in assign_fdi: free, or from a central or lateral incisor
TAU1 = 1.4  # section 4.4: split a tooth longer than 1.4 × the mean breadth of its type
STICKY_LAMBDA = 50.0  # appendix, Eq. 13
_MIN_PART = 0.2  # a split whose smaller part has less than this share of the area is rejected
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
    e = mesh.face_adjacency_edges
    length = np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1)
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


def _split_once(mesh: Mesh, mask: np.ndarray, lam: float) -> np.ndarray | None:
    """Eq. 13-15: two-way graph cut of the faces in ``mask`` along their breadth axis; the part
    (0/1) of each of them in index order, or None if the cut leaves one part nearly empty.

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
    share = np.bincount(part, weights=sub.face_areas, minlength=2) / sub.area
    return part if share.min() >= _MIN_PART else None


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
    two and both parts are checked again, at most ``max_depth`` times. The result is renumbered
    as connected regions.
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
        part = _split_once(mesh, mask, lam)
        if part is None:
            continue
        new = int(out.max()) + 1
        out[faces[part == 1]] = new
        todo += [(i, t, depth + 1), (new, t, depth + 1)]
    return _components(mesh, out)


def arch_order(mesh: Mesh, inst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K+1,) centroid x and signed arch angle of every instance (row 0 unused).

    The angle ``atan2(x, y - y0)`` is measured in the occlusal plane around (0, y0), y0 the middle
    of the teeth's y range, from +y (anterior): about 0 between the central incisors, growing in
    magnitude toward the molars, negative on the -x side.
    """
    cx, cy = _instance_centroids(mesh, inst).T
    teeth_y = mesh.face_centroids[inst > 0, 1]
    y0 = 0.5 * (teeth_y.min() + teeth_y.max()) if len(teeth_y) else 0.0
    return cx, np.arctan2(cx, cy - y0)


def _instance_centroids(mesh: Mesh, inst: np.ndarray) -> np.ndarray:
    """(K+1, 2) area-weighted occlusal-plane (xy) centroid of every instance (row 0 unused)."""
    k = int(inst.max()) + 1
    a = mesh.face_areas
    w = np.maximum(np.bincount(inst, weights=a, minlength=k), 1e-300)
    c = mesh.face_centroids
    return np.stack([np.bincount(inst, weights=a * c[:, d], minlength=k) / w for d in (0, 1)], axis=1)


def match_types(
    log_probs: np.ndarray,
    weights: np.ndarray | None = None,
    repeat_penalty: float = np.log(1e-3),
    skip_penalty: float | np.ndarray = 0.0,
    first: int | None = None,
) -> tuple[np.ndarray, float]:
    """Monotone assignment of tooth types to the teeth of one side, ordered from the midline.

    ``log_probs`` (K, 8): log mean type probability of each tooth; ``weights`` (K,) scale each
    tooth's terms (default 1). Returns (K,) types 1..8, non-decreasing, that maximise the
    weighted sum of log-probabilities, and that maximum. A type may be skipped between two teeth
    (a missing tooth) at ``weight × skip_penalty`` per skipped type (``skip_penalty`` (K,): per
    tooth, for a skip between it and the tooth before; free past the last tooth: a missing third
    molar) and repeated (one tooth in two pieces) at ``weight × repeat_penalty``, so
    a gap never shifts the numbers of the teeth behind it. ``first`` fixes the first tooth's type.
    """
    k = len(log_probs)
    if k == 0:
        return np.zeros(0, dtype=np.int64), 0.0
    w = np.ones(k) if weights is None else np.asarray(weights, dtype=np.float64)
    skip = np.broadcast_to(np.asarray(skip_penalty, dtype=np.float64), (k,))
    lp = log_probs * w[:, None]
    score = np.empty((k, 8))
    back = np.zeros((k, 8), dtype=np.int64)
    score[0] = lp[0] if first is None else np.where(np.arange(1, 9) == first, lp[0], -np.inf)
    gaps = np.arange(8)[None, :] - np.arange(8)[:, None] - 1.0  # types skipped from s (row) to t
    for i in range(1, k):
        prev = score[i - 1]
        move = np.where(gaps >= 0, prev[:, None] + w[i] * skip[i] * gaps, -np.inf)
        np.fill_diagonal(move, prev + w[i] * repeat_penalty)
        back[i] = np.argmax(move, axis=0)
        score[i] = move[back[i], np.arange(8)] + lp[i]
    types = np.empty(k, dtype=np.int64)
    types[-1] = int(np.argmax(score[-1]))
    for i in range(k - 1, 0, -1):
        types[i - 1] = back[i, types[i]]
    return types + 1, float(score[-1].max())


def assign_fdi(
    mesh: Mesh,
    inst: np.ndarray,
    type_probs: np.ndarray,
    jaw: Jaw,
    side_width: float = 2.0,
    p_min: float = 1e-6,
    skip_penalty: float = SKIP_PENALTY,
    gap_mm: float = GAP_MM,
    symmetry_mm: float = SYMMETRY_MM,
) -> np.ndarray:
    """(F,) FDI labels of tooth instances (``inst``, 0 = gingiva) from (F, 8) type probabilities.

    The instances are ordered along the arch (:func:`arch_order`); the arch is split into right
    and left between two consecutive instances, and each side is typed from the midline outward
    by :func:`match_types` (a skip between two neighbours costs ``skip_penalty`` scaled by
    :func:`_skip_costs`), each instance weighted by its area over the median instance area
    (at most 1), so that a fragment cannot push a whole tooth off its number. The split maximises
    the two sides' scores plus, for every tooth, the log-probability of its side under a logistic
    step of width ``side_width`` mm across x = 0 (left is the sign
    :func:`toothseg.orient.left_sign` gives), plus the two sides' mirror symmetry
    (:func:`_symmetry`, scale ``symmetry_mm``): the teeth of one type on the left and on the right
    lie about equally far from the midline, whatever teeth are missing, so a split one tooth off
    the midline pays for every type the two sides share. Each side's typing is the best one
    (:func:`match_types`) or the best starting from a central or a lateral incisor at the
    midline (:data:`_FIRST`), so that symmetry can also undo a one-sided shift of the type
    network's numbers. Type probabilities thus decide
    where the midline falls when the frame's x = 0 misses it by a few mm (as when one arch end
    lacks a molar); x decides between splits the types cannot tell apart.
    """
    probs = np.asarray(type_probs, dtype=np.float64)
    mean, _ = _instance_types(inst, probs, mesh.face_areas)
    cx, angle = arch_order(mesh, inst)
    sgn = left_sign(jaw)
    ids = np.arange(1, len(cx))
    ids = ids[np.argsort(sgn * angle[ids], kind="stable")]  # patient's right molars first
    logp = np.log(np.maximum(mean[ids], p_min))
    area = np.bincount(inst, weights=mesh.face_areas, minlength=len(cx))[ids]
    w = np.minimum(1.0, area / np.median(area)) if len(ids) else area
    cost = _skip_costs(mesh, inst, ids, skip_penalty, gap_mm)  # cost[j]: between ids[j-1] and ids[j]
    z = sgn * cx[ids] / side_width
    log_left, log_right = -np.logaddexp(0.0, -z), -np.logaddexp(0.0, z)
    xy = _instance_centroids(mesh, inst)[ids]
    best, c, t_right, t_left = -np.inf, 0, np.zeros(0, np.int64), np.zeros(0, np.int64)
    for split in range(len(ids) + 1):  # right = ids[:split], typed from the midline outward
        rights = [match_types(logp[:split][::-1], w[:split][::-1], first=f,
                              skip_penalty=np.append(0.0, cost[1:split][::-1])[:split]) for f in _FIRST]
        lefts = [match_types(logp[split:], w[split:], first=f, skip_penalty=np.append(0.0, cost[split + 1:]))
                 for f in _FIRST]
        base = (w[:split] * log_right[:split]).sum() + (w[split:] * log_left[split:]).sum()
        for (tr, sr), (tl, sl) in itertools.product(rights, lefts):
            total = base + sr + sl + _symmetry(xy, split, tr[::-1], tl, w, symmetry_mm)
            if total > best:
                best, c, t_right, t_left = total, split, tr, tl
    types = np.zeros(len(cx), dtype=np.int64)
    left = np.zeros(len(cx), dtype=bool)
    types[ids[:c][::-1]] = t_right
    types[ids[c:]] = t_left
    left[ids[c:]] = True
    return fdi_from(jaw, left[inst], np.where(inst > 0, types[inst], 0))


def _symmetry(xy: np.ndarray, c: int, t_right: np.ndarray, t_left: np.ndarray, w: np.ndarray, scale: float) -> float:
    """Log-likelihood that the two sides of split ``c`` mirror each other: for every type found on
    both sides, ``-log(1 + (Δ / scale)²)``, Δ the difference of their distances (mm) from the
    midline point (halfway between the two middle teeth), each weighted by the smaller of the two
    teeth's weights. ``xy`` (K, 2) centroids in arch order; ``t_right`` the types of ``ids[:c]``."""
    if not scale or c == 0 or c == len(xy):
        return 0.0
    d = np.linalg.norm(xy - 0.5 * (xy[c - 1] + xy[c]), axis=1)
    total = 0.0
    for t in np.intersect1d(t_right, t_left):
        r, l = np.flatnonzero(t_right == t), c + np.flatnonzero(t_left == t)
        delta = np.average(d[r], weights=w[r]) - np.average(d[l], weights=w[l])
        total -= min(w[r].max(), w[l].max()) * np.log1p((delta / scale) ** 2)
    return float(total)


def _skip_costs(mesh: Mesh, inst: np.ndarray, ids: np.ndarray, skip_penalty: float, gap_mm: float) -> np.ndarray:
    """(K,) cost of skipping a type between instances ``ids[j-1]`` and ``ids[j]`` (entry 0 unused):
    ``skip_penalty × max(0, 1 - d / gap_mm)``, d the distance (mm) between their nearest faces."""
    cost = np.zeros(len(ids))
    if not skip_penalty or len(ids) < 2:
        return cost
    c = mesh.face_centroids
    trees = {int(i): cKDTree(c[inst == i]) for i in ids}
    for j in range(1, len(ids)):
        d = trees[int(ids[j])].query(c[inst == ids[j - 1]])[0].min()
        cost[j] = skip_penalty * max(0.0, 1.0 - d / gap_mm)
    return cost


def number_teeth(
    mesh: Mesh,
    type_labels: np.ndarray,
    type_probs: np.ndarray,
    jaw: Jaw,
    breadth: dict[str, np.ndarray] | None = None,
    min_area: float = 5.0,
    skip_penalty: float = SKIP_PENALTY,
    gap_mm: float = GAP_MM,
    symmetry_mm: float = SYMMETRY_MM,
) -> np.ndarray:
    """(F,) FDI face labels from a type labelling (0 gingiva, 1..8) and (F, 8) type probabilities.

    Instances (:func:`tooth_instances`), sticky-teeth splitting (:func:`split_sticky`), then
    left/right and type matching (:func:`assign_fdi`). ``mesh`` is in the canonical frame.
    """
    probs = np.asarray(type_probs, dtype=np.float64)
    inst = tooth_instances(mesh, type_labels, min_area)
    _, types = _instance_types(inst, probs, mesh.face_areas)
    inst = _merge_small(mesh, split_sticky(mesh, inst, types, jaw, breadth), min_area)
    return assign_fdi(mesh, inst, probs, jaw, skip_penalty=skip_penalty, gap_mm=gap_mm, symmetry_mm=symmetry_mm)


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
