"""benchmarks/peers (issue #14): the shared cells, the training loop and MeshSegNet, on synthetic arches."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "peers"))

import cells as C  # noqa: E402
import meshsegnet as msn  # noqa: E402
import train  # noqa: E402
from toothseg.fdi import jaw_labels, quadrant  # noqa: E402
from toothseg.mesh import Mesh  # noqa: E402
from toothseg.synth import make_arch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def arches():
    return [make_arch(j, n_faces=n, seed=s) for s, j, n in ((0, "upper", 12000), (1, "lower", 8000))]


@pytest.fixture(scope="module")
def arch_cells(arches):
    return [C.prepare(a.mesh, a.labels, a.jaw) for a in arches]


def _pose(seed: int) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    m[:3, 3] = np.random.default_rng(seed).uniform(-30, 30, 3)
    return m


@pytest.mark.parametrize("jaw", ["upper", "lower"])
def test_class_round_trip_and_sides(jaw, arches, arch_cells):
    fdi = np.array([0] + jaw_labels(jaw))
    cls = C.fdi_to_class(fdi, jaw)
    assert sorted(cls.tolist()) == list(range(17))
    assert np.array_equal(C.class_to_fdi(cls, jaw), fdi)
    other = jaw_labels("lower" if jaw == "upper" else "upper")
    with pytest.raises(ValueError):
        C.fdi_to_class(np.array(other[:1]), jaw)
    # classes 1..8 lie at canonical −x, 9..16 at +x, on both jaws
    c = arch_cells[0 if jaw == "upper" else 1]
    x = c.centroids[:, 0]
    assert np.all(x[(c.labels >= 1) & (c.labels <= 8)] < 5) and np.all(x[c.labels >= 9] > -5)
    assert x[(c.labels >= 1) & (c.labels <= 8)].mean() < -10 < 10 < x[c.labels >= 9].mean()


def test_prepare_cells(arches, arch_cells):
    for a, c in zip(arches, arch_cells):
        assert c.n <= C.N_CELLS and c.inputs.shape == (c.n, 15) and c.inputs.dtype == np.float32
        assert np.isfinite(c.inputs).all() and c.labels.shape == (c.n,) and c.jaw == a.jaw
        assert np.allclose(c.inputs[:, :12].mean(axis=0)[9:], 0, atol=0.1)  # centroids centred
        assert 0.5 < c.inputs[:, 12:].std(axis=0).min() < 1.5
        # labels carried from the nearest original face: the cells' classes are the arch's teeth
        assert set(C.class_to_fdi(np.unique(c.labels), a.jaw).tolist()) <= set(a.teeth) | {0}
    small = make_arch("upper", n_faces=6000, seed=4)
    c = C.prepare(small.mesh, small.labels, "upper")
    assert c.n == small.mesh.n_faces and np.array_equal(C.class_to_fdi(c.labels, "upper"), small.labels)


def test_sample_cells_keeps_teeth(arch_cells):
    c = arch_cells[0]
    idx = C.sample_cells(c, 6000, np.random.default_rng(0))
    assert len(idx) == 6000 == len(np.unique(idx))
    assert np.array_equal(np.sort(idx[c.labels[idx] > 0]), np.flatnonzero(c.labels > 0))


def test_adjacency_is_the_row_normalised_radius_graph():
    pts = np.random.default_rng(0).uniform(0, 1, (300, 3))
    pts = (pts - pts.min(axis=0)) / np.ptp(pts, axis=0)  # already min-max scaled, as adjacency scales
    a = msn.adjacency(pts, 0.2).dense().numpy()
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    ref = (d < 0.2).astype(np.float64)
    ref /= ref.sum(axis=1, keepdims=True)
    assert np.allclose(a, ref, atol=1e-6)
    # the two radii of one batch come from one search and are block-diagonal over the scans
    g = msn.neighbourhoods(pts, (0.1, 0.2))
    assert [len(ind) for _, ind in g] == [int((d < r).sum()) for r in (0.1, 0.2)]
    blocks = msn._adjacency([g[0], g[0]]).dense().numpy()
    assert np.allclose(blocks[:300, :300], blocks[300:, 300:]) and not blocks[:300, 300:].any()


def test_sap_after_conv_is_the_same_and_backprop_through_sparse():
    pts = np.random.default_rng(1).uniform(0, 1, (200, 3))
    a = msn.adjacency(pts, 0.15)
    layer = torch.nn.Linear(8, 4)
    x = torch.randn(200, 8, requires_grad=True)
    ad = a.dense()
    assert torch.allclose(layer(ad @ x), a.apply(layer(x)), atol=1e-5)
    a.apply(x).square().sum().backward()
    g_sparse = x.grad.clone()
    x.grad = None
    (ad @ x).square().sum().backward()
    assert torch.allclose(g_sparse, x.grad, atol=1e-5)


def test_forward_shape_and_training_lowers_the_loss(arch_cells):
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    idx = [C.sample_cells(c, 150, rng) for c in arch_cells]
    batch = msn.batch_of(arch_cells, idx)
    target = torch.from_numpy(np.stack([c.labels[i] for c, i in zip(arch_cells, idx)]))
    net = msn.build(17)
    assert net(batch).shape == (2, 17, 150)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, amsgrad=True)
    losses = [train.optimizer_step(msn, net, opt, batch, target) for _ in range(6)]
    assert losses[-1] < losses[0] - 0.03


def test_generalized_dice_loss():
    target = torch.tensor([[0, 0, 1, 2, 2, 2]])
    perfect = torch.nn.functional.one_hot(target, 3).transpose(1, 2).float() * 50
    assert msn.loss(perfect, target).item() < 0.01
    assert msn.loss(torch.zeros(1, 3, 6), target).item() > 0.3
    assert msn.generalized_dice_loss(perfect, target, "sudre").item() < 0.01
    with pytest.raises(ValueError):
        msn.generalized_dice_loss(perfect, target, "other")


def test_graph_cut_removes_an_isolated_wrong_cell(arch_cells):
    c = arch_cells[0]
    probs = np.full((c.n, 17), 0.02 / 16)
    probs[np.arange(c.n), c.labels] = 0.98
    tooth = np.flatnonzero(c.labels == 3)
    # a cell well inside tooth 3 whose neighbours are all tooth 3, made to say tooth 11
    fa = c.mesh.face_adjacency
    inside = [f for f in tooth if np.all(c.labels[fa[(fa == f).any(axis=1)]] == 3)]
    f = inside[len(inside) // 2]
    probs[f] = 0.01 / 15
    probs[f, 11], probs[f, 3] = 0.7, 0.29
    assert probs.argmax(axis=1)[f] == 11
    out = msn.postprocess(c, probs)
    assert out[f] == 3 and np.mean(out == c.labels) > 0.99


def _oracle():
    """A stand-in model module: class 1 (canonical −x) or 9 (+x) from each cell's centroid."""

    def batch_of(cells, idx):
        return {"x": torch.from_numpy(cells[0].centroids[:, 0]).float()}

    class Model(torch.nn.Module):
        def forward(self, batch):
            x = batch["x"]
            logits = torch.zeros(1, 17, len(x))
            logits[0, 1], logits[0, 9] = -x, x
            return logits

    mod = SimpleNamespace(NAME="oracle", batch_of=batch_of, postprocess=lambda cells, p: p.argmax(axis=1))
    return mod, Model()


