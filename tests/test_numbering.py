"""The whole-arch chain model (toothseg.numbering): fit on ground truth, decode, jaw, confidence."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg.fdi import is_left, jaw_labels, left_sign, mirror, tooth_type
from toothseg.mesh import Mesh
from toothseg.numbering import ArchModel, describe_teeth, fdi_position, load_arch_model, number_teeth, position_fdi
from toothseg.simnet import simulate_probabilities
from toothseg.synth import make_arch


def _type_probs(mesh: Mesh, labels: np.ndarray, seed: int, noise: float = 1.0, shift: int = 0) -> np.ndarray:
    """(F, 8) simulated tooth-type network output: the true type (+ ``shift``) plus smooth noise."""
    t = np.clip(np.maximum(tooth_type(labels), 1) + shift, 1, 8)
    p = simulate_probabilities(mesh, t, np.arange(1, 9), margin=3.0, noise=noise, seed=seed)
    p[labels == 0] = 1.0 / 8
    return p


@pytest.fixture(scope="module")
def synthetic_model() -> ArchModel:
    """A chain model fitted on 12 synthetic arches (6 per jaw, some with missing teeth)."""
    scans = []
    for seed in range(6):
        for jaw in ("upper", "lower"):
            missing = () if seed % 3 else (jaw_labels(jaw)[3 + seed % 4],)
            a = make_arch(jaw, n_faces=8000, seed=100 + seed, missing=missing, crowding=0.2)
            scans.append((a.mesh, a.labels))
    return ArchModel().fit(scans)


def test_positions_round_trip():
    for jaw in ("upper", "lower"):
        fdi = position_fdi(jaw)
        assert sorted(fdi.tolist()) == sorted(jaw_labels(jaw))
        assert fdi_position(jaw, fdi).tolist() == list(range(16))
        assert fdi_position(jaw, np.array([0])).tolist() == [-1]
    # upper: +x is the patient's left, so the chain runs 18..11 then 21..28
    assert position_fdi("upper")[[0, 7, 8, 15]].tolist() == [18, 11, 21, 28]
    assert position_fdi("lower")[[0, 7, 8, 15]].tolist() == [38, 31, 41, 48]


def test_descriptors_follow_the_arch():
    a = make_arch("upper", n_faces=8000, seed=3)
    d = describe_teeth(a.mesh, a.labels)
    assert d.ids.tolist() == [f for f in position_fdi("upper") if f in a.teeth]
    assert np.all(np.diff(d.centroid[:, 0][:7]) > 0)  # the right side, molar to incisor, rises in x
    assert np.all(d.size[:, :3] > 2.0) and np.all(d.size[:, :3] < 15.0)
    m = d.mirrored()
    assert np.allclose(m.centroid[::-1, 0], -d.centroid[:, 0])


def test_fit_learns_sizes_and_presence(synthetic_model):
    up, lo = synthetic_model.stats_["upper"], synthetic_model.stats_["lower"]
    # synthetic upper central incisors are wider than lower ones, as real ones are
    def md(st: dict, t: int) -> float:  # mean mesiodistal breadth of type t over the mixture's modes
        return float(st["size_weight"][t] @ st["size_mean"][t][:, 0])

    assert md(up, 1) > md(lo, 1) + 1.0
    assert up["present"][0] < 0.1 and up["present"][7] > 0.9  # no third molars; incisors always
    assert np.allclose(up["x_mean"][:8], -up["x_mean"][8:][::-1])  # mirrored statistics


@pytest.mark.parametrize("jaw,missing", [("upper", ()), ("upper", (14,)), ("upper", (12, 25, 26)), ("lower", (35, 46))])
def test_numbering_with_missing_teeth(synthetic_model, jaw, missing):
    a = make_arch(jaw, n_faces=8000, seed=5, missing=missing)
    num = synthetic_model.number(a.mesh, a.labels, _type_probs(a.mesh, a.labels, seed=1), jaw=jaw)
    assert num.jaw == jaw
    assert np.mean(num.labels == a.labels) > 0.999
    assert num.confidence > 0.9


@pytest.mark.parametrize("jaw", ["upper", "lower"])
def test_jaw_decided_by_the_teeth(synthetic_model, jaw):
    """With no geometric prior (0.5) the sizes and the arch decide the jaw; a wrong prior of 0.2
    is overruled too."""
    a = make_arch(jaw, n_faces=8000, seed=8)
    p = _type_probs(a.mesh, a.labels, seed=2)
    for prior in (0.5, 0.2 if jaw == "upper" else 0.8):
        num = synthetic_model.number(a.mesh, a.labels, p, jaw_prior=prior)
        assert num.jaw == jaw and num.p_jaw > 0.9
        assert np.mean(num.labels == a.labels) > 0.999


def test_mirrored_arch_is_numbered_mirrored(synthetic_model):
    a = make_arch("upper", n_faces=8000, seed=6, missing=(16,))
    flipped = Mesh(a.mesh.vertices * np.array([-1.0, 1.0, 1.0]), a.mesh.faces[:, ::-1])
    g = mirror(a.labels)
    num = synthetic_model.number(flipped, g, _type_probs(flipped, g, seed=3), jaw="upper")
    assert np.mean(num.labels == g) > 0.999


def test_shifted_types_are_undone_by_the_arch(synthetic_model):
    """A type network confidently one number off on every tooth of the left side: the sizes,
    the offsets and the midline put the numbers back."""
    a = make_arch("upper", n_faces=8000, seed=9, missing=(18, 28))
    g = a.labels
    left = (g >= 21) & (g <= 28)
    p = np.where(left[:, None], _type_probs(a.mesh, g, seed=4, noise=0.3, shift=1), _type_probs(a.mesh, g, seed=4))
    num = synthetic_model.number(a.mesh, g, p, jaw="upper")
    assert np.mean(num.labels[g > 0] == g[g > 0]) > 0.98


def test_confidence_drops_when_the_evidence_is_ambiguous(synthetic_model):
    """One premolar alone, type probabilities that say nothing, moved onto x = 0: first or second
    premolar, left or right, cannot be told. (A segment of several
    teeth would not do: the direction of their offsets tells the side.)"""
    a = make_arch("upper", n_faces=8000, seed=10)
    g = a.labels
    sure = synthetic_model.number(a.mesh, g, _type_probs(a.mesh, g, seed=5), jaw="upper")
    keep = g == 15
    seg = np.where(keep, g, 0)
    centre = a.mesh.face_centroids[keep, 0].mean()
    moved = Mesh(a.mesh.vertices - np.array([centre, 0.0, 0.0]), a.mesh.faces)
    unsure = synthetic_model.number(moved, seg, np.full((len(g), 8), 1.0 / 8), jaw="upper")
    assert sure.confidence > 0.9 > unsure.confidence
    assert np.all((sure.tooth_confidence > 0) & (sure.tooth_confidence <= 1))


def test_save_load_round_trip(synthetic_model, tmp_path):
    path = synthetic_model.save(tmp_path / "arch.json")
    m = ArchModel.load(path)
    assert m.params() == synthetic_model.params()
    for jaw in ("upper", "lower"):
        for k, v in synthetic_model.stats_[jaw].items():
            np.testing.assert_allclose(m.stats_[jaw][k], v)


def test_no_teeth(synthetic_model):
    a = make_arch("upper", n_faces=8000, seed=11)
    num = synthetic_model.number(a.mesh, np.zeros(a.mesh.n_faces, np.int64), np.full((a.mesh.n_faces, 8), 0.125))
    assert not num.labels.any() and len(num.tooth_fdi) == 0


# --- the bundled chain model (fitted on the shared train split) on synthetic arches -------------


def _best_iou(labels: np.ndarray, gt: np.ndarray, fdi: int) -> float:
    g = gt == fdi
    return max(np.sum(g & (labels == k)) / np.sum(g | (labels == k)) for k in np.unique(labels[g]))


def _number(m: Mesh, g: np.ndarray, p: np.ndarray, jaw: str | None, prior: float | None = None) -> np.ndarray:
    """FDI labels from the true types as the type labelling, ``p`` as the type probabilities."""
    return number_teeth(load_arch_model(), m, tooth_type(g), p, jaw_prior=prior, jaw=jaw).labels


def test_touching_teeth_seen_one_type_off():
    """No second molars, and the type net sees 15 as a 16 and 16 as a 17: the teeth touch, so
    nothing is missing between them, and sizes and offsets keep the numbers; with 15 missing
    (a space) 16 stays 16."""
    a = make_arch("upper", n_faces=12000, seed=5, missing=(17, 27))
    m, g = a.mesh, a.labels
    seen = tooth_type(g) + np.isin(g, (15, 25, 16, 26))
    p = simulate_probabilities(m, np.maximum(seen, 1), np.arange(1, 9), margin=2.0, noise=0.3, seed=1)
    p[g == 0] = 1.0 / 8
    fdi = _number(m, g, p, "upper")
    for t in (14, 15, 16, 24, 25, 26):
        assert np.mean(fdi[g == t] == t) > 0.9
    b = make_arch("upper", n_faces=12000, seed=5, missing=(15, 25, 17, 27))
    p = simulate_probabilities(b.mesh, np.maximum(tooth_type(b.labels), 1), np.arange(1, 9), margin=2.0, noise=0.3,
                               seed=1)
    fdi = _number(b.mesh, b.labels, p, "upper")
    assert np.mean(fdi[b.labels == 16] == 16) > 0.9


@pytest.mark.parametrize("jaw,missing", [("upper", ()), ("upper", (14,)), ("upper", (12, 25, 26)), ("lower", (35, 46))])
def test_bundled_model_with_missing_teeth(jaw, missing):
    a = make_arch(jaw, n_faces=12000, seed=5, missing=missing)
    m, g = a.mesh, a.labels
    for given, prior in ((jaw, None), (None, 0.5)):  # the jaw given, or decided by the teeth alone
        fdi = _number(m, g, _type_probs(m, g, seed=1), given, prior)
        assert set(np.unique(fdi)) == set(np.unique(g))
        for t in np.unique(g[g > 0]):
            assert _best_iou(fdi, g, t) > 0.9
        assert np.mean(fdi == g) > 0.98


@pytest.mark.parametrize("jaw", ["upper", "lower"])
def test_left_right_follow_x(jaw):
    """The patient's left is on the side of x that toothseg.orient.left_sign gives (+x upper,
    -x lower); mirroring the arch in x swaps every tooth to the other side."""
    a = make_arch(jaw, n_faces=12000, seed=6)
    m, g = a.mesh, a.labels
    fdi = _number(m, g, _type_probs(m, g, seed=2), jaw)
    assert np.mean(fdi == g) > 0.99
    assert np.all(m.face_centroids[is_left(fdi), 0] * left_sign(jaw) > -2.0)
    flipped = Mesh(m.vertices * np.array([-1.0, 1.0, 1.0]), m.faces[:, ::-1])
    fdi_f = _number(flipped, mirror(g), _type_probs(flipped, mirror(g), seed=2), jaw)
    assert np.mean(fdi_f == mirror(g)) > 0.99


@pytest.mark.parametrize("dx", [3.0, 6.0])
def test_midline_off_centre(dx):
    """x = 0 a few mm off the midline (and no third molars): the midline stays between 11 and 21."""
    a = make_arch("upper", n_faces=12000, seed=7, missing=(18, 28))
    shifted = Mesh(a.mesh.vertices + np.array([dx, 0.0, 0.0]), a.mesh.faces)
    g = a.labels
    assert np.mean(_number(shifted, g, _type_probs(shifted, g, seed=3), "upper") == g) > 0.98


def test_types_unsure_by_one_everywhere():
    """Each tooth as likely type t as t + 1 and x = 0 moved 6 mm off the incisors: the sizes, the
    offsets and the arch's two sides decide where the numbering starts."""
    a = make_arch("upper", n_faces=12000, seed=5, missing=(18, 28))
    m, g = Mesh(a.mesh.vertices + [6.0, 0.0, 0.0], a.mesh.faces), a.labels
    t = tooth_type(g)
    p = 0.5 * sum(simulate_probabilities(m, np.clip(t + k, 1, 8), np.arange(1, 9), margin=2.0, noise=0.3, seed=k + 1)
                  for k in (0, 1))
    p[g == 0] = 1.0 / 8
    assert np.mean(_number(m, g, p, "upper")[g > 0] == g[g > 0]) > 0.98


