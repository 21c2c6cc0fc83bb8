"""Partial arches cut from a labelled jaw (:mod:`toothseg.synth.partial`), and a partial scan through the
whole pipeline: a frame for a segment, never refused with two or more teeth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from toothseg.errors import InputError
from toothseg.orient import Orienter
from toothseg.pipeline import Segmenter
from toothseg.synth import make_arch
from toothseg.synth.partial import PARTIAL_KINDS, along_arch, crop_teeth, partial_teeth, random_crop

UPPER = np.array([11, 12, 13, 14, 15, 16, 17, 21, 22, 23, 24, 25, 26, 27])


@pytest.fixture(scope="module")
def arch():
    return make_arch("upper", n_faces=16000, seed=5)


def test_kinds_keep_the_teeth_a_clinic_scans():
    assert partial_teeth("quadrant", UPPER, left=True).tolist() == [21, 22, 23, 24, 25, 26, 27]
    assert partial_teeth("anterior", UPPER).tolist() == [11, 12, 13, 21, 22, 23]
    assert partial_teeth("posterior", UPPER).tolist() == [14, 15, 16, 17]
    assert partial_teeth("quadrant+2", UPPER).tolist() == [11, 12, 13, 14, 15, 16, 17, 21, 22]
    assert along_arch(UPPER).tolist() == [17, 16, 15, 14, 13, 12, 11, 21, 22, 23, 24, 25, 26, 27]
    assert partial_teeth("run", UPPER, start=5, length=4).tolist() == [12, 11, 21, 22]  # across the midline
    with pytest.raises(ValueError, match="unknown partial kind"):
        partial_teeth("half", UPPER)


def test_a_crop_keeps_its_teeth_and_the_gingiva_within_the_margin(arch):
    keep = np.array([14, 15, 16])
    mesh, labels = crop_teeth(arch.mesh, arch.labels, keep, 3.0)
    assert set(np.unique(labels)) == {0, 14, 15, 16}
    assert (labels > 0).sum() == np.isin(arch.labels, keep).sum()  # every face of the kept teeth
    to_teeth = cKDTree(mesh.face_centroids[labels > 0]).query(mesh.face_centroids[labels == 0])[0]
    assert to_teeth.max() <= 3.0
    wider, wl = crop_teeth(arch.mesh, arch.labels, keep, 6.0)
    assert (wl == 0).sum() > (labels == 0).sum()


def test_random_crops_are_seeded_and_varied(arch):
    draws = [tuple(np.unique(random_crop(arch.mesh, arch.labels, np.random.default_rng(s))[1]))
             for s in range(12)]
    assert draws[0] == tuple(np.unique(random_crop(arch.mesh, arch.labels, np.random.default_rng(0))[1]))
    assert len(set(draws)) >= 6 and all(len(d) >= 3 for d in draws)  # gingiva and 2+ teeth
    assert set(PARTIAL_KINDS) == {"quadrant", "anterior", "posterior", "quadrant+2", "run"}


def _dome(r: float = 10.0, n: int = 50):
    u, v = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="ij")
    x, y = 1.3 * r * u, 1.3 * r * v
    z = 6.0 * np.exp(-2.0 * (x * x + y * y) / r / r)
    idx = np.arange(n * n).reshape(n, n)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    from toothseg.mesh import Mesh

    return Mesh(np.c_[x.ravel(), y.ravel(), z.ravel()], np.r_[q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def test_a_round_crown_layer_gets_a_frame_when_asked():
    dome = _dome()
    with pytest.raises(InputError, match="no dental arch"):
        Orienter().frame(dome)
    f = Orienter(accept_round=True).frame(dome)
    assert f.round_layer and np.allclose(f.rotation @ f.rotation.T, np.eye(3), atol=1e-9)
    assert f.rotation[2] @ np.array([0.0, 0.0, 1.0]) > 0.99  # occlusal still up


@pytest.mark.parametrize("kind", ["anterior", "posterior", "run"])
def test_partial_scans_are_segmented_not_refused(arch, kind):
    keep = partial_teeth(kind, np.unique(arch.labels[arch.labels > 0]), start=6, length=3)
    mesh, labels = crop_teeth(arch.mesh, arch.labels, keep, 3.0)
    seg = Segmenter().segment(mesh)
    found = set(seg.teeth)
    assert len(found) >= 2 and seg.jaw == "upper"
    assert np.mean((seg.labels > 0) == (labels > 0)) > 0.9


def _tilt_deg(frame, reference) -> float:
    return float(np.degrees(np.arccos(np.clip(frame.rotation[2] @ reference.rotation[2], -1.0, 1.0))))


def test_the_vector_area_starts_the_occlusal_axis_of_a_strip(shared_data):
    """Canine-to-canine crops of real lower jaws: a strip of incisors is thinner labio-lingually than
    tall, so its least principal axis lies along the surface; started from the vector area instead,
    the occlusal axis comes nearer the whole jaw's. Whole scans' frames are unchanged."""
    from toothseg.data import SharedDataset

    items = [i for i in SharedDataset(shared_data, split=["val", "test"]) if i.jaw == "lower"][:12]
    new, old = [], []
    for item in items:
        whole = Orienter().frame(item.mesh)
        assert np.array_equal(whole.matrix, Orienter(max_axis_area_deg=90.0).frame(item.mesh).matrix)
        mesh, _ = crop_teeth(item.mesh, item.labels, partial_teeth("anterior", np.unique(item.labels)[1:]), 3.0)
        new.append(_tilt_deg(Orienter(accept_round=True).frame(mesh), whole))
        old.append(_tilt_deg(Orienter(accept_round=True, max_axis_area_deg=90.0).frame(mesh), whole))
    assert sum(t > 20 for t in new) < sum(t > 20 for t in old) and np.median(new) <= np.median(old)


def test_a_two_incisor_segment_passes_the_input_check_and_a_jaw_in_centimetres_does_not():
    from toothseg.validate import check_scan

    lower = make_arch("lower", n_faces=40000, seed=2)
    mesh, _ = crop_teeth(lower.mesh, lower.labels, np.array([31, 41]), 1.5)
    assert 10.0 < np.ptp(mesh.vertices, axis=0).max() < 15.0
    check_scan(mesh)
    with pytest.raises(InputError, match="spans"):
        check_scan(lower.mesh.transformed(np.diag([0.1, 0.1, 0.1, 1.0])))
