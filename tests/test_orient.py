"""Canonical frame and jaw detection on synthetic arches of known pose and jaw."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toothseg.fdi import is_left, tooth_type
from toothseg.mesh import Mesh
from toothseg.cli import main
from toothseg.errors import InputError
from toothseg.io import write_ply
from toothseg.orient import (
    Frame, JawDetector, Orienter, canonical_frame, detect_jaw, jaw_features, largest_plane, left_sign, resolve_jaw,
)
from toothseg.synth import make_arch


def _pose(seed: int) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    m[:3, 3] = np.random.default_rng(seed).uniform(-50, 50, 3)
    return m


def _angle_deg(r: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


@pytest.fixture(scope="module", params=[("upper", False), ("lower", False), ("upper", True), ("lower", True)],
                ids=["upper", "lower", "upper-cast", "lower-cast"])
def arch(request):
    jaw, base = request.param
    return make_arch(jaw, n_faces=12000, seed=3, base=base)


@pytest.mark.parametrize("seed", [0, 1])
def test_recovers_canonical_frame_after_random_pose(arch, seed):
    pose = _pose(seed)
    moved = arch.mesh.transformed(pose)
    frame = canonical_frame(moved)
    # canonical ∘ pose should be (nearly) the identity rotation: the synthetic arch is canonical
    assert _angle_deg(frame.rotation @ pose[:3, :3]) < 5.0
    assert frame.mode == ("cast" if arch.params["base"] else "intraoral")
    c = frame.apply(moved).face_centroids
    lab = arch.labels
    teeth = lab > 0
    left = teeth & is_left(lab)
    right = teeth & ~is_left(lab)
    assert np.sign(c[left, 0].mean() - c[right, 0].mean()) == left_sign(arch.jaw)
    t = tooth_type(lab)
    assert c[(t >= 1) & (t <= 2), 1].mean() > c[t >= 6, 1].mean()
    assert c[teeth, 2].mean() > c[~teeth, 2].mean()
    # origin at the arch centre: the synthetic arch's own origin (its xy box centre) is close
    origin_of_synth = frame.apply_points(pose[:3, 3][None])[0]
    assert np.abs(origin_of_synth[:2]).max() < 5.0


def test_frame_is_rigid_and_invertible(arch):
    moved = arch.mesh.transformed(_pose(7))
    before = moved.vertices.copy()
    frame = canonical_frame(moved)
    assert isinstance(frame, Frame)
    assert np.isclose(np.linalg.det(frame.rotation), 1.0)
    np.testing.assert_allclose(frame.matrix @ frame.inverse, np.eye(4), atol=1e-10)
    p = moved.vertices[:50]
    np.testing.assert_allclose(frame.restore_points(frame.apply_points(p)), p, atol=1e-9)
    np.testing.assert_array_equal(moved.vertices, before)  # never mutates
    np.testing.assert_array_equal(frame.apply(moved).faces, moved.faces)


def test_inverted_winding_gives_the_same_frame():
    a = make_arch("lower", n_faces=12000, seed=4)
    moved = a.mesh.transformed(_pose(2))
    flipped = Mesh(moved.vertices, moved.faces[:, ::-1])
    f1, f2 = canonical_frame(moved), canonical_frame(flipped)
    assert _angle_deg(f1.rotation @ f2.rotation.T) < 2.0


def test_largest_plane_finds_a_cast_base():
    a = make_arch("upper", n_faces=12000, seed=5, base=True)
    mask, normal = largest_plane(a.mesh)
    assert abs(normal[2]) > 0.99
    assert a.mesh.face_areas[mask].sum() > 0.15 * a.mesh.area
    assert np.ptp(a.mesh.face_centroids[mask, 2]) < 0.1  # flat


@pytest.mark.parametrize("jaw", ["upper", "lower"])
@pytest.mark.parametrize("base", [False, True])
def test_detect_jaw_on_synthetic_arches(jaw, base):
    for seed in (11, 12):
        a = make_arch(jaw, n_faces=12000, seed=seed, base=base)
        moved = a.mesh.transformed(_pose(seed))
        assert detect_jaw(canonical_frame(moved).apply(moved)) == jaw


def test_user_jaw_always_wins():
    a = make_arch("upper", n_faces=8000, seed=13)
    assert resolve_jaw(a.mesh, "auto") == "upper"
    assert resolve_jaw(a.mesh, None) == "upper"
    assert resolve_jaw(a.mesh, "lower") == "lower"
    with pytest.raises(InputError):
        resolve_jaw(a.mesh, "both")


def test_cli_orient(tmp_path, capsys):
    a = make_arch("lower", n_faces=8000, seed=14)
    path = write_ply(tmp_path / "lower.ply", a.mesh.transformed(_pose(5)))
    assert main(["orient", str(path)]) == 0
    assert main(["orient", "--jaw", "upper", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "\tlower (detected" in out[0] and "\tupper (given" in out[1]


def test_left_sign():
    assert left_sign("upper") == 1 and left_sign("lower") == -1


def test_jaw_detector_fit_separates_its_training_features():
    rng = np.random.default_rng(0)
    up = rng.normal([0.95, -1.0, 15.0, 0.0], [0.05, 0.5, 2.0, 0.8], (40, 4))
    lo = rng.normal([0.57, 1.3, 8.0, 1.8], [0.05, 0.5, 2.0, 0.8], (40, 4))
    det = JawDetector().fit(np.vstack([up, lo]), ["upper"] * 40 + ["lower"] * 40)
    pred = det.decision(np.vstack([up, lo])) > 0
    assert pred[:40].mean() > 0.95 and (~pred[40:]).mean() > 0.95
    assert det.weights[0] > 0 and det.weights[1] < 0  # palate coverage → upper; Wilson offset → lower


def test_jaw_features_shape_and_palate_coverage():
    up = make_arch("upper", n_faces=12000, seed=8)
    lo = make_arch("lower", n_faces=12000, seed=8)
    fu, fl = jaw_features(up.mesh), jaw_features(lo.mesh)
    assert fu.shape == (4,) and np.isfinite(fu).all()
    assert fu[0] > fl[0]  # the palate covers the inside of the arch


def test_shared_scans_orient_by_their_labels(shared_data):
    from toothseg.io import read_scan

    for name in ("ios3d/001_upper.ply", "ios3d/001_lower.ply"):
        scan = read_scan(shared_data / name)
        moved = scan.mesh.transformed(_pose(3))
        mc = canonical_frame(moved).apply(moved)
        c, lab = mc.face_centroids, scan.face_labels
        teeth = lab > 0
        dx = c[teeth & is_left(lab), 0].mean() - c[teeth & ~is_left(lab), 0].mean()
        assert np.sign(dx) == left_sign(scan.jaw)
        assert detect_jaw(mc) == scan.jaw




def _heightfield(rx: float, ry: float, n: int = 60) -> Mesh:
    """An open surface z = a ridge over an ellipse of half-axes rx, ry (mm) with cusp-like bumps."""
    u, v = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="ij")
    x, y = rx * 1.3 * u, ry * 1.3 * v
    r2 = (x / rx) ** 2 + (y / ry) ** 2
    z = 6.0 * np.exp(-2.0 * r2) * (1.0 + 0.2 * np.cos(1.5 * x) * np.cos(1.5 * y))
    idx = np.arange(n * n).reshape(n, n)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
    return Mesh(np.c_[x.ravel(), y.ravel(), z.ravel()], np.r_[q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def test_a_straight_segment_is_oriented_and_a_round_layer_refused():
    """A straight segment scanned alone (a ridge of crowns 40 mm long, 10 mm wide) leaves no empty
    sector around its centre: it is taken as a segment, its long axis made canonical x, where the
    rule before refused it; a round crown layer (a dome) is still refused as no dental arch."""
    bar = _heightfield(20.0, 5.0).transformed(_pose(3))
    with pytest.raises(InputError, match="no dental arch"):
        Orienter(segment_aspect=np.inf).frame(bar)
    canon = canonical_frame(bar).apply(bar).face_centroids
    top = canon[:, 2] > np.quantile(canon[:, 2], 0.7)
    extent = np.ptp(canon[top], axis=0)
    assert extent[0] > 2 * extent[1]
    with pytest.raises(InputError, match="no dental arch"):
        canonical_frame(_heightfield(10.0, 10.0).transformed(_pose(4)))
