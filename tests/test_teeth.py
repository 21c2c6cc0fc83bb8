"""Tooth instances, sticky teeth (Eq. 13-15), breadths, FDI probabilities (toothseg.teeth)."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg.fdi import tooth_type
from toothseg.mesh import Mesh
from toothseg.simnet import simulate_probabilities
from toothseg.synth import make_arch
from toothseg.teeth import (
    DEFAULT_BREADTH,
    breadth_axis,
    breadth_statistics,
    fdi_probabilities,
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
