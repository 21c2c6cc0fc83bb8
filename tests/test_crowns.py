"""The crown network (toothseg.crowns): frames, clouds, augmentation, training, storage, and its
place in the chain model's emissions."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg.crowns import (
    CROWN_FDI, MIRROR_CLASS, N_CLASSES, CrownAugment, CrownClassifier, chain_tangents, crown_candidates, crown_class,
    crown_pools, local_frames, load_crown_model, plain_cloud, recover_crowns, split_merged,
)
from toothseg.fdi import mirror
from toothseg.numbering import ArchModel, describe_teeth
from toothseg.synth import make_arch
from toothseg.teeth import arch_order


@pytest.fixture(scope="module")
def arches():
    return [make_arch(jaw, n_faces=8000, seed=s) for s in (1, 2) for jaw in ("upper", "lower")]


def test_classes_and_mirror():
    assert CROWN_FDI[0] == 0 and len(CROWN_FDI) == N_CLASSES == 33
    assert crown_class(CROWN_FDI).tolist() == list(range(33))
    assert crown_class(np.array([0, 9, 55])).tolist() == [0, 0, 0]  # gingiva, nonsense, deciduous number
    assert CROWN_FDI[MIRROR_CLASS].tolist() == mirror(CROWN_FDI).tolist()


def test_local_frames_point_buccally(arches):
    """y of every tooth's frame points away from the arch's inside (the arch centre lies lingual)."""
    a = arches[0]
    ids, cent = arch_order(a.mesh, a.labels)
    rot = local_frames(chain_tangents(cent[:, :2]))
    assert np.allclose(rot @ rot.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(rot), 1.0)
    inside = np.array([0.0, cent[:, 1].min() + 0.5 * np.ptp(cent[:, 1])])  # between molars and incisors
    outward = cent[:, :2] - inside
    assert np.all(np.einsum("kd,kd->k", rot[:, 1, :2], outward) > 0)


def test_pools_and_augmented_clouds(arches):
    a = arches[0]
    pools = crown_pools(a.mesh, a.labels, negatives=2, seed=0)
    teeth = [p for p in pools if p.cls > 0]
    assert sorted(CROWN_FDI[[p.cls for p in teeth]].tolist()) == sorted(a.teeth)
    assert sum(p.cls == 0 for p in pools) == 2
    p = teeth[3]
    assert np.all(p.signed[p.kind == 0] <= 0) and np.all(p.signed[p.kind > 0] > 0)
    rng = np.random.default_rng(0)
    c = plain_cloud(p, 256, rng)
    assert c.shape == (6, 256) and np.abs(c[:3].mean(1)).max() < 0.1  # centred (units of 10 mm)
    assert np.allclose(np.linalg.norm(c[3:], axis=0), 1.0, atol=1e-5)
    no_mirror = CrownAugment(mirror_p=0.0)
    always = CrownAugment(mirror_p=1.0)
    assert no_mirror(p, 256, np.random.default_rng(1))[1] == p.cls
    assert always(p, 256, np.random.default_rng(1))[1] == MIRROR_CLASS[p.cls] != p.cls


@pytest.fixture(scope="module")
def tiny(arches):
    """A small crown network trained for a few epochs on three synthetic arches."""
    train = [p for a in arches[:3] for p in crown_pools(a.mesh, a.labels, seed=0)]
    return CrownClassifier(n_points=128, epochs=12, batch_size=16, seed=0).fit(train * 4, train, progress=False)


def test_training_learns_the_crowns(tiny, arches):
    """The classifier's types on a held-out synthetic arch beat chance (1/8) by far."""
    a = arches[3]
    ids, cent = arch_order(a.mesh, a.labels)
    p = tiny.predict_proba(a.mesh, a.labels, ids, cent)
    assert p.shape == (len(ids), N_CLASSES) and np.allclose(p.sum(1), 1.0, atol=1e-5)
    pred = CROWN_FDI[p.argmax(1)]
    assert np.mean(pred % 10 == ids % 10) > 0.4
    assert tiny.history_ and "val_acc" in tiny.history_[-1]


def test_save_load_round_trip(tiny, arches, tmp_path):
    a = arches[3]
    ids, cent = arch_order(a.mesh, a.labels)
    tiny.save(tmp_path)
    back = load_crown_model(tmp_path)
    assert back.params() == tiny.params()
    p = tiny.predict_proba(a.mesh, a.labels, ids, cent)
    assert np.allclose(back.predict_proba(a.mesh, a.labels, ids, cent), p)
    fast = load_crown_model(tmp_path, inference=True)  # NumPy, no torch: the same probabilities
    assert not hasattr(fast.net_, "parameters")
    assert np.allclose(fast.predict_proba(a.mesh, a.labels, ids, cent), p, atol=1e-5)


class _Oracle:
    """A crown 'network' that knows the truth (one-hot on each instance's own FDI number)."""

    def predict_proba(self, mesh, inst, ids, centroids, tangents=None):
        p = np.full((len(ids), N_CLASSES), 1e-6)
        p[np.arange(len(ids)), crown_class(ids)] = 1.0
        return p / p.sum(1, keepdims=True)


