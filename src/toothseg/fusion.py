"""The chain model's cues fused by learned weights, not hand-set ones.

:class:`toothseg.numbering.ArchModel` adds, per instance and chain position, the log-probabilities of
its cues (the face types, the crown network, the size, the place along the arch, the gap to the
next instance, the presence prior, the chain's ends, the geometric jaw prior), each times a weight
(:data:`toothseg.numbering.WEIGHTS`). :class:`WeightFit` chooses them by maximising the probability
the model gives to the true numbering of numbered cases (a conditional-likelihood fit, as a CRF is
trained): per case, the log posterior of the true jaw plus, per instance, the log forward–backward
marginal of its true position (:func:`case_log_likelihood`), with an L2 pull of the log-weights
toward the model's own (divided by its temperature). The overall scale is learned with them, so a
fitted model has temperature 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.special import logsumexp

from .fdi import JAWS, Jaw
from .numbering import WEIGHTS, ArchModel, TeethDescriptors, fdi_position

__all__ = ["FitCase", "case_log_likelihood", "WeightFit", "with_weights"]


@dataclass
class FitCase:
    """What the fit needs of one numbered scan: the chain model's ``evidence`` (descriptors of its
    instances in arch order), each instance's true chain ``positions`` (−1: no tooth of the jaw, left
    out of the likelihood), the true ``jaw`` and the geometric ``prior`` P(upper); ``group`` (e.g. the
    source) for cross-fitting."""

    evidence: TeethDescriptors
    positions: np.ndarray
    jaw: Jaw
    prior: float = 0.5
    group: str = ""

    @classmethod
    def from_labels(cls, evidence: TeethDescriptors, fdi: np.ndarray, jaw: Jaw, prior: float = 0.5,
                    group: str = "") -> "FitCase":
        """A case from the true FDI number of each instance of ``evidence`` (0: not a tooth)."""
        return cls(evidence, fdi_position(jaw, np.asarray(fdi)), jaw, prior, group)


def with_weights(model: ArchModel, weights: dict[str, float]) -> ArchModel:
    """A copy of ``model`` (same statistics) with these weights and temperature 1."""
    m = ArchModel(**(model.params() | dict(weights) | {"temperature": 1.0}))
    m.stats_ = model.stats_
    return m


def case_log_likelihood(model: ArchModel, case: FitCase) -> float:
    """log P(true jaw) + Σ over the case's tooth instances of log P(true position | jaw), under ``model``."""
    scored = model.jaw_scores(case.evidence, case.prior)
    log_jaw = {j: scored[j][3] for j in JAWS}
    ll = log_jaw[case.jaw] - logsumexp(list(log_jaw.values()))
    post = scored[case.jaw][2]
    known = case.positions >= 0
    return float(ll + np.log(np.maximum(post[np.flatnonzero(known), case.positions[known]], 1e-12)).sum())


@dataclass
class WeightFit:
    """Fit the chain model's weights (``names`` of :data:`toothseg.numbering.WEIGHTS`) on cases.

    Parameters
    ----------
    names : the weights fitted; the others keep the model's values.
    l2 : pull of each log-weight toward its start, per case (keeps a weight the cases say little
        about where the model had it).
    max_evals : the most likelihood evaluations (Powell's method over the log-weights).
    """

    names: tuple[str, ...] = WEIGHTS
    l2: float = 0.05
    max_evals: int = 400
    weights_: dict[str, float] = field(default_factory=dict)
    history_: list[float] = field(default_factory=list)

    def objective(self, model: ArchModel, cases: list[FitCase]) -> float:
        """Mean per-case log-likelihood of ``cases`` under ``model``."""
        return float(np.mean([case_log_likelihood(model, c) for c in cases]))

    def fit(self, model: ArchModel, cases: list[FitCase]) -> "WeightFit":
        """Maximise the mean :func:`case_log_likelihood` of ``cases`` over the log-weights, from and
        pulled toward ``model``'s weights divided by its temperature (the same model at temperature 1,
        but for the arch prior and the repeat cost, which the temperature also divides)."""
        untempered = ("jaw_weight", "end_weight")  # the jaw prior is not tempered; the ends' is a share
        start = np.log([max(getattr(model, n) / (1.0 if n in untempered else model.temperature), 1e-3)
                        for n in self.names])

        def loss(x: np.ndarray) -> float:
            value = -self.objective(with_weights(model, dict(zip(self.names, np.exp(x)))), cases)
            value += self.l2 * float(np.sum((x - start) ** 2))
            self.history_.append(value)
            return value

        res = minimize(loss, start, method="Powell", options={"maxfev": self.max_evals, "xtol": 1e-2, "ftol": 1e-4})
        self.weights_ = {n: float(w) for n, w in zip(self.names, np.exp(res.x))}
        return self

    def transform(self, model: ArchModel) -> ArchModel:
        """``model`` with the fitted weights (:func:`with_weights`)."""
        return with_weights(model, self.weights_)
