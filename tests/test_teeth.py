"""FDI numbering from tooth types: left/right, gaps, sticky teeth (Eq. 13-15)."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg.fdi import is_left, mirror, tooth_type
from toothseg.mesh import Mesh
from toothseg.orient import left_sign
from toothseg.simnet import simulate_probabilities
from toothseg.synth import make_arch
from toothseg.teeth import (
    DEFAULT_BREADTH,
    breadth_axis,
    breadth_statistics,
    fdi_probabilities,
    match_types,
    number_teeth,
    split_sticky,
    tooth_instances,
)


def _type_probs(mesh: Mesh, labels: np.ndarray, seed: int, noise: float = 1.0) -> np.ndarray:
    """(F, 8) simulated inter-teeth network output: true type plus smooth noise (gingiva: uniform)."""
    t = np.maximum(tooth_type(labels), 1)
    p = simulate_probabilities(mesh, t, np.arange(1, 9), margin=3.0, noise=noise, seed=seed)
    p[labels == 0] = 1.0 / 8
    return p


def _best_iou(labels: np.ndarray, gt: np.ndarray, fdi: int) -> float:
    g = gt == fdi
    return max(np.sum(g & (labels == k)) / np.sum(g | (labels == k)) for k in np.unique(labels[g]))


def test_match_types_leaves_gaps():
    probs = np.full((5, 8), 0.01)
    for k, t in enumerate([1, 2, 3, 5, 6]):  # tooth 4 missing
        probs[k, t - 1] = 0.9
    probs[3, 3] = 0.5  # the second premolar looks a bit like a first premolar
    types, score = match_types(np.log(probs))
    assert types.tolist() == [1, 2, 3, 5, 6]
    assert score == pytest.approx(np.log(0.9) * 5)
    # two pieces of one tooth share its type; more teeth than types never fails
    assert match_types(np.log(probs[[0, 0, 1]]))[0].tolist() == [1, 1, 2]
    assert len(match_types(np.zeros((10, 8)))[0]) == 10


def test_gap_costs_when_the_types_are_unsure():
    """ios3d/004_upper in miniature: no second molar, and the type net finds the second premolar a
    bit more molar-like than premolar-like. A free gap shifts the premolar and the molar one number
    back; the gap cost keeps them, and a gap with clear evidence still opens."""
    probs = np.full((6, 8), 0.01)
    for k, t in enumerate([1, 2, 3, 4]):
        probs[k, t - 1] = 0.9
    probs[4, [4, 5]] = 0.3, 0.5  # the second premolar
    probs[5, [5, 6]] = 0.4, 0.5  # the first molar
    assert match_types(np.log(probs))[0].tolist() == [1, 2, 3, 4, 6, 7]
    assert match_types(np.log(probs), skip_penalty=-4.0)[0].tolist() == [1, 2, 3, 4, 5, 6]
    probs[3] = 0.01
    probs[3, 4] = 0.9  # a first premolar missing, its neighbour clearly a second premolar
    probs[4] = 0.01
    probs[4, 5] = 0.9
    probs[5] = 0.01
    probs[5, 6] = 0.9
    assert match_types(np.log(probs), skip_penalty=-4.0)[0].tolist() == [1, 2, 3, 5, 6, 7]


def test_gap_between_touching_teeth_costs():
    """The same on a synthetic arch without second molars: the type net sees 15 as a 16 and 16 as
    a 17. 14, 15 and 16 touch, so no tooth is missing between them; a space where 15 is missing
    opens the gap again."""
    a = make_arch("upper", n_faces=12000, seed=5, missing=(17, 27))
    m, g = a.mesh, a.labels
    seen = tooth_type(g) + np.isin(g, (15, 25, 16, 26))
    p = simulate_probabilities(m, np.maximum(seen, 1), np.arange(1, 9), margin=2.0, noise=0.3, seed=1)
    p[g == 0] = 1.0 / 8
    shifted = number_teeth(m, tooth_type(g), p, "upper", skip_penalty=0.0)
    assert np.mean(shifted[g == 15] == 16) > 0.9, "a free gap shifts the numbers"
    fdi = number_teeth(m, tooth_type(g), p, "upper")
    for t in (14, 15, 16, 24, 25, 26):
        assert np.mean(fdi[g == t] == t) > 0.9
    b = make_arch("upper", n_faces=12000, seed=5, missing=(15, 25, 17, 27))
    p = simulate_probabilities(b.mesh, np.maximum(tooth_type(b.labels), 1), np.arange(1, 9), margin=2.0, noise=0.3,
                               seed=1)
    fdi = number_teeth(b.mesh, tooth_type(b.labels), p, "upper")
    assert np.mean(fdi[b.labels == 16] == 16) > 0.9


def test_small_fragment_does_not_shift_numbers():
    probs = np.full((8, 8), 0.02)
    for k, t in enumerate([1, 2, 3, 4, 0, 5, 6, 7]):
        probs[k, (t or 6) - 1] = 0.6  # row 4: a sliver of tooth 4 that looks like a first molar
    weights = np.ones(8)
    weights[4] = 0.05
    types = match_types(np.log(probs), weights)[0]
    assert types[[0, 1, 2, 3, 5, 6, 7]].tolist() == [1, 2, 3, 4, 5, 6, 7]


@pytest.mark.parametrize("jaw,missing", [("upper", ()), ("upper", (14,)), ("upper", (12, 25, 26)), ("lower", (35, 46))])
def test_numbering_with_missing_teeth(jaw, missing):
    a = make_arch(jaw, n_faces=12000, seed=5, missing=missing)
    m, g = a.mesh, a.labels
    fdi = number_teeth(m, tooth_type(g), _type_probs(m, g, seed=1), jaw)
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
    fdi = number_teeth(m, tooth_type(g), _type_probs(m, g, seed=2), jaw)
    assert np.mean(fdi == g) > 0.99
    assert np.all(m.face_centroids[is_left(fdi), 0] * left_sign(jaw) > -2.0)
    flipped = Mesh(m.vertices * np.array([-1.0, 1.0, 1.0]), m.faces[:, ::-1])
    fdi_f = number_teeth(flipped, tooth_type(g), _type_probs(flipped, g, seed=2), jaw)
    assert np.mean(fdi_f == mirror(g)) > 0.99


def test_midline_off_centre():
    """x = 0 a few mm off the midline: the type probabilities still put it between 11 and 21."""
    a = make_arch("upper", n_faces=12000, seed=7)
    shifted = Mesh(a.mesh.vertices + np.array([3.0, 0.0, 0.0]), a.mesh.faces)
    g = a.labels
    fdi = number_teeth(shifted, tooth_type(g), _type_probs(shifted, g, seed=3), "upper")
    assert np.mean(fdi == g) > 0.98


@pytest.mark.parametrize("jaw,pair", [("upper", (11, 21)), ("upper", (16, 17)), ("lower", (45, 46))])
def test_sticky_teeth_are_split(jaw, pair):
    a = make_arch(jaw, n_faces=16000, seed=8, contact=1.0)
    m, g = a.mesh, a.labels
    types = tooth_type(g).copy()
    types[g == pair[1]] = tooth_type(pair[0])
    inst = tooth_instances(m, types)
    merged = inst[g == pair[0]][0]
    assert np.all(inst[g == pair[1]] == merged), "the two teeth must touch for this test"
    inst_types = np.zeros(inst.max() + 1, dtype=np.int64)
    inst_types[1:] = [np.bincount(types[inst == i]).argmax() for i in range(1, inst.max() + 1)]
    out = split_sticky(m, inst, inst_types, jaw)
    for fdi in pair:
        assert _best_iou(out, g, fdi) > 0.8
    # every other tooth is left whole
    for fdi in set(np.unique(g[g > 0])) - set(pair):
        assert _best_iou(out, g, fdi) > 0.99


def test_central_incisors_numbered_after_split():
    a = make_arch("upper", n_faces=16000, seed=9, contact=1.0)
    m, g = a.mesh, a.labels
    inst = tooth_instances(m, tooth_type(g))
    assert inst[g == 11][0] == inst[g == 21][0]  # same type and touching: one region
    fdi = number_teeth(m, tooth_type(g), _type_probs(m, g, seed=4), "upper")
    assert _best_iou(fdi, g, 11) > 0.8 and _best_iou(fdi, g, 21) > 0.8


def test_breadth_statistics_near_defaults():
    scans = [(a.mesh, a.labels) for a in (make_arch(j, n_faces=8000, seed=s) for j in ("upper", "lower") for s in (0, 1))]
    stats = breadth_statistics(scans)
    for jaw in ("upper", "lower"):
        ratio = stats[jaw][1:8] / DEFAULT_BREADTH[jaw][1:8]
        assert np.all((ratio > 0.75) & (ratio < 1.33)), (jaw, ratio)
    c, d, length = breadth_axis(scans[0][0], np.flatnonzero(scans[0][1] == 16))
    assert d[2] == 0.0 and np.linalg.norm(d) == pytest.approx(1.0) and 8.0 < length < 14.0


def test_fdi_probabilities():
    a = make_arch("upper", n_faces=8000, seed=10)
    m, g = a.mesh, a.labels
    tooth_p = np.where(g > 0, 0.95, 0.05)
    classes, p = fdi_probabilities(m, g, tooth_p, _type_probs(m, g, seed=5, noise=0.3), "upper")
    assert classes[0] == 0 and set(classes) == set(np.unique(g))
    assert np.allclose(p.sum(axis=1), 1.0)
    assert np.mean(classes[p.argmax(axis=1)] == g) > 0.97


def test_numbering_on_shared_scans(shared_data):
    from toothseg.io import read_scan
    from toothseg.orient import canonical_frame

    for name in ("ios3d/091_lower.ply", "ios3d/089_upper.ply"):
        s = read_scan(shared_data / name)
        m = canonical_frame(s.mesh).apply(s.mesh)
        g = s.face_labels
        fdi = number_teeth(m, tooth_type(g), _type_probs(m, g, seed=6), s.jaw)
        assert set(np.unique(fdi)) == set(np.unique(g))
        assert np.mean(fdi == g) > 0.98


@pytest.mark.parametrize("dx", [0.0, 6.0])
def test_symmetry_places_the_midline(dx):
    """A type network unsure by one number everywhere (each tooth as likely type t as t + 1),
    with the frame's x = 0 on the incisors or ``dx`` mm to one side of them: the type
    probabilities cannot tell where the numbering starts, the mirror symmetry of the two sides can."""
    a = make_arch("upper", n_faces=12000, seed=5, missing=(18, 28))
    m, g = Mesh(a.mesh.vertices + [dx, 0.0, 0.0], a.mesh.faces), a.labels
    t = tooth_type(g)
    p = 0.5 * sum(simulate_probabilities(m, np.clip(t + k, 1, 8), np.arange(1, 9), margin=2.0, noise=0.3, seed=k + 1)
                  for k in (0, 1))
    p[g == 0] = 1.0 / 8
    assert np.mean(number_teeth(m, t, p, "upper", symmetry_mm=0.0)[g > 0] == g[g > 0]) < 0.8
    assert np.mean(number_teeth(m, t, p, "upper")[g > 0] == g[g > 0]) > 0.98