def test_crowns_carry_the_numbering():
    """With face types that say nothing and the place terms of a model fitted on full arches, a
    closed-space arch (first premolars gone, the front moved back) is numbered right only with
    the crowns' evidence."""
    scans = [make_arch(j, n_faces=6000, seed=20 + s) for s in range(3) for j in ("upper", "lower")]
    model = ArchModel().fit([(a.mesh, a.labels) for a in scans])
    a = make_arch("upper", n_faces=6000, seed=9, missing=(14, 24))
    flat = np.full((a.mesh.n_faces, 8), 1.0 / 8)
    with_crowns = model.number(a.mesh, a.labels, flat, jaw="upper", crowns=_Oracle())
    assert np.array_equal(with_crowns.labels, a.labels)
    d = describe_teeth(a.mesh, a.labels, flat, _Oracle())
    assert d.crown_prob.shape == (len(d), N_CLASSES)
    m = d.mirrored()
    assert np.array_equal(CROWN_FDI[m.crown_prob.argmax(1)], mirror(d.ids[::-1]))


class _SaysMolar:
    """A crown 'network' that reads every region as an upper left third molar, P = ``p``."""

    def __init__(self, p: float) -> None:
        self.p = p

    def predict_proba(self, mesh, inst, ids, centroids, tangents=None):
        out = np.zeros((len(ids), N_CLASSES))
        out[:, 0] = 1.0 - self.p
        out[:, crown_class(np.array([28]))[0]] = self.p
        return out


def _lost(tooth: int) -> tuple:
    """A synthetic arch whose ``tooth`` the label optimisation left gingiva, its faces 0.3 likely tooth."""
    a = make_arch("upper", n_faces=6000, seed=4, third_molars=True)
    types = np.where(a.labels > 0, a.labels % 10, 0)
    lost = a.labels == tooth
    types[lost] = 0
    p_tooth = np.where(a.labels > 0, 0.95, 0.02)
    p_tooth[lost] = 0.3
    return a, types, lost, p_tooth


def test_missed_crown_recovered():
    """A missed tooth between two others: a candidate; made a tooth (of the network's type) when the
    crown network is sure, left alone when it is unsure or says gingiva."""
    a, types, lost, p_tooth = _lost(26)
    cand = crown_candidates(a.mesh, types, p_tooth)
    assert cand.max() == 1 and np.all(cand[lost] == 1) and not cand[~lost].any()
    sure = recover_crowns(_SaysMolar(0.9), a.mesh, types, p_tooth)
    assert np.all(sure[lost] == 8) and np.array_equal(sure[~lost], types[~lost])
    for unsure in (0.3, 0.05):
        assert np.array_equal(recover_crowns(_SaysMolar(unsure), a.mesh, types, p_tooth), types)


class _BySize:
    """A crown 'network' sure (P = ``small``) of instances under 225 mm², else P = ``large``."""

    def __init__(self, small: float, large: float) -> None:
        self.small, self.large = small, large

    def predict_proba(self, mesh, inst, ids, centroids, tangents=None):
        area = np.bincount(np.asarray(inst), weights=mesh.face_areas)[ids]
        out = np.zeros((len(ids), N_CLASSES))
        out[:, 1] = np.where(area < 225.0, self.small, self.large)
        out[:, 0] = 1.0 - out[:, 1]
        return out


def test_joined_premolars_are_cut_where_the_crowns_read_two():
    """Two premolars joined (one instance, within a molar's breadth, so the sticky split's test
    passes it): cut in two when the crowns read the parts as two teeth more likely than the whole
    as one, left whole otherwise. (The synthetic premolars are narrower than real ones: the gate
    at 1.3 × the first premolar's mean breadth instead of 1.4.)"""
    a = make_arch("lower", n_faces=16000, seed=8, contact=1.0)
    inst = np.where(a.labels > 0, a.labels, 0)
    inst[inst == 45] = 44
    joined = np.isin(a.labels, (44, 45))
    assert max(a.mesh.face_areas[a.labels == t].sum() for t in (44, 45)) < 225.0 < a.mesh.face_areas[joined].sum()
    two = split_merged(_BySize(0.9, 0.4), a.mesh, inst, "lower", tau1=1.3)
    for t in (44, 45):
        mine = two == np.bincount(two[a.labels == t]).argmax()
        assert (mine & (a.labels == t)).sum() / (mine | (a.labels == t)).sum() > 0.8, t
    assert np.array_equal(two[~joined], inst[~joined])
    one = split_merged(_BySize(0.3, 0.8), a.mesh, inst, "lower", tau1=1.3)  # the whole read surer than its parts
    assert np.array_equal(one, inst)


def test_missed_crown_behind_the_molars_only_with_end_depth():
    """A candidate behind the last tooth is read when that side stops at its premolars (missed
    molars), not behind a second molar (a third molar, or a cast's retromolar pad) unless
    ``end_depth_mm`` allows it."""
    a, types, lost, p_tooth = _lost(28)
    assert np.array_equal(recover_crowns(_SaysMolar(0.9), a.mesh, types, p_tooth), types)
    assert np.all(recover_crowns(_SaysMolar(0.9), a.mesh, types, p_tooth, end_depth_mm=np.inf)[lost] == 8)
    molars = (a.labels > 20) & (a.labels % 10 >= 6)  # the left molars missed: that side ends at 25
    types, p_tooth = types.copy(), p_tooth.copy()
    types[molars] = 0
    p_tooth[molars] = 0.3
    out = recover_crowns(_SaysMolar(0.9), a.mesh, types, p_tooth)
    assert (out[molars] > 0).mean() > 0.9 and np.array_equal(out[~molars], types[~molars])