def test_central_incisors_numbered_after_split():
    a = make_arch("upper", n_faces=16000, seed=9, contact=1.0)
    m, g = a.mesh, a.labels
    fdi = _number(m, g, _type_probs(m, g, seed=4), "upper")
    assert _best_iou(fdi, g, 11) > 0.8 and _best_iou(fdi, g, 21) > 0.8


def test_numbering_on_shared_scans(shared_data):
    """Ground-truth types on two real scans reproduce their numbers. ios3d/091_lower misses one lower
    incisor (42): which of four like-sized incisors is the missing one is not told by the types, so the
    incisors are compared as one class there (and every other tooth exactly)."""
    from toothseg.io import read_scan
    from toothseg.orient import canonical_frame

    for name in ("ios3d/091_lower.ply", "ios3d/089_upper.ply"):
        s = read_scan(shared_data / name)
        m = canonical_frame(s.mesh).apply(s.mesh)
        g = s.face_labels
        fdi = _number(m, g, _type_probs(m, g, seed=6), None, 0.5)
        incisor = (lambda f: np.where((f > 30) & (f % 10 <= 2), 1, f)) if "lower" in name else (lambda f: f)
        assert set(np.unique(incisor(fdi))) == set(np.unique(incisor(g)))
        assert np.sum(np.isin(np.unique(fdi), [31, 32, 41, 42])) == np.sum(np.isin(np.unique(g), [31, 32, 41, 42]))
        assert np.mean(incisor(fdi) == incisor(g)) > 0.98


