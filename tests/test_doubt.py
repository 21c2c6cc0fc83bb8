"""The review flag (toothseg.doubt): the numbering's doubt signals and the review model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from toothseg.doubt import SIGNALS, ReviewModel, group_folds, load_review_model, mirror_mismatches, scan_signals
from toothseg.fdi import tooth_type
from toothseg.mesh import Mesh
from toothseg.numbering import ArchModel
from toothseg.simnet import simulate_probabilities
from toothseg.synth import make_arch


def _type_probs(mesh: Mesh, labels: np.ndarray, seed: int) -> np.ndarray:
    p = simulate_probabilities(mesh, np.maximum(tooth_type(labels), 1), np.arange(1, 9), margin=3.0, seed=seed)
    p[labels == 0] = 1.0 / 8
    return p


@pytest.fixture(scope="module")
def arch_model() -> ArchModel:
    scans = [(a.mesh, a.labels) for a in (make_arch(j, n_faces=6000, seed=200 + s) for s in range(3)
                                          for j in ("upper", "lower"))]
    return ArchModel().fit(scans)


def test_signals_of_a_sure_and_an_unsure_numbering(arch_model):
    a = make_arch("upper", n_faces=6000, seed=7, missing=(14,))
    sure = scan_signals(arch_model.number(a.mesh, a.labels, _type_probs(a.mesh, a.labels, 1), jaw="upper"))
    s = dict(zip(SIGNALS, sure))
    assert len(sure) == len(SIGNALS) and np.all(np.isfinite(sure))
    assert s["n_teeth"] == len(a.teeth) and s["gaps"] == 1 and s["repeats"] == 0
    assert s["crown_doubt"] == 0 and s["type_disagreements"] == 0  # no crown network; the types agree
    # one premolar alone at x = 0 with types that say nothing: its number is a guess
    keep = a.labels == 15
    moved = Mesh(a.mesh.vertices - np.array([a.mesh.face_centroids[keep, 0].mean(), 0, 0]), a.mesh.faces)
    unsure = dict(zip(SIGNALS, scan_signals(arch_model.number(moved, np.where(keep, 15, 0),
                                                              np.full((a.mesh.n_faces, 8), 1 / 8), jaw="upper"))))
    assert unsure["weakest_tooth"] < s["weakest_tooth"] - 2 and unsure["numbering"] < s["numbering"]


def test_mirror_mismatches_find_a_shifted_side():
    """Upper jaw (the patient's left at +x): 11-16 on the right, 21-26 mirrored on the left."""
    x = np.array([4.0, 12.0, 18.0, 23.0, 28.0, 35.0])
    xy = np.c_[np.r_[-x, x], np.r_[-np.arange(6.0), -np.arange(6.0)] * 5, np.zeros(12)]
    right, left = np.arange(11, 17), np.arange(21, 27)
    assert mirror_mismatches(xy, np.r_[right, left]) == 0
    shifted = np.r_[right[:3], right[4:], 17]  # 14 skipped: the right side one position on from the canine
    assert mirror_mismatches(xy, np.r_[shifted, left]) == 3
    assert mirror_mismatches(xy[:6], right) == 0  # one side only: nothing to compare
    far = xy + np.array([20.0, 0, 0])  # the arch 20 mm off x = 0: no mirror image meets a tooth
    assert mirror_mismatches(far, np.r_[shifted, left]) == 0


def _toy(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Signals whose first entry is lower (and the fourth higher) on scans with an error."""
    rng = np.random.default_rng(seed)
    y = rng.random(n) < 0.25
    x = rng.normal(size=(n, len(SIGNALS)))
    x[:, 0] -= 3.0 * y
    x[:, 3] += 2.0 * y
    return x, y


def test_review_model_separates_and_keeps_its_false_alarms():
    x, y = _toy(600, 0)
    m = ReviewModel(false_alarms=0.1).fit(x, y)
    xt, yt = _toy(2000, 1)
    flag = m.predict(xt)
    assert flag[yt].mean() > 0.85 and flag[~yt].mean() < 0.14
    assert m.fit_.coef[0] < 0 < m.fit_.coef[3]
    p = m.predict_proba(xt)
    assert np.all((p >= 0) & (p <= 1)) and p[yt].mean() > p[~yt].mean() + 0.5


def test_threshold_flags_at_most_the_share_of_clean_scans():
    p = np.linspace(0.0, 1.0, 101)
    y = np.zeros(101, dtype=bool)
    th = ReviewModel(false_alarms=0.1).choose_threshold(p, y)
    assert np.sum(p > th) == 10


def test_group_folds_keep_groups_together():
    groups = np.repeat(np.arange(20), 3)
    fold = group_folds(groups, 5)
    assert all(len(set(fold[groups == g])) == 1 for g in range(20))
    assert sorted(np.bincount(fold).tolist()) == [12] * 5


def test_save_load_round_trip(tmp_path):
    x, y = _toy(300, 2)
    m = ReviewModel(l2=2.0).fit(x, y)
    back = ReviewModel.load(m.save(tmp_path / "review.json"))
    assert back.threshold_ == m.threshold_ and back.l2 == 2.0 and back.signals == SIGNALS
    assert np.allclose(back.predict_proba(x), m.predict_proba(x))
    doc = json.loads((tmp_path / "review.json").read_text())
    doc["signals"][-1] = "no_such_signal"
    (tmp_path / "other.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="unknown signals"):
        ReviewModel.load(tmp_path / "other.json")
    doc["signals"] = list(SIGNALS[:-1])
    (tmp_path / "short.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="coefficients"):
        ReviewModel.load(tmp_path / "short.json")


def test_review_model_reads_only_its_signals(tmp_path):
    """A model of two signals takes whole signal vectors and ignores the other entries."""
    x, y = _toy(400, 3)
    m = ReviewModel(signals=(SIGNALS[0], SIGNALS[3])).fit(x, y)
    noisy = x.copy()
    noisy[:, [1, 2, 4]] = 1e3
    assert np.allclose(m.predict_proba(noisy), m.predict_proba(x))
    assert np.allclose(ReviewModel.load(m.save(tmp_path / "two.json")).predict_proba(x), m.predict_proba(x))
    assert m.predict(x)[y].mean() > 0.6 and m.predict(x)[~y].mean() <= 0.15
    with pytest.raises(ValueError, match="unknown signals"):
        ReviewModel(signals=("numbering", "bogus"))


def test_bundled_review_model_loads_for_every_bundled_model():
    for name in (None, "default", "two-level"):
        m = load_review_model(name)
        assert m.fit_ is not None and 0.0 < m.threshold_ < 1.0