@pytest.mark.parametrize("jaw", ["upper", "lower"])
def test_segment_labels_every_input_face_in_input_order(jaw):
    a = make_arch(jaw, n_faces=20000, seed=5)
    perm = np.random.default_rng(0).permutation(a.mesh.n_faces)
    moved = Mesh(a.mesh.transformed(_pose(2)).vertices, a.mesh.faces[perm])
    mod, model = _oracle()
    labels, got_jaw = train.PeerSegmenter(mod, model, {}).segment(moved)
    assert got_jaw == jaw and labels.shape == (moved.n_faces,)
    assert set(np.unique(labels).tolist()) <= set(jaw_labels(jaw))
    gt = a.labels[perm]
    teeth = gt > 0
    assert np.mean(quadrant(labels[teeth]) == quadrant(gt[teeth])) > 0.97


def test_without_frame_the_cells_keep_the_scans_coordinates(arches):
    a = arches[1]
    moved = a.mesh.transformed(_pose(3))
    raw, framed = C.prepare(moved, a.labels, None, frame=False), C.prepare(moved, a.labels, None)
    assert raw.jaw == framed.jaw == a.jaw and np.array_equal(raw.matrix, np.eye(4))
    lo, hi = moved.vertices.min(axis=0), moved.vertices.max(axis=0)
    assert np.all((raw.centroids >= lo - 1e-9) & (raw.centroids <= hi + 1e-9))
    assert not np.allclose(raw.centroids.mean(axis=0), framed.centroids.mean(axis=0), atol=5)
    assert abs(raw.areas.sum() - framed.areas.sum()) < 1e-3 * framed.areas.sum()
    assert np.bincount(raw.labels, minlength=17).astype(bool).tolist() == np.bincount(framed.labels, minlength=17).astype(bool).tolist()