@pytest.mark.parametrize("keep,turn", [((11, 12, 13, 14, 15, 16, 17), 90.0), ((13, 12, 11, 21, 22, 23), 200.0),
                                       ((41, 42, 43, 44, 45, 46, 47), 30.0)])
def test_partial_arch_in_a_turned_frame(keep, turn):
    """A quadrant or an anterior segment (the teeth kept, the rest gingiva), its frame turned in the
    occlusal plane and moved, as a part's own canonical frame leaves it: numbered from the teeth's
    types, sizes and offsets, not from a midline at x = 0."""
    jaw = "upper" if keep[0] < 30 else "lower"
    a = make_arch(jaw, n_faces=12000, seed=12)
    g = np.where(np.isin(a.labels, keep), a.labels, 0)
    t = np.deg2rad(turn)
    rot = np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])
    m = Mesh(a.mesh.vertices @ rot.T + np.array([7.0, -12.0, 0.0]), a.mesh.faces)
    fdi = _number(m, g, _type_probs(m, g, seed=7), jaw)
    assert np.mean(fdi[g > 0] == g[g > 0]) > 0.98


@pytest.mark.parametrize("jaw", ["upper", "lower"])
def test_a_partial_arch_is_not_held_by_a_wrong_geometric_jaw(jaw):
    """The geometric jaw cue describes a whole arch (the palate inside it): on a canine-to-canine
    segment it may be sure of the wrong jaw. The partial reading ignores it, and the teeth are
    split for both jaws, so the lower incisors are not merged into upper-sized ones."""
    a = make_arch(jaw, n_faces=12000, seed=12)
    keep = [t for t in jaw_labels(jaw) if t % 10 <= 3]
    g = np.where(np.isin(a.labels, keep), a.labels, 0)
    wrong = 0.999 if jaw == "lower" else 0.001
    num = number_teeth(load_arch_model(), a.mesh, tooth_type(g), _type_probs(a.mesh, g, seed=3), jaw_prior=wrong)
    assert num.jaw == jaw and sorted(num.tooth_fdi.tolist()) == sorted(keep)
    whole = number_teeth(load_arch_model(), a.mesh, tooth_type(a.labels), _type_probs(a.mesh, a.labels, seed=3),
                         jaw_prior=0.999 if jaw == "upper" else 0.001)
    assert whole.jaw == jaw and whole.p_jaw > 0.99  # a whole arch keeps its geometric prior


def test_a_given_jaw_takes_no_geometric_prior():
    """With the jaw given, neither reading (whole or partial arch) is weighed by the geometric prior:
    the numbering and its confidence do not depend on it."""
    a = make_arch("lower", n_faces=12000, seed=12)
    g = np.where(np.isin(a.labels, [41, 42, 43, 44, 45]), a.labels, 0)
    p = _type_probs(a.mesh, g, seed=3)
    runs = [number_teeth(load_arch_model(), a.mesh, tooth_type(g), p, jaw_prior=prior, jaw="lower")
            for prior in (0.001, 0.999)]
    assert np.array_equal(runs[0].labels, runs[1].labels)
    assert runs[0].confidence == pytest.approx(runs[1].confidence, rel=1e-9)
