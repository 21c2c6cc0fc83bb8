"""The chain model's weights fitted from data (toothseg.fusion): the likelihood of the truth, and a fit
that learns to trust the cue that is right over the one that is wrong."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg.fdi import jaw_labels, tooth_type
from toothseg.fusion import FitCase, WeightFit, case_log_likelihood, with_weights
from toothseg.numbering import ArchModel, describe_teeth
from toothseg.simnet import simulate_probabilities
from toothseg.synth import make_arch


@pytest.fixture(scope="module")
def model() -> ArchModel:
    scans = []
    for seed in range(4):
        for jaw in ("upper", "lower"):
            a = make_arch(jaw, n_faces=6000, seed=200 + seed, missing=() if seed % 2 else (jaw_labels(jaw)[4],))
            scans.append((a.mesh, a.labels))
    return ArchModel(temperature=1.0).fit(scans)


def _case(jaw: str, seed: int, shift: int) -> FitCase:
    """A synthetic arch whose pooled face types say ``shift`` types off the truth, confidently."""
    a = make_arch(jaw, n_faces=6000, seed=seed)
    t = np.clip(np.maximum(tooth_type(a.labels), 1) + shift, 1, 8)
    p = simulate_probabilities(a.mesh, t, np.arange(1, 9), margin=3.0, noise=0.2, seed=seed)
    d = describe_teeth(a.mesh, a.labels, p)
    return FitCase.from_labels(d, d.ids, jaw, 0.5)


def test_the_truth_is_likely_when_every_cue_agrees(model) -> None:
    trusting = with_weights(model, {"type_weight": 5.0})
    ll = case_log_likelihood(trusting, _case("upper", 7, 0))
    assert -1.0 < ll <= 0.0
    assert case_log_likelihood(trusting, _case("upper", 7, 1)) < ll - 10.0  # the types one off: unlikely


def test_the_fit_learns_to_distrust_types_that_are_one_off(model) -> None:
    start = with_weights(model, {"type_weight": 5.0})
    cases = [_case(jaw, seed, 1) for seed in (11, 12) for jaw in ("upper", "lower")]
    fit = WeightFit(names=("type_weight", "place_weight", "size_weight"), max_evals=60).fit(start, cases)
    fitted = fit.transform(start)
    assert fit.weights_["type_weight"] < 4.0  # the lying cue weighed down
    assert fitted.stats_ is start.stats_ and fitted.temperature == 1.0
    held_out = [_case(jaw, 13, 1) for jaw in ("upper", "lower")]
    before, after = (np.mean([case_log_likelihood(m, c) for c in held_out]) for m in (start, fitted))
    assert after > before + 1.0
    for c in held_out:  # and the numbers follow the place and the size
        num_pos = fitted._score(c.evidence, c.jaw)[0]
        assert np.mean(num_pos == c.positions) > 0.9
