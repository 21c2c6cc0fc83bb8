"""Whole-arch FDI numbering: one probabilistic chain model of a jaw's teeth.

Follows ToothInstanceNet (van Nistelrooij et al., 3DTeethLand, Int Dent J 2025): the tooth
instances of a scan are ordered in one chain around the arch (:func:`arch_parameter`),
and each is given one of the jaw's 16 positions, strictly increasing along the chain, by Viterbi
decoding of a chain model whose parts are all learned from the ground-truth teeth of the train
split (:meth:`ArchModel.fit`), with every scan also counted mirrored (left and right swapped):

* **positions**: in canonical-x order, ``p = 0..15`` from the −x end to the +x end; position ``p``
  is tooth type ``8 − p`` (``p < 8``) or ``p − 7``; whether +x is the patient's left depends on the
  jaw (:func:`toothseg.fdi.left_sign`), so :func:`position_fdi` names them per jaw;
* **per tooth** (emission): its pooled type probabilities from the tooth-type network, a Gaussian
  over its size (mesiodistal and buccolingual breadth, crown height, √area) per jaw and tooth
  type, and a Gaussian over its centroid's x per jaw and position;
* **per step** (transition) from position ``s`` to ``t > s``: a Gaussian over the centroid offset
  (canonical xy) of the two teeth, learned per pair, skips included, so that the gap a missing
  tooth leaves has its own shape; and the prior that the teeth between them are missing
  (per-position presence rates). The teeth before the first and after the last instance are
  missing or outside the scan, priced by :attr:`ArchModel.end_weight` × their absence cost.

Every learned density is mixed with a broad outlier density (:attr:`ArchModel.outlier`), so that a
merged or cut tooth costs a bounded amount. :meth:`ArchModel.number` scores both jaws (the geometric
:class:`~toothseg.orient.JawDetector` as their prior), decodes the best numbering by Viterbi and the
per-tooth posteriors by forward–backward; the probability of the whole chosen numbering (jaw and
positions) is the scan's confidence; whether a person should review the scan is
:mod:`toothseg.doubt`'s to say, from it and the other signals of the numbering.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import reading
from .fdi import JAWS, Jaw, fdi_from, jaw_of, left_sign
from .io.atomic import write_text_atomic
from .mesh import Mesh
from .nets.predict import default_model_dir, model_file
from .crowns import MIRROR_CLASS, CrownClassifier, chain_tangents, crown_class, split_merged
from .teeth import arch_order, arch_parameter, segment_instances

__all__ = [
    "ARCH_FILE", "ABSENCE_FLOOR", "load_arch_model", "fit_arch_model", "number_teeth", "N_POS", "POS_TYPE",
    "position_fdi", "fdi_position", "TeethDescriptors",
    "arch_parameter", "describe_teeth", "Numbering", "ArchModel", "WEIGHTS",
]

#: the chain model's weights of its cues (:class:`ArchModel`), fitted by :class:`toothseg.fusion.WeightFit`
WEIGHTS = ("type_weight", "crown_weight", "size_weight", "place_weight", "gap_weight", "presence_weight",
           "end_weight", "jaw_weight")
#: the chain model's file in a model directory (beside the networks, :mod:`toothseg.nets.predict`)
ARCH_FILE = "arch.json"
N_POS = 16
#: tooth type 1..8 of each of the 16 chain positions (−x end first)
POS_TYPE = np.r_[np.arange(8, 0, -1), np.arange(1, 9)]
_MAX_STEP = 5  # learned offset densities for steps of up to 4 skipped teeth; longer ones composed
#: variance (mm²) added to every learned size covariance: patients differ more than any one source shows
_SIZE_FLOOR = 0.5
#: Gaussians per tooth type in the size density: a second mode holds e.g. the deciduous second
#: molars (molar-sized) that sit where the second premolars will, labelled as those
_SIZE_MODES = 2
#: spread (mm) of the centroid offset between two pieces of one tooth (a repeated position)
_REPEAT_MM = 3.0
#: a chain of at most this many teeth may be a partial arch (a quadrant, a segment): it is also
#: scored as one (:meth:`ArchModel._partial_chain`), with this prior probability, in this many
#: in-plane rotations of its frame
_PARTIAL_MAX_TEETH = 10
_PARTIAL_PRIOR = 0.2
_PARTIAL_TURNS = 12
#: the least prior probability (per tooth type 1..8, index 0 unused) that a tooth is missing, where a
#: train split of mostly complete arches says less: premolars are the teeth orthodontists extract
#: (about 28 % of the patients of a university clinic in 1993, nearly always premolars: Proffit,
#: Angle Orthod 1994;64:407-414), and the second premolars and upper lateral incisors those most
#: often congenitally missing (3.0 % lower and 1.5 % upper second premolars, 1.7 % upper lateral
#: incisors: Polder et al., Community Dent Oral Epidemiol 2004;32:217-226); second molars are
#: rarely either, so they keep the train split's rate
ABSENCE_FLOOR = (0.0, 0.0, 0.02, 0.0, 0.06, 0.05, 0.0, 0.0, 0.0)


def position_fdi(jaw: Jaw) -> np.ndarray:
    """(16,) FDI number of each chain position of ``jaw`` (−x end first)."""
    plus_is_left = left_sign(jaw) > 0
    return fdi_from(jaw, (np.arange(N_POS) >= 8) == plus_is_left, POS_TYPE)


def fdi_position(jaw: Jaw, fdi: np.ndarray) -> np.ndarray:
    """Chain position of FDI numbers of ``jaw`` (−1 for gingiva or the other jaw's numbers)."""
    lut = np.full(100, -1, dtype=np.int64)
    lut[position_fdi(jaw)] = np.arange(N_POS)
    return lut[np.clip(np.asarray(fdi, dtype=np.int64), 0, 99)]


@dataclass
class TeethDescriptors:
    """What the chain model sees of K tooth instances, in arch order (−x end first).

    ``ids`` (K,) instance ids; ``centroid`` (K, 3) area-weighted, canonical frame; ``size`` (K, 4)
    mesiodistal and buccolingual breadth, crown height (mm) and √area; ``type_prob`` (K, 8)
    area-weighted mean type probabilities; ``weight`` (K,) area over the median instance area,
    at most 1 (a fragment's evidence counts less); ``crown_prob`` (K, 33) the crown network's class
    probabilities (:data:`toothseg.crowns.CROWN_FDI`) in frames whose x runs along the chain, and
    ``crown_prob_rev`` in frames whose x runs against it (for the chain read from its other end,
    as a partial arch may be), or None."""

    ids: np.ndarray
    centroid: np.ndarray
    size: np.ndarray
    type_prob: np.ndarray
    weight: np.ndarray
    crown_prob: np.ndarray | None = None
    crown_prob_rev: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def reversed(self) -> "TeethDescriptors":
        """The chain read from its other end (the same teeth and places)."""
        rev = (None if p is None else p[::-1] for p in (self.crown_prob_rev, self.crown_prob))
        return TeethDescriptors(self.ids[::-1], self.centroid[::-1], self.size[::-1], self.type_prob[::-1],
                                self.weight[::-1], *rev)

    def mirrored(self) -> "TeethDescriptors":
        """Left and right swapped: x negated, the chain reversed, the crowns' sides swapped."""
        c = self.centroid[::-1] * np.array([-1.0, 1.0, 1.0])
        crown = (None if p is None else p[::-1][:, MIRROR_CLASS] for p in (self.crown_prob, self.crown_prob_rev))
        return TeethDescriptors(self.ids[::-1], c, self.size[::-1], self.type_prob[::-1], self.weight[::-1], *crown)


def describe_teeth(mesh: Mesh, inst: np.ndarray, type_probs: np.ndarray | None = None,
                   crowns: CrownClassifier | None = None) -> TeethDescriptors:
    """Descriptors of the instances ``inst`` (F,) (0 = gingiva) of a canonical-frame mesh.

    The mesiodistal direction of a tooth is the chain's direction through it (from the previous
    to the next tooth's centroid), the buccolingual one its perpendicular in the occlusal plane;
    breadths and height are extents of the face centroids. ``type_probs`` (F, 8) may be None
    (ground truth: uniform); with ``crowns``, each instance is also read by the crown network."""
    inst = np.asarray(inst, dtype=np.int64)
    k = int(inst.max()) + 1 if inst.size else 1
    a = mesh.face_areas
    area = np.bincount(inst, weights=a, minlength=k)
    ids, cent = arch_order(mesh, inst)
    w = np.maximum(area, 1e-300)
    if type_probs is None:
        tp = np.full((len(ids), 8), 1.0 / 8)
    else:
        p = np.asarray(type_probs, dtype=np.float64)
        tp = np.stack([np.bincount(inst, weights=a * p[:, t], minlength=k) for t in range(8)], 1)[ids] / w[ids, None]
    c = mesh.face_centroids
    size = np.zeros((len(ids), 4))
    for j, (i, md) in enumerate(zip(ids, chain_tangents(cent[:, :2]))):
        pts = c[inst == i]
        u, v = pts[:, :2] @ md, pts[:, :2] @ np.array([-md[1], md[0]])
        size[j] = [np.ptp(u), np.ptp(v), np.ptp(pts[:, 2]), np.sqrt(area[i])]
    med = np.median(area[ids]) if len(ids) else 1.0
    crown = rev = None
    if crowns is not None and len(ids):
        tangents = chain_tangents(cent[:, :2])
        crown = crowns.predict_proba(mesh, inst, ids, cent, tangents)
        if len(ids) <= _PARTIAL_MAX_TEETH:  # a partial arch's chain may run either way
            rev = crowns.predict_proba(mesh, inst, ids, cent, -tangents)
    return TeethDescriptors(ids, cent, size, tp, np.minimum(1.0, area[ids] / med), crown, rev)


def logsumexp(a, axis: int | None = None, keepdims: bool = False) -> np.ndarray | float:
    """log Σ exp(a) over ``axis`` (all: None), stable; −inf where every term is −inf. What
    :func:`scipy.special.logsumexp` gives, without its per-call overhead (the chain calls it per step)."""
    a = np.asarray(a, dtype=np.float64)
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    if not keepdims:
        out = np.squeeze(out, axis=axis) if axis is not None else out.reshape(())
    return out if out.ndim else float(out)


def _gauss_logpdf(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(x; mean, cov) over the last axis (x (..., d), mean (..., d), cov (..., d, d))."""
    d = x.shape[-1]
    diff = x - mean
    sol = np.linalg.solve(cov, diff[..., None])[..., 0]
    _, logdet = np.linalg.slogdet(cov)
    return -0.5 * ((diff * sol).sum(-1) + logdet + d * np.log(2 * np.pi))


def _fit_mixture(x: np.ndarray, modes: int, floor: float, iters: int = 100) -> tuple[np.ndarray, ...]:
    """Gaussian mixture of (N, d) samples by EM, started from quantiles of their first principal
    component (deterministic); ``floor`` added to every covariance's diagonal. Returns (C,)
    weights, (C, d) means, (C, d, d) covariances."""
    n, d = x.shape
    u = (x - x.mean(0)) @ np.linalg.eigh(np.cov(x.T))[1][:, -1]
    resp = np.stack([(np.argsort(np.argsort(u)) * modes // n) == c for c in range(modes)], 1).astype(np.float64)
    for _ in range(iters):
        nk = resp.sum(0) + 1e-9
        w, mean = nk / n, (resp.T @ x) / nk[:, None]
        diff = x[None] - mean[:, None]
        cov = np.einsum("cn,cni,cnj->cij", resp.T, diff, diff) / nk[:, None, None] + floor * np.eye(d)
        logp = _gauss_logpdf(x[:, None, :], mean[None], cov[None]) + np.log(w)[None]
        resp = np.exp(logp - logsumexp(logp, axis=1, keepdims=True))
    return w, mean, cov


def _robust(logpdf: np.ndarray, outlier: float, log_floor: float) -> np.ndarray:
    """log((1 − η) N + η · floor): a learned density mixed with a broad outlier density."""
    return np.logaddexp(np.log1p(-outlier) + logpdf, np.log(outlier) + log_floor)


@dataclass
class Numbering:
    """Result of :meth:`ArchModel.number`: ``labels`` (F,) FDI per face, the ``jaw`` and
    ``p_jaw`` its probability, ``tooth_fdi`` / ``tooth_confidence`` per instance (arch order; the
    posterior of its number), ``confidence`` the probability of the whole numbering, ``ids`` the
    instances (arch order) and ``evidence`` what the model saw of them
    (:class:`TeethDescriptors`, for :func:`toothseg.doubt.scan_signals`); ``size_doubt`` the largest
    log-ratio, over the instances, of the size density at the best position for its size to that at
    the position chosen (a tooth whose widths fit another number better)."""

    labels: np.ndarray
    jaw: Jaw
    p_jaw: float
    tooth_fdi: np.ndarray
    tooth_confidence: np.ndarray
    confidence: float
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    evidence: TeethDescriptors | None = None
    size_doubt: float = 0.0

    def per_fdi(self) -> dict[int, float]:
        """FDI number → confidence (the lowest, if two instances share the number)."""
        out: dict[int, float] = {}
        for f, c in zip(self.tooth_fdi.tolist(), self.tooth_confidence.tolist()):
            out[f] = min(c, out.get(f, 1.0))
        return out


class ArchModel:
    """The whole-arch chain model (module docstring): fit on ground truth, number instances.

    Parameters
    ----------
    outlier : weight η of the broad density mixed into every learned one.
    repeat : log-cost of two consecutive instances at one position (one tooth in two pieces).
    end_weight : share of the missing-tooth cost charged for the positions before the first and
        after the last instance (0: a scan may stop anywhere, as a partial arch does).
    type_weight : weight of the type network's log-probabilities against the geometric terms.
    crown_weight : weight of the crown network's log-probabilities (:mod:`toothseg.crowns`).
    size_weight, place_weight : weights of an instance's size density and of its place along the
        arch (the x prior of its position).
    gap_weight : weight of the offset density between consecutive instances (the gaps' geometry).
    presence_weight : weight of the presence prior (the cost of the positions skipped as missing).
    jaw_weight : weight of the geometric jaw prior's log-odds.
    shrink : pseudo-count pulling each learned covariance toward its pooled (or composed) prior.
    p_min : floor of the pooled type probabilities.
    shift_sd : the least prior spread (mm) of the arch's shift in x (the frame's x = 0 off the midline).
    absence_floor : per tooth type (index 1..8), the least probability that it is missing
        (:data:`ABSENCE_FLOOR`), applied when fitting.
    temperature : every log-density is divided by it before decoding: the model counts its cues
        as independent and is overconfident; a temperature fitted on held-out scans
        (``benchmarks/crowns.py --calibrate``) makes its posteriors mean what they say.
    """

    def __init__(self, outlier: float = 0.02, repeat: float = np.log(1e-3), end_weight: float = 0.5,
                 type_weight: float = 1.0, crown_weight: float = 2.0, shrink: float = 5.0, p_min: float = 1e-4, shift_sd: float = 3.0,
                 absence_floor: Sequence[float] = ABSENCE_FLOOR, temperature: float = 1.0, size_weight: float = 1.0,
                 place_weight: float = 1.0, gap_weight: float = 1.0, presence_weight: float = 1.0,
                 jaw_weight: float = 1.0) -> None:
        self.outlier = outlier
        self.repeat = repeat
        self.end_weight = end_weight
        self.type_weight = type_weight
        self.crown_weight = crown_weight
        self.shrink = shrink
        self.p_min = p_min
        self.shift_sd = shift_sd
        self.absence_floor = tuple(float(f) for f in absence_floor)
        self.temperature = temperature
        self.size_weight = size_weight
        self.place_weight = place_weight
        self.gap_weight = gap_weight
        self.presence_weight = presence_weight
        self.jaw_weight = jaw_weight
        self.stats_: dict[str, dict[str, np.ndarray]] = {}

    # ------------------------------------------------------------------ learning
    def fit(self, scans) -> "ArchModel":
        """Learn the densities from ``(canonical mesh, FDI face labels)`` pairs (ground truth),
        each scan counted as it is and mirrored."""
        chains: dict[str, list[tuple[np.ndarray, TeethDescriptors]]] = {j: [] for j in JAWS}
        for mesh, labels in scans:
            lab = np.asarray(labels, dtype=np.int64)
            jaw = jaw_of(lab)
            if jaw is None:
                continue
            d = describe_teeth(mesh, np.where(lab > 0, lab, 0))
            pos = fdi_position(jaw, d.ids)
            order = np.argsort(pos, kind="stable")
            d = replace(d, ids=d.ids[order], centroid=d.centroid[order], size=d.size[order],
                        type_prob=d.type_prob[order], weight=d.weight[order])
            pos = pos[order]
            chains[jaw] += [(pos, d), (N_POS - 1 - pos[::-1], d.mirrored())]
        self.stats_ = {j: self._fit_jaw(chains[j]) for j in JAWS if chains[j]}
        return self

    def _fit_jaw(self, chains: list[tuple[np.ndarray, TeethDescriptors]]) -> dict[str, np.ndarray]:
        k = self.shrink
        pos = np.concatenate([p for p, _ in chains])
        size = np.concatenate([d.size for _, d in chains])
        x = np.concatenate([d.centroid[:, 0] for _, d in chains])
        types = POS_TYPE[pos]
        type_mean = np.array([size[types == t].mean(0) if (types == t).any() else np.zeros(4) for t in range(9)])
        pooled = np.cov((size - type_mean[types]).T) + 1e-3 * np.eye(4)  # within-type covariance
        size_w = np.full((9, _SIZE_MODES), 1.0 / _SIZE_MODES)
        size_mean = np.zeros((9, _SIZE_MODES, 4))
        size_cov = np.tile(pooled + _SIZE_FLOOR * np.eye(4), (9, _SIZE_MODES, 1, 1))
        for t in range(1, 9):
            s = size[types == t]
            if len(s) >= 10 * _SIZE_MODES:
                size_w[t], size_mean[t], size_cov[t] = _fit_mixture(s, _SIZE_MODES, _SIZE_FLOOR)
            elif len(s):
                size_mean[t] = s.mean(0)
        x_mean = np.array([x[pos == p].mean() if (pos == p).any() else 0.0 for p in range(N_POS)])
        # each scan's arch: x ≈ scale · x_mean + shift (least squares); what is left is the tooth's own
        fits = [np.linalg.lstsq(np.c_[x_mean[p], np.ones(len(p))], d.centroid[:, 0], rcond=None)[0]
                for p, d in chains if len(p) > 2]
        scale, shift = np.clip(np.array(fits), [0.8, -9.0], [1.2, 9.0]).T
        resid = np.concatenate([d.centroid[:, 0] - (a * x_mean[p] + b) for (p, d), a, b in
                                zip([c for c in chains if len(c[0]) > 2], scale, shift)])
        pos3 = np.concatenate([p for p, _ in chains if len(p) > 2])
        x_var = np.array([resid[pos3 == p].var() + 0.25 if (pos3 == p).sum() > 1 else 25.0 for p in range(N_POS)])
        n_scans = len(chains)
        present = np.array([(pos == p).sum() for p in range(N_POS)]) / n_scans
        present = np.minimum(np.clip(present, 0.01, 0.99), 1.0 - np.asarray(self.absence_floor)[POS_TYPE])
        # offsets between consecutive present teeth, per (s, t)
        off: dict[tuple[int, int], list[np.ndarray]] = {}
        for p, d in chains:
            for a in range(len(p) - 1):
                if p[a + 1] > p[a]:
                    off.setdefault((int(p[a]), int(p[a + 1])), []).append(d.centroid[a + 1, :2] - d.centroid[a, :2])
        om = np.zeros((N_POS, N_POS, 2))
        oc = np.tile(25.0 * np.eye(2), (N_POS, N_POS, 1, 1))
        have = np.zeros((N_POS, N_POS), dtype=bool)
        for (s, t), v in off.items():
            if t == s + 1 and len(v) > 2:
                v = np.asarray(v)
                om[s, t], oc[s, t] = v.mean(0), np.cov(v.T, bias=True) + 0.25 * np.eye(2)
                have[s, t] = True
        for step in range(2, N_POS):  # a skip: composed from the steps it spans, then learned where seen
            for s in range(N_POS - step):
                t = s + step
                m0 = om[s, t - 1] + om[t - 1, t]
                c0 = oc[s, t - 1] + oc[t - 1, t]
                v = np.asarray(off.get((s, t), []))
                if step < _MAX_STEP and len(v) > 1:
                    n = len(v)
                    m0 = (n * v.mean(0) + k * m0) / (n + k)
                    c0 = (n * np.cov(v.T, bias=True) + k * c0) / (n + k) + 0.25 * np.eye(2)
                om[s, t], oc[s, t] = m0, c0
        return {"size_weight": size_w, "size_mean": size_mean, "size_cov": size_cov, "x_mean": x_mean, "x_var": x_var,
                "arch_sd": np.array([max(scale.std(), 0.02), max(shift.std(), 0.5)]),
                "present": present, "offset_mean": om, "offset_cov": oc}

    # ------------------------------------------------------------------ scoring
    def _arch_grid(self, st: dict[str, np.ndarray], partial: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The arch hypotheses: (G,) scale and (G,) shift (mm) of the mean arch's x, and their
        normalised log-prior: Gaussian, the scale with the spread seen in training, the shift with
        that or :attr:`shift_sd`, whichever is wider (a user's frame may miss the midline more);
        for a ``partial`` arch (its frame centred on the part scanned) any shift within ±30 mm."""
        if partial:
            b = np.arange(-30.0, 30.01, 2.0)
            return np.ones_like(b), b, np.full(len(b), -np.log(len(b)))
        sd_scale, sd_shift = st["arch_sd"]
        a, b = np.meshgrid(1.0 + 2.0 * sd_scale * np.linspace(-1, 1, 5), np.arange(-9.0, 9.01, 1.0), indexing="ij")
        a, b = a.ravel(), b.ravel()
        sd_b = max(sd_shift, self.shift_sd)
        lp = -0.5 * (((a - 1.0) / sd_scale) ** 2 + (b / sd_b) ** 2)
        return a, b, lp - logsumexp(lp)

    def size_logpdf(self, d: TeethDescriptors, st: dict[str, np.ndarray]) -> np.ndarray:
        """(K, 16) log-density of each instance's size (breadths, height, √area) at each position
        (the size mixture of the position's tooth type, made robust)."""
        t = POS_TYPE
        ls = _gauss_logpdf(d.size[:, None, None, :], st["size_mean"][t][None], st["size_cov"][t][None])
        return _robust(logsumexp(ls + np.log(st["size_weight"][t])[None], axis=-1), self.outlier, np.log(1e-4))

    def _emissions(self, d: TeethDescriptors, st: dict[str, np.ndarray], jaw: Jaw, scale: np.ndarray,
                   shift: np.ndarray) -> np.ndarray:
        """(G, K, 16) log-likelihood of each instance at each position, per arch hypothesis: its
        pooled face types, its crown's class (the position's FDI number of ``jaw``), size and place."""
        t = POS_TYPE
        lt = np.log(np.maximum(d.type_prob[:, t - 1], self.p_min)) * self.type_weight
        if d.crown_prob is not None:
            lt = lt + np.log(np.maximum(d.crown_prob[:, crown_class(position_fdi(jaw))], self.p_min)) * self.crown_weight
        ls = self.size_logpdf(d, st)
        mu = scale[:, None, None] * st["x_mean"][None, None] + shift[:, None, None]
        lx = -0.5 * ((d.centroid[None, :, :1] - mu) ** 2 / st["x_var"] + np.log(2 * np.pi * st["x_var"]))
        lx = _robust(lx, self.outlier, np.log(1.0 / 60.0))
        return d.weight[None, :, None] * (lt + self.size_weight * ls)[None] + d.weight[None, :, None] * self.place_weight * lx

    def _transitions(self, d: TeethDescriptors, st: dict[str, np.ndarray]) -> np.ndarray:
        """(K−1, 16, 16) log-cost of consecutive instances at positions (s, t): the offset density
        and the missing-teeth prior for t > s; for t = s (one tooth in two pieces) :attr:`repeat`
        and an offset within :data:`_REPEAT_MM` of zero; −inf for t < s."""
        k = len(d)
        if k < 2:
            return np.zeros((0, N_POS, N_POS))
        lq = np.log1p(-st["present"])
        cum = np.r_[0.0, np.cumsum(lq)]  # cum[t] - cum[s+1]: absent cost of positions s+1..t-1
        s_idx, t_idx = np.meshgrid(np.arange(N_POS), np.arange(N_POS), indexing="ij")
        absent = cum[np.maximum(t_idx, s_idx + 1)] - cum[np.minimum(s_idx + 1, t_idx)]
        missing = np.where(t_idx > s_idx, absent + np.log(st["present"])[None, :], 0.0)
        off = (d.centroid[1:, :2] - d.centroid[:-1, :2])[:, None, None, :]
        lo = _gauss_logpdf(off, st["offset_mean"][None], st["offset_cov"][None])
        lo = _robust(lo, self.outlier, np.log(1.0 / 1600.0))
        w = np.minimum(d.weight[1:], d.weight[:-1])[:, None, None]
        out = np.where(t_idx > s_idx, self.gap_weight * w * lo + self.presence_weight * missing, -np.inf)
        diag = np.arange(N_POS)
        near = _gauss_logpdf(off[:, 0, 0], np.zeros(2), _REPEAT_MM ** 2 * np.eye(2))  # two pieces lie close
        out[:, diag, diag] = self.repeat + _robust(near, self.outlier, np.log(1.0 / 1600.0))[:, None]
        return out

    def _ends(self, st: dict[str, np.ndarray], partial: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(16,) log-prior of the first and of the last position: the positions outside absent
        (free on a ``partial`` arch: they were not scanned)."""
        lq = np.log1p(-st["present"]) * (0.0 if partial else self.end_weight * self.presence_weight)
        cum = np.r_[0.0, np.cumsum(lq)]
        return cum[:-1], cum[-1] - cum[1:]

    def _chain(self, d: TeethDescriptors, jaw: Jaw,
               partial: bool = False) -> tuple[np.ndarray, float, np.ndarray, float]:
        """Viterbi positions (K,), the log-probability of them with the observations, the
        forward–backward posteriors (K, 16) and the log-evidence, the arch hypotheses
        (:meth:`_arch_grid`) summed out (the Viterbi path is that of the best hypothesis)."""
        st = self.stats_[jaw]
        inv = 1.0 / self.temperature  # tempering keeps the Viterbi path and calibrates the posteriors
        scale, shift, lp = self._arch_grid(st, partial)
        lp = lp * inv
        em = self._emissions(d, st, jaw, scale, shift) * inv  # (G, K, 16)
        tr = self._transitions(d, st) * inv
        start, end = (e * inv for e in self._ends(st, partial))
        k, g = len(d), len(scale)
        v = lp[:, None] + start + em[:, 0]
        fw = [v.copy()]
        back = np.zeros((k, g, N_POS), dtype=np.int64)
        for i in range(1, k):
            m = v[:, :, None] + tr[i - 1][None]
            back[i] = m.argmax(1)
            v = m.max(1) + em[:, i]
            fw.append(logsumexp(fw[-1][:, :, None] + tr[i - 1][None], axis=1) + em[:, i])
        v = v + end
        best = np.unravel_index(int(v.argmax()), v.shape)
        path = np.empty(k, dtype=np.int64)
        path[-1] = best[1]
        for i in range(k - 1, 0, -1):
            path[i - 1] = back[i, best[0], path[i]]
        bw = [np.broadcast_to(end, (g, N_POS))]
        for i in range(k - 1, 0, -1):
            bw.append(logsumexp(tr[i - 1][None] + (em[:, i] + bw[-1])[:, None, :], axis=2))
        fwa, bwa = np.stack(fw, 1), np.stack(bw[::-1], 1)  # (G, K, 16)
        log_z = float(logsumexp(fwa[:, -1] + end))
        post = np.exp(logsumexp(fwa + bwa, axis=0) - log_z)
        steps = tr[np.arange(k - 1), path[:-1], path[1:]].sum() if k > 1 else 0.0
        joint = lp + start[path[0]] + em[:, np.arange(k), path].sum(1) + steps + end[path[-1]]
        return path, float(logsumexp(joint)), post, log_z

    def _partial_chain(self, d: TeethDescriptors, jaw: Jaw) -> tuple[np.ndarray, float, np.ndarray, float]:
        """:meth:`_chain` of a partial arch, whose canonical frame says little about where the part
        lies on the arch: every in-plane rotation (:data:`_PARTIAL_TURNS`) and both chain directions,
        equally likely a priori, summed out; the path of the best one."""
        runs = []
        for angle in np.arange(_PARTIAL_TURNS) * 2 * np.pi / _PARTIAL_TURNS:
            c, si = np.cos(angle), np.sin(angle)
            cent = d.centroid @ np.array([[c, si, 0.0], [-si, c, 0.0], [0.0, 0.0, 1.0]])
            turned = replace(d, centroid=cent)
            path, joint, post, log_z = self._chain(turned, jaw, partial=True)
            runs.append((path, joint, post, log_z))
            path, joint, post, log_z = self._chain(turned.reversed(), jaw, partial=True)
            runs.append((path[::-1], joint, post[::-1], log_z))
        n = np.log(len(runs))
        log_zs = np.array([r[3] for r in runs]) - n
        log_z = float(logsumexp(log_zs))
        best = max(range(len(runs)), key=lambda i: runs[i][1])
        post = sum(np.exp(z - log_z) * r[2] for z, r in zip(log_zs, runs))
        return runs[best][0], runs[best][1] - n, post, log_z

    def _score(self, d: TeethDescriptors, jaw: Jaw, log_prior: float = 0.0,
               log_prior_partial: float = 0.0) -> tuple[np.ndarray, float, np.ndarray, float]:
        """:meth:`_chain` of a whole arch or, for at most :data:`_PARTIAL_MAX_TEETH` teeth, of a
        whole or a partial arch (prior :data:`_PARTIAL_PRIOR`), whichever the evidence favours;
        the evidence sums both. ``log_prior`` / ``log_prior_partial``: the log prior of ``jaw`` under
        the whole-arch and under the partial reading (:meth:`jaw_scores`)."""
        full = self._chain(d, jaw)
        if len(d) > _PARTIAL_MAX_TEETH:
            return full[0], full[1] + log_prior, full[2], full[3] + log_prior
        part = self._partial_chain(d, jaw)
        lf, lp = np.log1p(-_PARTIAL_PRIOR) + log_prior, np.log(_PARTIAL_PRIOR) + log_prior_partial
        log_z = float(np.logaddexp(lf + full[3], lp + part[3]))
        w = np.exp(lp + part[3] - log_z)
        path, joint = (part[0], lp + part[1]) if lp + part[1] > lf + full[1] else (full[0], lf + full[1])
        return path, joint, (1 - w) * full[2] + w * part[2], log_z

    def jaw_scores(self, d: TeethDescriptors, p_upper: float | None = None,
                   jaws: tuple[Jaw, ...] = JAWS) -> dict[Jaw, tuple[np.ndarray, float, np.ndarray, float]]:
        """:meth:`_score` of each of ``jaws``: path, its joint log-probability, per-instance posteriors,
        and the log-evidence, whose softmax over the jaws is the jaw's posterior. With both jaws open,
        the geometric prior ``p_upper`` (None: ½) at weight :attr:`jaw_weight` weighs the whole-arch
        reading only: its cues (the palate inside the arch, the arch's shape) are a whole arch's, so a
        partial arch's jaw is told by its teeth (prior ½). One jaw (given): no prior either way."""
        if len(jaws) == 1:
            return {jaws[0]: self._score(d, jaws[0])}
        pu = 0.5 if p_upper is None else float(np.clip(p_upper, 1e-6, 1 - 1e-6))
        return {j: self._score(d, j, self.jaw_weight * float(np.log(pu if j == "upper" else 1 - pu)), np.log(0.5))
                for j in jaws}

    def number(self, mesh: Mesh, inst: np.ndarray, type_probs: np.ndarray, jaw_prior: float | None = None,
               jaw: Jaw | None = None, crowns: CrownClassifier | None = None) -> Numbering:
        """Number the instances ``inst`` (F,) of a canonical-frame mesh from (F, 8) type
        probabilities and, with ``crowns``, the crown network's reading of each instance: both
        jaws scored (``jaw_prior`` = P(upper) from the geometry, default 0.5) unless ``jaw`` is given."""
        d = describe_teeth(mesh, inst, type_probs, crowns)
        if len(d) == 0:
            j = jaw or ("upper" if (jaw_prior or 0.5) >= 0.5 else "lower")
            return Numbering(np.zeros(mesh.n_faces, np.int64), j, 1.0, np.zeros(0, np.int64), np.zeros(0), 1.0)
        res = self.jaw_scores(d, jaw_prior, (jaw,) if jaw is not None else JAWS)
        jaws = tuple(res)
        log_post = {j: res[j][3] for j in jaws}
        norm = logsumexp(list(log_post.values()))
        best = max(jaws, key=lambda j: log_post[j])
        path, vit, post, log_z = res[best]
        p_jaw = float(np.exp(log_post[best] - norm))
        conf = p_jaw * float(np.exp(vit - log_z))
        fdi = position_fdi(best)[path]
        lut = np.zeros(int(np.asarray(inst).max()) + 1, dtype=np.int64)
        lut[d.ids] = fdi
        ls = self.size_logpdf(d, self.stats_[best])
        size_doubt = float(np.max(ls.max(1) - ls[np.arange(len(d)), path]))
        return Numbering(lut[np.asarray(inst, dtype=np.int64)], best, p_jaw, fdi,
                         np.clip(post[np.arange(len(d)), path] * p_jaw, 0.0, 1.0), conf, d.ids, d, size_doubt)

    # ------------------------------------------------------------------ storage
    def params(self) -> dict:
        return {"outlier": self.outlier, "repeat": self.repeat, "end_weight": self.end_weight,
                "type_weight": self.type_weight, "crown_weight": self.crown_weight, "shrink": self.shrink,
                "p_min": self.p_min, "shift_sd": self.shift_sd,
                "absence_floor": list(self.absence_floor),
                "temperature": self.temperature} | {k: getattr(self, k) for k in WEIGHTS}

    def save(self, path: str | Path) -> Path:
        """Write parameters and learned statistics as JSON."""
        doc = {"params": self.params(),
               "stats": {j: {k: v.tolist() for k, v in s.items()} for j, s in self.stats_.items()}}
        write_text_atomic(path, json.dumps(doc))
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> "ArchModel":
        doc = json.loads(Path(path).read_text())
        m = cls(**doc["params"])
        m.stats_ = {j: {k: np.asarray(v, dtype=np.float64) for k, v in s.items()} for j, s in doc["stats"].items()}
        return m


def load_arch_model(model: str | Path | None = None) -> ArchModel:
    """The chain model of a model directory (``ARCH_FILE``), or of a bundled model by name
    (default: the bundled default model); a directory without one gets the bundled default's."""
    f = model_file(model, ARCH_FILE) or default_model_dir() / ARCH_FILE
    with reading(f):
        return ArchModel.load(f)


def fit_arch_model(data: str | Path | Sequence[str | Path], split: str = "train",
                   sources: list[str] | None = None, atypical: bool = False, seed: int = 0) -> ArchModel:
    """:meth:`ArchModel.fit` on the ground truth of one split of one or more data folders (shared
    data, reviewed folders: :class:`toothseg.data.SharedDataset`; each scan in its canonical frame,
    :func:`toothseg.orient.canonical_frame`), optionally of some sources only; with ``atypical``, each
    scan's atypical variant too (:class:`toothseg.nets.meshaug.Atypical`: closed extraction spaces,
    missing teeth), as the face networks see them with ``--augment atypical``."""
    from rich.progress import track

    from .data import SharedDataset
    from .nets.meshaug import Atypical, variant_rng
    from .orient import canonical_frame

    def scans(item):
        yield canonical_frame(item.mesh).apply(item.mesh), item.labels
        if atypical:
            mesh, labels = Atypical()(item.mesh, np.asarray(item.labels, np.int64), variant_rng(seed, "atypical", item.name))
            yield canonical_frame(mesh).apply(mesh), labels

    ds = SharedDataset(data, split=split, source=sources)
    return ArchModel().fit(s for it in track(ds, description=f"arch model ({split})", total=len(ds), transient=True)
                           for s in scans(it))


def number_teeth(model: ArchModel, mesh: Mesh, type_labels: np.ndarray, type_probs: np.ndarray,
                 jaw_prior: float | None = None, jaw: Jaw | None = None,
                 crowns: CrownClassifier | None = None, split_by_crowns: bool = True) -> Numbering:
    """Instances of a type labelling (:func:`toothseg.teeth.segment_instances`) numbered by
    ``model``. The sticky split needs a jaw (its teeth's breadths) before the model has chosen
    one: the given ``jaw``, else the prior's; if the model then chooses the other jaw, the split
    is redone with that jaw's breadths and the teeth numbered again. A partial arch (at most
    :data:`_PARTIAL_MAX_TEETH` teeth, no jaw given) has no geometric jaw cue to trust, and each
    jaw's split reads its own jaw (two lower incisors split as upper ones make one upper incisor):
    it is split and numbered both ways, and of the numberings that keep the jaw they were split
    for (else of both) the more probable one (:attr:`Numbering.confidence`) is kept. ``crowns``:
    the crown network (:meth:`ArchModel.number`), also the judge of cuts of joined crowns that pass the
    sticky split's test (:func:`~toothseg.crowns.split_merged`), unless ``split_by_crowns`` is False
    (the sticky split alone, the paper's)."""
    def numbered(split: Jaw) -> Numbering:
        inst = segment_instances(mesh, type_labels, type_probs, split)
        if crowns is not None and split_by_crowns:
            inst = split_merged(crowns, mesh, inst, split)
        return model.number(mesh, inst, type_probs, jaw_prior, jaw, crowns)

    guess = jaw or ("upper" if (0.5 if jaw_prior is None else jaw_prior) >= 0.5 else "lower")
    num = numbered(guess)
    if jaw is None and len(num.tooth_fdi) <= _PARTIAL_MAX_TEETH:
        split = "lower" if guess == "upper" else "upper"
        other = numbered(split)
        kept = [n for n, j in ((num, guess), (other, split)) if n.jaw == j] or [num, other]
        return max(kept, key=lambda n: n.confidence)
    if num.jaw != guess:
        num = numbered(num.jaw)
    return num
