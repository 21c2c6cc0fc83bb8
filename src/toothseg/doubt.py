"""Doubt about a scan's teeth: which scans a person should review.

The chain model's posterior (:class:`toothseg.numbering.Numbering`) counts its cues as
independent and is overconfident, so one hand-set cut on it flags about half of the scans that
hold an error. A scan's doubt is read instead from several signals of the numbering
(:func:`scan_signals`): the chain's posterior, its weakest tooth and its jaw; how far the crown
network (:mod:`toothseg.crowns`), the pooled face types and the teeth's widths disagree with the
numbers chosen;
teeth the crown network finds unlike a crown; fragments, repeated positions and gaps in the
chain; teeth whose mirror image across the midline meets a tooth numbered as another type.
:class:`ReviewModel` is a logistic regression over some of them, fitted on cases held out from
every network's training (``benchmarks/review.py``: the val and test scans, their atypical
variants and crops, each run end to end; the signals and the threshold chosen with each source
held out in turn, as a user's scanner is in none of ours); its output is the probability that
some tooth of the scan is not identified, and its threshold is chosen on held-out folds for at
most :attr:`ReviewModel.false_alarms` of the scans without an error flagged.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .crowns import crown_class
from .errors import reading
from .fdi import is_left, tooth_type
from .io.atomic import write_text_atomic
from .nets.predict import default_model_dir, model_file
from .numbering import Numbering, fdi_position

__all__ = ["SIGNALS", "MIRROR_MM", "REVIEW_FILE", "scan_signals", "mirror_mismatches", "group_folds", "ReviewModel",
           "load_review_model"]

#: the review model's file in a model directory (beside the chain model)
REVIEW_FILE = "review.json"

#: names of :func:`scan_signals`' entries, in order
SIGNALS = ("numbering", "weakest_tooth", "jaw", "crown_doubt", "crown_disagreements", "type_doubt",
           "type_disagreements", "size_doubt", "not_a_crown", "fragments", "repeats", "gaps", "n_teeth",
           "mirror_mismatch")

#: a tooth's mirror image (x negated) is matched to a tooth of the other side within this distance (mm)
MIRROR_MM = 4.0

_EPS = 1e-9


def _logit(p: np.ndarray | float) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=np.float64), _EPS, 1.0 - _EPS)
    return np.log(p) - np.log1p(-p)


def scan_signals(num: Numbering) -> np.ndarray:
    """(len(SIGNALS),) doubt signals of one numbering: logits of the whole numbering's posterior,
    of its least sure tooth's and of the jaw's; the largest log-ratio of the crown network's best
    class to the chosen number's class, and the teeth where they differ (both directions of reading
    a crown counted, :class:`toothseg.numbering.TeethDescriptors`); the same for the pooled face
    types; how much better some tooth's widths fit another number than its own
    (:attr:`toothseg.numbering.Numbering.size_doubt`); the largest "not a crown" probability;
    instances under half the median area, repeated positions (one tooth in two pieces), positions
    skipped inside the chain; the count of teeth; and the teeth whose mirror image across the
    midline (canonical x = 0) lies within :data:`MIRROR_MM` of a tooth of the other side numbered as
    another type (a shifted side, read from the geometry and the numbers alone)."""
    d = num.evidence
    k = len(num.tooth_fdi)
    out = dict.fromkeys(SIGNALS, 0.0)
    out["numbering"] = float(_logit(num.confidence))
    out["jaw"] = float(_logit(num.p_jaw))
    out["n_teeth"] = float(k)
    if k == 0 or d is None:
        out["weakest_tooth"] = out["numbering"]
        return np.array([out[s] for s in SIGNALS])
    out["weakest_tooth"] = float(_logit(num.tooth_confidence.min()))
    if d.crown_prob is not None:
        cp = d.crown_prob if d.crown_prob_rev is None else np.maximum(d.crown_prob, d.crown_prob_rev)
        chosen = cp[np.arange(k), crown_class(num.tooth_fdi)]
        best = cp[:, 1:].max(1)
        out["crown_doubt"] = float(np.max(np.log(best + _EPS) - np.log(chosen + _EPS)))
        out["crown_disagreements"] = float(np.sum(chosen < best))
        out["not_a_crown"] = float(cp[:, 0].max())
    tp = d.type_prob
    chosen_t = tp[np.arange(k), tooth_type(num.tooth_fdi) - 1]
    out["type_doubt"] = float(np.max(np.log(tp.max(1) + _EPS) - np.log(chosen_t + _EPS)))
    out["type_disagreements"] = float(np.sum(chosen_t < tp.max(1)))
    out["size_doubt"] = float(num.size_doubt)
    out["fragments"] = float(np.sum(d.weight < 0.5))
    pos = np.sort(fdi_position(num.jaw, num.tooth_fdi))
    out["repeats"] = float(np.sum(np.diff(pos) == 0))
    out["gaps"] = float(np.sum(np.clip(np.diff(pos) - 1, 0, None)))
    out["mirror_mismatch"] = float(mirror_mismatches(d.centroid, num.tooth_fdi))
    return np.array([out[s] for s in SIGNALS])


def mirror_mismatches(centroid: np.ndarray, fdi: np.ndarray, reach: float = MIRROR_MM) -> int:
    """Teeth (FDI numbers ``fdi`` at canonical ``centroid`` (K, 3)) whose mirror image across x = 0
    has a tooth of the other side within ``reach`` mm (in the occlusal plane) of another type."""
    fdi = np.asarray(fdi)
    left = is_left(fdi)
    if left.all() or not left.any():
        return 0
    xy = np.asarray(centroid, dtype=np.float64)[:, :2]
    mirror = xy[left] * np.array([-1.0, 1.0])
    dist = np.linalg.norm(mirror[:, None] - xy[~left][None], axis=2)
    near = dist.argmin(axis=1)
    hit = dist[np.arange(len(near)), near] <= reach
    return int(np.sum(hit & (tooth_type(fdi[left]) != tooth_type(fdi[~left][near]))))


@dataclass
class _Fit:
    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    intercept: float


def _fit_logistic(x: np.ndarray, y: np.ndarray, l2: float) -> _Fit:
    """L2-penalised logistic regression on standardised signals (scipy's L-BFGS on the exact
    gradient); unweighted, so that its probabilities are calibrated (the flag's threshold is
    chosen apart, :meth:`ReviewModel.choose_threshold`)."""
    from scipy.optimize import minimize

    mean, scale = x.mean(0), x.std(0) + 1e-6
    z = (x - mean) / scale
    w = np.full(len(y), 1.0 / len(y))

    def loss(b: np.ndarray) -> tuple[float, np.ndarray]:
        s = z @ b[1:] + b[0]
        p = 1.0 / (1.0 + np.exp(-s))
        ll = np.sum(w * (np.logaddexp(0.0, s) - y * s)) + 0.5 * l2 * b[1:] @ b[1:] / len(y)
        g = w * (p - y)
        return float(ll), np.r_[g.sum(), z.T @ g + l2 * b[1:] / len(y)]

    b = minimize(loss, np.zeros(x.shape[1] + 1), jac=True, method="L-BFGS-B").x
    return _Fit(mean, scale, b[1:], float(b[0]))


def group_folds(groups: np.ndarray, k: int) -> np.ndarray:
    """Fold index per sample, whole groups (patients) kept in one fold, deterministic."""
    uniq = np.unique(groups)
    order = np.random.default_rng(0).permutation(len(uniq))
    fold_of = dict(zip(uniq[order].tolist(), (np.arange(len(uniq)) % k).tolist()))
    return np.array([fold_of[g] for g in groups.tolist()])


class ReviewModel:
    """P(some tooth of the scan not identified: misnumbered, missed or merged) from
    :func:`scan_signals`, and the review flag.

    Parameters
    ----------
    l2 : ridge penalty of the logistic regression (on standardised signals).
    false_alarms : the largest share of scans without an error that the threshold may flag.
    folds : folds (over ``groups``, e.g. patients or sources; at most one per group) of the
        cross-fitting that chooses the threshold.
    signals : the :data:`SIGNALS` it reads (None: all); its inputs are always whole
        :func:`scan_signals` vectors.
    """

    def __init__(self, l2: float = 1.0, false_alarms: float = 0.10, folds: int = 5,
                 signals: tuple[str, ...] | list[str] | None = None) -> None:
        self.l2 = l2
        self.false_alarms = false_alarms
        self.folds = folds
        self.signals = tuple(SIGNALS if signals is None else signals)
        if unknown := set(self.signals) - set(SIGNALS):
            raise ValueError(f"unknown signals: {', '.join(sorted(unknown))}")
        self._cols = np.array([SIGNALS.index(s) for s in self.signals], dtype=np.int64)
        self.fit_: _Fit | None = None
        self.threshold_ = 0.5

    def fit(self, x: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None) -> "ReviewModel":
        """Fit on (N, len(SIGNALS)) signals and (N,) error indicators; the threshold from the
        out-of-fold probabilities of the cross-fitting over ``groups`` (default: each scan its own)."""
        x, y = np.asarray(x, dtype=np.float64)[:, self._cols], np.asarray(y, dtype=bool)
        groups = np.arange(len(y)) if groups is None else np.asarray(groups)
        k = min(self.folds, len(np.unique(groups)))  # fewer groups (e.g. sources): each held out in turn
        fold = group_folds(groups, k)
        oof = np.zeros(len(y))
        for f in range(k):
            test = fold == f
            oof[test] = self._proba(_fit_logistic(x[~test], y[~test], self.l2), x[test])
        self.threshold_ = self.choose_threshold(oof, y)
        self.fit_ = _fit_logistic(x, y, self.l2)
        return self

    def choose_threshold(self, p: np.ndarray, y: np.ndarray) -> float:
        """The threshold on P(error) that flags the most scans with an error while flagging at most
        :attr:`false_alarms` of the others (ties: the fewest false alarms)."""
        clean = np.sort(p[~y])[::-1]
        n_fa = int(np.floor(self.false_alarms * len(clean)))
        # flag p > threshold: the (n_fa + 1)-th highest clean probability may not be flagged
        return float(clean[n_fa]) if n_fa < len(clean) else 0.0

    @staticmethod
    def _proba(fit: _Fit, x: np.ndarray) -> np.ndarray:
        s = ((np.asarray(x, dtype=np.float64) - fit.mean) / fit.scale) @ fit.coef + fit.intercept
        return 1.0 / (1.0 + np.exp(-s))

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        """(N,) probability that some tooth of a scan is not identified."""
        if self.fit_ is None:
            raise RuntimeError("ReviewModel is not fitted")
        return self._proba(self.fit_, np.atleast_2d(np.asarray(x, dtype=np.float64))[:, self._cols])

    def predict(self, x: np.ndarray) -> np.ndarray:
        """(N,) review flags: P(error) above :attr:`threshold_`."""
        return self.predict_proba(x) > self.threshold_

    def save(self, path: str | Path) -> Path:
        """Write parameters, coefficients (per signal name) and threshold as JSON."""
        f = self.fit_
        if f is None:
            raise RuntimeError("ReviewModel is not fitted")
        doc = {"params": {"l2": self.l2, "false_alarms": self.false_alarms, "folds": self.folds},
               "signals": list(self.signals), "mean": f.mean.tolist(), "scale": f.scale.tolist(),
               "coef": f.coef.tolist(), "intercept": f.intercept, "threshold": self.threshold_}
        write_text_atomic(path, json.dumps(doc, indent=1))
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> "ReviewModel":
        doc = json.loads(Path(path).read_text())
        if unknown := set(doc["signals"]) - set(SIGNALS):
            raise ValueError(f"{path}: review model of unknown signals ({', '.join(sorted(unknown))})")
        m = cls(**doc["params"], signals=doc["signals"])
        if not len(doc["coef"]) == len(doc["mean"]) == len(doc["scale"]) == len(m.signals):
            raise ValueError(f"{path}: {len(doc['coef'])} coefficients for {len(m.signals)} signals")
        m.fit_ = _Fit(*(np.asarray(doc[k], dtype=np.float64) for k in ("mean", "scale", "coef")), float(doc["intercept"]))
        m.threshold_ = float(doc["threshold"])
        return m


def load_review_model(model: str | Path | None = None) -> ReviewModel:
    """The review model of a model directory (:data:`REVIEW_FILE`) or of a bundled model by name,
    else the bundled default's."""
    f = model_file(model, REVIEW_FILE) or default_model_dir() / REVIEW_FILE
    with reading(f):
        return ReviewModel.load(f)
