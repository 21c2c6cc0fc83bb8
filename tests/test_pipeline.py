"""End to end with the bundled model: order kept, pose-independent, files written, bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toothseg.fdi import jaw_labels
from toothseg.io import read_scan, write_ply
from toothseg.metrics import teeth_gingiva_accuracy
from toothseg.pipeline import Segmenter, segment_file
from toothseg.synth import make_arch


@pytest.fixture(scope="module")
def segmenter() -> Segmenter:
    return Segmenter()


@pytest.fixture(scope="module")
def arch():
    return make_arch("upper", n_faces=9000, seed=3)


@pytest.fixture(scope="module")
def result(segmenter, arch):
    return segmenter.segment(arch.mesh)


def test_labels_on_every_input_face(result, arch) -> None:
    assert result.labels.shape == (arch.mesh.n_faces,)
    assert set(np.unique(result.labels)) <= {0, *jaw_labels("upper")}
    assert ((result.confidence >= 0) & (result.confidence <= 1)).all()
    assert result.jaw == "upper"
    assert set(result.stages) == {"cnn", "graphcut", "sticky", "refined"}
    assert len(result.teeth) >= 8
    # a model trained on real scans still separates teeth from gingiva on a synthetic arch
    assert teeth_gingiva_accuracy(arch.mesh, result.labels, arch.labels) > 0.85


def test_same_labels_in_any_pose(segmenter, arch, result) -> None:
    rot = Rotation.random(random_state=5).as_matrix()
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = [40.0, -12.0, 7.0]
    moved = segmenter.segment(arch.mesh.transformed(m))
    same = arch.mesh.face_areas[moved.labels == result.labels].sum() / arch.mesh.area
    assert same > 0.99
    np.testing.assert_allclose(moved.frame.matrix[:3, :3] @ rot, result.frame.matrix[:3, :3], atol=1e-3)


def test_large_scan_is_simplified_and_back_projected(segmenter) -> None:
    big = make_arch("lower", n_faces=40000, seed=4)
    seg = segmenter.segment(big.mesh, jaw="lower")
    assert seg.n_simplified < big.mesh.n_faces
    assert seg.labels.shape == (big.mesh.n_faces,)
    assert seg.jaw == "lower"
    assert seg.teeth == sorted(set(np.unique(big.labels)) - {0})  # every tooth found and numbered
    # area accuracy of the back-projected labels 0.9950 when this floor was set; 0.97 leaves margin
    assert np.average(seg.labels == big.labels, weights=big.mesh.face_areas) >= 0.97


def test_coarse_scan_is_upsampled_to_the_working_resolution(segmenter) -> None:
    """A 5k-face arch, a third of the working resolution: without upsampling the teeth/gingiva cut
    (Eq. 8 at a λ tuned for 16k faces) leaves no tooth at all."""
    coarse = make_arch("upper", n_faces=5000, seed=2)
    res = segmenter.segment(coarse.mesh, jaw="upper")
    assert res.n_simplified >= 8000
    assert len(res.teeth) >= 12
    assert np.average(res.labels == coarse.labels, weights=coarse.mesh.face_areas) > 0.9


def test_segment_file_keeps_input_order_and_file(tmp_path: Path, segmenter) -> None:
    a = make_arch("upper", n_faces=6000, seed=8)
    rng = np.random.default_rng(0)
    perm = rng.permutation(a.mesh.n_faces)  # faces in an arbitrary order
    src = tmp_path / "in" / "P7_upper.ply"
    from toothseg.mesh import Mesh

    mesh = Mesh(a.mesh.vertices, a.mesh.faces[perm])
    write_ply(src, mesh)
    before = src.read_bytes()
    seg, written = segment_file(src, tmp_path / "out", segmenter)
    assert src.read_bytes() == before
    assert [p.name for p in written] == ["P7_upper.ply", "P7_upper.json"]
    out = read_scan(written[0])
    np.testing.assert_array_equal(out.mesh.faces, mesh.faces)
    np.testing.assert_allclose(out.mesh.vertices, mesh.vertices, atol=1e-5)
    np.testing.assert_array_equal(out.face_labels, seg.labels)
    js = read_scan(written[0]).jaw
    assert js == "upper"


def test_cli_segment_bad_input(tmp_path: Path) -> None:
    bad = tmp_path / "broken.stl"
    bad.write_bytes(b"solid nothing\n")
    r = subprocess.run([sys.executable, "-m", "toothseg.cli", "segment", str(bad), "-o", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert [l for l in r.stderr.splitlines() if "error" in l][0].startswith("toothseg: error:")
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_demo_writes_everything(tmp_path: Path) -> None:
    from toothseg.demo import run_demo

    paths, scores = run_demo(tmp_path, n_faces=8000, seed=1)
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
    assert {p.suffix for p in paths} == {".ply", ".json", ".png", ".html"}  # the report page too
    # area accuracy (Eq. 12) 0.9919 on this 8,000-face arch (seed 1) with the bundled model when this
    # floor was set (the 30k-face `make demo`: 0.9955); the networks of feature version 3: 0.9661, two
    # premolars merged (the 30k demo 0.9961); 0.95 leaves margin for platform noise
    assert scores["accuracy"] >= 0.95
    assert read_scan(paths[0]).face_labels is None  # the demo's input is a plain, unlabelled scan


def test_reversed_occlusal_direction_is_turned_over(monkeypatch):
    """An orientation that returns the frame upside down (occlusal z reversed): the teeth found sit
    below the gingiva, the pipeline tries the scan the other way up, keeps that, says so, and labels
    it as it labels the rightly oriented scan."""
    import toothseg.pipeline as pipeline
    from toothseg.metrics import face_accuracy
    from toothseg.orient import Frame, canonical_frame
    from toothseg.synth import make_arch

    a = make_arch("lower", n_faces=12000, seed=4)
    right = pipeline.Segmenter(refine=False).segment(a.mesh)
    monkeypatch.setattr(pipeline, "canonical_frame",
                        lambda m, **kw: Frame(np.diag([-1.0, 1.0, -1.0, 1.0]) @ canonical_frame(m, **kw).matrix, "intraoral"))
    turned = pipeline.Segmenter(refine=False).segment(a.mesh)
    assert any("occlusal direction reversed" in r for r in turned.repairs)
    assert turned.jaw == "lower" and face_accuracy(a.mesh, turned.labels, a.labels) > 0.97
    assert np.mean(turned.labels == right.labels) > 0.99
    assert pipeline.crown_lift(turned.frame.apply(a.mesh), turned.labels > 0) > pipeline.MIN_CROWN_LIFT


def test_a_model_directory_gives_every_file(tmp_path: Path, arch) -> None:
    """``Segmenter(model=DIR)`` reads DIR's networks, chain model, crown network and review model,
    also after the networks are loaded (and from a NetBundle loaded from DIR)."""
    import json
    import shutil

    from toothseg.nets import load_model
    from toothseg.nets.predict import default_model_dir

    d = shutil.copytree(default_model_dir(), tmp_path / "m")
    for name, edit in (("arch.json", lambda j: j["params"].update(crown_weight=5.0)),
                       ("review.json", lambda j: j.update(threshold=-1.0)),
                       ("crowns.json", lambda j: j["params"].update(n_points=256))):
        j = json.loads((d / name).read_text())
        edit(j)
        (d / name).write_text(json.dumps(j))
    for model in (d, load_model(d, inference=True)):
        seg = Segmenter(model=model)
        out = seg.segment(arch.mesh)
        assert seg.arch.crown_weight == 5.0 and seg.review.threshold_ == -1.0 and seg.crowns.n_points == 256
        assert out.needs_review  # every doubt is over a threshold of -1


def test_described_faces_coarse_to_fine(monkeypatch, arch, result) -> None:
    """With ``feature_spacing`` the networks see a Poisson-disc subset, then a subset of the disputed
    faces at the next spacing (0: all of them); the labels stay near those of every face described
    (the default's: 99.9 % of the area when this was written)."""
    from scipy.spatial import cKDTree

    from toothseg.features import FaceFeatures
    from toothseg.pipeline import FEATURE_SPACING_MM

    passes: list[np.ndarray] = []
    call = FaceFeatures.__call__
    monkeypatch.setattr(FaceFeatures, "__call__", lambda self, faces=None: passes.append(
        np.arange(self.mesh.n_faces) if faces is None else np.asarray(faces)) or call(self, faces))
    every = Segmenter(feature_spacing=None).segment(arch.mesh)
    assert len(passes) == 1 and len(passes[0]) == result.n_simplified
    for spacing in (FEATURE_SPACING_MM, (0.8, 0.0)):
        passes.clear()
        seg = Segmenter(feature_spacing=spacing).segment(arch.mesh)
        assert len(passes) == len(spacing) and not np.intersect1d(*passes).size
        assert sum(map(len, passes)) < 0.8 * arch.mesh.n_faces
        assert seg.teeth == every.teeth
        assert np.average(seg.labels == every.labels, weights=arch.mesh.face_areas) > 0.98
    passes.clear()
    Segmenter(feature_spacing=(1.2, 0.8)).segment(arch.mesh)
    mesh = Segmenter()._simplifier().network_mesh(result.frame.apply(arch.mesh))
    for faces, spacing in zip(passes, (1.2, 0.8)):  # each pass a Poisson-disc subset at its spacing
        assert not cKDTree(mesh.face_centroids[faces]).query_pairs(spacing - 1e-9)


def test_disputed_faces() -> None:
    from toothseg.pipeline import disputed

    teeth = np.array([[0, 0, 0], [0, 1, 1], [1, 1, 1], [1, 1, 1]])
    types = np.array([[3, 5, 7], [0, 2, 2], [2, 2, 2], [2, 2, 3]])
    assert disputed(teeth, types).tolist() == [False, True, False, True]