def test_a_model_trained_with_rotations_segments_in_the_scans_own_frame():
    """The oracle reads canonical x; on an arch turned 180° about its vertical axis it is right in the
    canonical frame and wrong on every side in the scan's own (``meta["rotate"]``)."""
    a = make_arch("lower", n_faces=8000, seed=8)
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    turned = a.mesh.transformed(m)
    mod, model = _oracle()
    teeth = a.labels > 0
    side = {}
    for rotate in (False, True):
        labels, _ = train.PeerSegmenter(mod, model, {"rotate": rotate}).segment(turned, "lower")
        side[rotate] = np.mean(quadrant(labels[teeth]) == quadrant(a.labels[teeth]))
    assert side[False] > 0.97 and side[True] < 0.03


def test_train_writes_model_curves_meta_and_load_segments(tmp_path):
    small = [make_arch(j, n_faces=3000, seed=s) for s, j in ((6, "upper"), (7, "lower"))]
    scans = [C.prepare(a.mesh, a.labels, a.jaw) for a in small]
    out = tmp_path / "run"
    meta = train.train("meshsegnet", out, epochs=2, threads=1, train_cells=scans, val_cells=scans[:1],
                       overrides={"batch_size": 2, "n_cells": 300}, command="test")
    curves = json.loads((out / "curves.json").read_text())
    assert [r["epoch"] for r in curves] == [1, 2] and all(np.isfinite(r["loss"]) for r in curves)
    saved = json.loads((out / "meta.json").read_text())
    assert saved["model"] == "MeshSegNet" and saved["prep_version"] == C.PREP_VERSION
    assert saved["val_accuracy"] == max(r["val_accuracy"] for r in curves) == meta["val_accuracy"]
    # two epochs, then two more by --resume: the same curves and weights as four epochs in one run
    kw = dict(threads=1, train_cells=scans, val_cells=scans[:1], overrides={"batch_size": 2, "n_cells": 300}, command="test")
    train.train("meshsegnet", tmp_path / "four", epochs=4, **kw)
    train.train("meshsegnet", out, epochs=4, resume=True, **kw)
    four, resumed = (json.loads((d / "curves.json").read_text()) for d in (tmp_path / "four", out))
    assert [r["epoch"] for r in resumed] == [1, 2, 3, 4]
    assert np.allclose([r["loss"] for r in resumed], [r["loss"] for r in four], rtol=1e-5)
    last = [torch.load(d / "checkpoint.pt", weights_only=False)["model"] for d in (tmp_path / "four", out)]
    assert all(torch.allclose(last[0][k].float(), last[1][k].float(), atol=1e-5) for k in last[0])
    assert json.loads((out / "meta.json").read_text())["resumed_after_epoch"] == 2
    with pytest.raises(ValueError, match="another run"):
        train.train("meshsegnet", out, epochs=5, resume=True, seed=1, **kw)
    seg = train.load(out)
    labels, jaw = seg.segment(small[1].mesh)  # no labels given
    assert labels.shape == (small[1].mesh.n_faces,) and jaw == "lower"
    assert set(np.unique(labels).tolist()) <= set(jaw_labels("lower")) | {0}
