"""Networks: Table 1 shapes, tasks, feature-space augmentation, training on synthetic arches
(stand-in features built here from the synthetic labels + noise), resume, save/load, bundle."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from toothseg.errors import InputError
from toothseg.fdi import mirror, tooth_type
from toothseg.features import BLOCKS, FEATURE_VERSION, block_ranges, fit_normalizer
from toothseg.features import coords as coords_block
from toothseg.mesh import Mesh
from toothseg.nets import (
    FaceSet, NetBundle, TableOneCNN, TASKS, Trainer, default_model_dir, load_model, predict_proba, save_model,
)
from toothseg.nets.augment import FeatureAugmenter, coord_columns
from toothseg.nets.evaluate import evaluate_sets, summarize
from toothseg.nets.models import MLP, build_net
from toothseg.nets.recipe import train_variant
from toothseg.synth import make_arch

torch.set_num_threads(1)


def _stand_in_features(mesh: Mesh, labels: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Test-only stand-in for the 600 features: noise, plus a fixed random pattern for "tooth" and
    one per tooth type in the geometric blocks (mirror invariant), and the real COORD block."""
    proto = np.random.default_rng(1234).normal(0, 1, (9, 600)).astype(np.float32)
    f = rng.normal(0, 1, (len(labels), 600)).astype(np.float32)
    f += 0.8 * proto[0] * (labels > 0)[:, None] + 0.8 * proto[tooth_type(labels)] * (labels > 0)[:, None]
    lo, hi = coord_columns()
    f[:, lo:hi] = coords_block.compute(mesh)
    return f


@pytest.fixture(scope="module")
def arch_sets() -> tuple[list[FaceSet], list[FaceSet], object]:
    rng = np.random.default_rng(0)
    arches = [make_arch(jaw=("upper", "lower")[i % 2], n_faces=2500, seed=i) for i in range(7)]
    raw = [_stand_in_features(a.mesh, a.labels, rng) for a in arches]
    norm = fit_normalizer(raw[:5])
    sets = [
        FaceSet(f"synth{i}", "synth" if i < 6 else "synth-b", a.jaw, norm.transform(f).astype(np.float16), a.labels,
                a.mesh.face_areas, a.mesh.face_centroids[:, 0].astype(np.float32))
        for i, (a, f) in enumerate(zip(arches, raw))
    ]
    return sets[:5], sets[5:], norm


def _trainer(task: str, **kw) -> Trainer:
    params = dict(task=task, epochs=2, faces_per_scan=400, batch_size=128, patience=5, val_faces_per_scan=400,
                  log=None, progress=False)
    return Trainer(**(params | kw))


def test_table1_architecture() -> None:
    net = TableOneCNN(8)
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(c.kernel_size, c.out_channels) for c in convs] == [((3, 5), 16), ((3, 3), 32), ((3, 3), 64), ((3, 3), 128)]
    assert sum(isinstance(m, torch.nn.MaxPool2d) for m in net.modules()) == 2
    assert sum(isinstance(m, torch.nn.PReLU) for m in net.modules()) == 5
    fcs = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert [(f.in_features, f.out_features) for f in fcs] == [(1024, 100), (100, 8)]
    drop = [m for m in net.modules() if isinstance(m, torch.nn.Dropout)]
    assert len(drop) == 1 and drop[0].p == 0.5
    x = torch.randn(5, 1, 20, 30)
    net.eval()
    assert torch.allclose(net(x), net(x.reshape(5, 600)))
    assert MLP(2)(torch.randn(3, 600)).shape == (3, 2)


def test_ignored_columns_do_not_matter() -> None:
    lo, hi = coord_columns()
    assert hi - lo == 7
    net = build_net("cnn", 17, ((lo, hi),)).eval()
    x = torch.randn(4, 600)
    y = x.clone()
    y[:, lo:hi] = torch.randn(4, hi - lo) * 100
    assert torch.allclose(net(x), net(y))
    z = x.clone()
    z[:, 0] += 5.0
    assert not torch.allclose(net(x), net(z))


def test_tasks() -> None:
    lab = np.array([0, 11, 18, 21, 28, 31, 38, 41, 48])
    assert TASKS["teeth"].targets(lab).tolist() == [0, 1, 1, 1, 1, 1, 1, 1, 1]
    t = TASKS["type"]
    assert t.mask(lab).tolist() == [False] + [True] * 8
    assert t.targets(lab)[1:].tolist() == [0, 7, 0, 7, 0, 7, 0, 7]
    f = TASKS["fdi17"]
    c = f.targets(lab)
    # +x side (classes 9-16) = quadrants 2 and 4: patient's left on an upper jaw, right on a lower
    assert c.tolist() == [0, 1, 8, 9, 16, 1, 8, 9, 16]
    assert f.to_fdi(c[:5], "upper").tolist() == lab[:5].tolist()
    assert f.to_fdi(c[[0, 5, 6, 7, 8]], "lower").tolist() == lab[[0, 5, 6, 7, 8]].tolist()
    # a mirror image swaps the sides and keeps the types
    cm = f.targets(mirror(lab))
    assert np.array_equal(np.where(c > 8, c - 8, np.where(c > 0, c + 8, 0)), cm)
    assert np.array_equal(t.targets(mirror(lab)), t.targets(lab))


def test_mirror_augmentation_matches_mirrored_mesh() -> None:
    a = make_arch(jaw="upper", n_faces=2000, seed=3)
    v = a.mesh.vertices * np.array([-1.0, 1.0, 1.0])
    mirrored = Mesh(v, a.mesh.faces[:, ::-1])
    rng = np.random.default_rng(0)
    raw = _stand_in_features(a.mesh, a.labels, rng)
    norm = fit_normalizer([raw])
    aug = FeatureAugmenter(norm, mirror_p=1.0, yaw_deg=0.0, tilt_deg=0.0, scale=0.0, noise=0.0)
    out, lab = aug(norm.transform(raw), a.labels, rng)
    lo, hi = coord_columns()
    expect = norm.transform(np.concatenate([raw[:, :lo], coords_block.compute(mirrored)], axis=1))
    np.testing.assert_allclose(out[:, lo:hi], expect[:, lo:hi], atol=1e-4)
    np.testing.assert_array_equal(out[:, :lo], norm.transform(raw)[:, :lo])
    np.testing.assert_array_equal(lab, mirror(a.labels))


def test_rotation_augmentation_keeps_radius_and_perturbs_angle() -> None:
    a = make_arch(jaw="lower", n_faces=2000, seed=4)
    raw = _stand_in_features(a.mesh, a.labels, np.random.default_rng(0))
    norm = fit_normalizer([raw])
    aug = FeatureAugmenter(norm, mirror_p=0.0, yaw_deg=10.0, tilt_deg=0.0, scale=0.0, noise=0.0)
    out, lab = aug(norm.transform(raw), a.labels, np.random.default_rng(1))
    lo, _ = coord_columns()
    back = out[:, lo:lo + 7] * norm.std[lo:lo + 7] + norm.mean[lo:lo + 7]
    np.testing.assert_allclose(back[:, 3], raw[:, lo + 3], rtol=1e-4, atol=1e-3)  # rho unchanged
    np.testing.assert_allclose(back[:, 2], raw[:, lo + 2], atol=1e-3)  # z unchanged by a yaw
    dphi = np.angle(np.exp(1j * (back[:, 5] - raw[:, lo + 5])))
    assert 0.02 < np.abs(dphi).mean() < np.radians(10)
    np.testing.assert_array_equal(lab, a.labels)


def test_trainer_learns_teeth_and_types(arch_sets) -> None:
    train, val, norm = arch_sets
    aug = FeatureAugmenter(norm)
    tg = _trainer("teeth", augment=aug).fit(train, val)
    tt = _trainer("type", augment=aug).fit(train, val)
    assert tg.best_val_ > 0.85  # chance: ~0.5
    assert tt.best_val_ > 0.6  # chance: 1/8
    assert len(tg.history_) == 2 and all(np.isfinite(h["loss"]) for h in tg.history_)
    bundle = NetBundle("two-level", {"teeth": tg.net_, "type": tt.net_}, norm)
    summary = summarize(evaluate_sets(bundle, val))
    assert set(summary) == {"synth", "synth-b", "all"}
    assert summary["all"]["teeth"] > 0.85 and summary["all"]["type"] > 0.6
    # FDI area accuracy (Eq. 12: side from x, type from the type net) 0.9722 on these val arches when
    # this floor was set; 0.93 leaves margin (a left/right swap or a type shifted by one falls far below)
    assert summary["all"]["fdi"] >= 0.93


def test_one_level_weighted_mlp(arch_sets) -> None:
    train, val, _ = arch_sets
    wlf = _trainer("fdi17", arch="mlp", balanced=False, class_weighted=True, epochs=4, faces_per_scan=800)
    wlf.fit(train, val)
    assert wlf.best_val_ > 0.4  # chance for 17 classes is far lower
    assert wlf.net_.n_classes == 17
    w = wlf._class_weights(train).numpy()
    assert 0 < w[0] < w[1:][w[1:] > 0].min()  # gingiva, the largest class, weighs least


def test_resume_gives_the_same_network(arch_sets, tmp_path) -> None:
    train, val, _ = arch_sets
    straight = _trainer("teeth", faces_per_scan=150).fit(train, val)
    ck = tmp_path / "ck.pt"
    _trainer("teeth", faces_per_scan=150, epochs=1, checkpoint=ck).fit(train, val)
    resumed = _trainer("teeth", faces_per_scan=150, checkpoint=ck, resume=True).fit(train, val)
    assert [h["epoch"] for h in resumed.history_] == [1, 2]
    for a, b in zip(straight.net_.state_dict().values(), resumed.net_.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="other parameters"):
        _trainer("teeth", faces_per_scan=151, checkpoint=ck, resume=True).fit(train, val)


def test_save_load_and_version_check(arch_sets, tmp_path) -> None:
    train, val, norm = arch_sets
    torch.manual_seed(0)
    nets = {"teeth": build_net("cnn", 2).eval(), "type": build_net("cnn", 8).eval()}
    d = save_model(NetBundle("two-level", nets, norm, {"note": "x"}), tmp_path / "m")
    m = load_model(d)
    assert m.variant == "two-level" and m.meta["note"] == "x" and m.meta["feature_version"] == FEATURE_VERSION
    a = make_arch(jaw="upper", n_faces=2000, seed=9)
    feats = _stand_in_features(a.mesh, a.labels, np.random.default_rng(2))
    p_teeth, p_type = predict_proba(m, a.mesh, feats)
    assert p_teeth.shape == (a.mesh.n_faces, 2) and p_type.shape == (a.mesh.n_faces, 8)
    np.testing.assert_allclose(p_teeth.sum(1), 1.0, atol=1e-5)
    ref = torch.softmax(nets["teeth"](torch.from_numpy(norm.transform(feats))), 1).detach().numpy()
    np.testing.assert_allclose(p_teeth, ref, atol=1e-5)
    with pytest.raises(InputError, match="features of shape"):
        predict_proba(m, a.mesh, feats[:-1])
    meta = json.loads((d / "meta.json").read_text())
    meta["feature_version"] = "0-old"
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="feature version '0-old'"):
        load_model(d)
    with pytest.raises(InputError, match="no trained model"):
        load_model(tmp_path / "nothing")


def test_bundled_model(tmp_path) -> None:
    d = default_model_dir()
    assert (d / "meta.json").is_file(), "the bundled model is missing from the package"
    m = load_model()
    assert set(m.nets) == {"teeth", "type"} and m.meta["training_command"].startswith("toothseg train")
    assert m.meta["feature_version"] == FEATURE_VERSION
    size = sum(p.stat().st_size for p in d.iterdir())
    assert size < 5e6
    shutil.copytree(d, tmp_path / "copy")
    a = make_arch(jaw="lower", n_faces=2000, seed=5)
    p_teeth, p_type = predict_proba(load_model(tmp_path / "copy"), a.mesh, np.zeros((a.mesh.n_faces, 600), np.float32))
    assert np.isfinite(p_teeth).all() and np.isfinite(p_type).all()


def test_bundled_models_by_name(tmp_path, monkeypatch) -> None:
    """``default`` is the MLP hierarchy, ``two-level`` the paper's CNNs; a name is a bundled model
    unless a folder of that name exists where it is given."""
    assert load_model().variant == "nn" and load_model("default").variant == "nn"
    paper = load_model("two-level")
    assert paper.variant == "two-level" and all(isinstance(n, TableOneCNN) for n in paper.nets.values())
    monkeypatch.chdir(tmp_path)
    (tmp_path / "two-level").mkdir()
    with pytest.raises(InputError, match="no trained model"):
        load_model("two-level")


def _cache_features(cache, path, labels: np.ndarray, rng: np.random.Generator) -> None:
    """Stand-in features of the canonical mesh of the file ``path`` into ``cache``."""
    from toothseg.io import read_mesh
    from toothseg.orient import canonical_frame

    mesh = read_mesh(path)  # as training reads it (float32 vertices)
    canon = canonical_frame(mesh).apply(mesh)
    cache.put(canon, _stand_in_features(canon, labels, rng))


def _mini_data(tmp_path):
    """A miniature shared-data folder (3 train and 2 val synthetic arches as PLY + manifest) and a
    feature cache holding stand-in features for their canonical meshes."""
    from toothseg.features import FeatureCache
    from toothseg.io import write_ply

    data, cache = tmp_path / "data", FeatureCache(tmp_path / "cache")
    (data / "synth").mkdir(parents=True)
    rows = ["file,source,jaw,vertices,faces,teeth,split"]
    rng = np.random.default_rng(0)
    for i, split in enumerate(["train"] * 3 + ["val"] * 2):
        a = make_arch(jaw=("upper", "lower")[i % 2], n_faces=2000, seed=20 + i)
        name = f"synth/{i:03d}_{a.jaw}.ply"
        write_ply(data / name, a.mesh, face_labels=a.labels)
        _cache_features(cache, data / name, a.labels, rng)
        teeth = " ".join(str(t) for t in np.unique(a.labels[a.labels > 0]))
        rows.append(f"{name},synth,{a.jaw},{a.mesh.n_vertices},{a.mesh.n_faces},{teeth},{split}")
    (data / "manifest.csv").write_text("\n".join(rows) + "\n")
    return data, cache


def test_cli_train_end_to_end(tmp_path, capsys) -> None:
    """`toothseg train` on a miniature data folder (synthetic arches written as PLY + manifest),
    with the feature cache pre-filled with stand-in features for the canonical meshes."""
    from toothseg.cli import main

    data, cache = _mini_data(tmp_path)
    out = tmp_path / "model"
    args = ["train", "--data", str(data), "--out", str(out), "--epochs", "1", "--faces-per-scan", "300",
            "--cache", str(cache.directory)]
    assert main(args) == 0
    m = load_model(out)
    assert m.meta["training_command"].startswith(f"toothseg train --data {data} --out {out}")
    assert m.meta["train_scans"] == 3 and m.meta["val_scans"] == 2
    assert set(m.meta["val"]["all"]) == {"scans", "teeth", "type", "fdi"} and m.meta["val"]["all"]["scans"] == 2
    assert len(list(cache.directory.glob("*.npy"))) == 5  # every canonical mesh found its cached features
    from toothseg.numbering import load_arch_model

    assert (out / "arch.json").is_file()
    arch = load_arch_model(out)  # the numbering's statistics, fitted on the 3 train arches
    assert arch.stats_["upper"]["present"][7] > 0.9 and arch.stats_["lower"]["present"][7] > 0.9
    assert arch.stats_["upper"]["present"][0] < 0.05  # no third molars here; the bundled model has 0.09
    assert main(args + ["--resume"]) == 0  # everything already done: loads the checkpoints
    assert main(["train", "--data", str(data), "--out", str(out), "--variant", "nope"]) == 2
    manifest = data / "manifest.csv"  # other training scans: the checkpoints are not resumed on them
    lines = manifest.read_text().splitlines()
    manifest.write_text("\n".join(lines[:1] + lines[2:]) + "\n")
    capsys.readouterr()
    assert main(args + ["--resume"]) == 2
    assert "written with other parameters (data_id" in capsys.readouterr().err


def test_crown_pools_of_partial_arches(tmp_path) -> None:
    """With ``partial``, the crown network's train pools add the crowns of one partial arch per train scan
    (each crop in its own frame, at least two crowns and two gingiva patches each)."""
    from toothseg.crowns import dataset_pools

    data, _ = _mini_data(tmp_path)
    whole = dataset_pools(data, "train")
    both = dataset_pools(data, "train", partial=True)
    assert len(both) >= len(whole) + 3 * 2 and sum(p.cls > 0 for p in both) > sum(p.cls > 0 for p in whole)


def test_cli_train_with_mesh_augmentation(tmp_path) -> None:
    """`toothseg train --augment trim`: every train scan gets a trimmed variant whose features are
    computed (and cached) beside its own; val scans get none; the command and meta say so."""
    from toothseg.cli import main

    data, cache = _mini_data(tmp_path)
    out = tmp_path / "model"
    assert main(["train", "--data", str(data), "--out", str(out), "--epochs", "1", "--faces-per-scan", "300",
                 "--cache", str(cache.directory), "--augment", "trim"]) == 0
    m = load_model(out)
    assert m.meta["mesh_augment"] == ["trim"] and m.meta["train_scans"] == 3 and m.meta["val_scans"] == 2
    assert m.meta["training_command"].endswith("--augment trim")
    assert len(list(cache.directory.glob("*.npy"))) == 5 + 3  # three trimmed train scans, no val variant
    assert main(["train", "--data", str(data), "--out", str(out), "--augment", "nope"]) == 2
    plain = tmp_path / "plain"
    assert main(["train", "--data", str(data), "--out", str(plain), "--epochs", "1", "--faces-per-scan", "300",
                 "--cache", str(cache.directory), "--no-feature-augment"]) == 0
    m = load_model(plain)
    assert m.meta["feature_augment"] is False and m.meta["mesh_augment"] == []
    assert m.meta["training_command"].endswith("--no-feature-augment")


def test_cli_train_with_a_reviewed_folder(tmp_path, capsys) -> None:
    """`toothseg train --data SHARED --data REVIEWED`: the reviewed folder's scans whose summary row
    says reviewed = yes join the train split as source 'reviewed'; the others are left out."""
    from toothseg.batch import SUMMARY, Row, write_summary
    from toothseg.cli import main
    from toothseg.data import SharedDataset
    from toothseg.io import write_ply, write_teeth3ds_json

    data, cache = _mini_data(tmp_path)
    reviewed = tmp_path / "reviewed"
    reviewed.mkdir()
    rows, rng = {}, np.random.default_rng(1)
    for i, done in enumerate((True, False)):
        a = make_arch(jaw="lower", n_faces=2000, seed=40 + i)
        write_ply(reviewed / f"r{i}.ply", a.mesh, a.labels)
        write_teeth3ds_json(reviewed / f"r{i}.json", a.mesh, a.labels, a.jaw, f"r{i}", {"reviewed": done})
        _cache_features(cache, reviewed / f"r{i}.ply", a.labels, rng)
        rows[f"/in/r{i}.stl"] = Row(Path(f"/in/r{i}.stl"), "ok", a.jaw, a.teeth, 0.5, True, reviewed=done,
                                    outputs=(f"r{i}.ply", f"r{i}.json"))
    write_summary(reviewed / SUMMARY, rows)

    items = SharedDataset([data, reviewed], split="train")
    assert [(e.file, e.source, e.split, e.jaw) for e in items.entries][-1] == ("r0.ply", "reviewed", "train", "lower")
    assert len(items) == 4 and np.array_equal(items[3].labels, make_arch("lower", n_faces=2000, seed=40).labels)
    assert not SharedDataset(reviewed, split="val").entries

    out = tmp_path / "model"
    args = ["train", "--data", str(data), "--data", str(reviewed), "--out", str(out), "--epochs", "1",
            "--faces-per-scan", "300", "--cache", str(cache.directory)]
    assert main(args) == 0
    m = load_model(out)
    assert m.meta["train_scans"] == 4 and m.meta["val_scans"] == 2 and m.meta["sources"] == ["reviewed", "synth"]
    assert m.meta["training_command"].startswith(f"toothseg train --data {data} --data {reviewed} --out {out}")
    assert main(["train", "--data", str(reviewed), "--out", str(tmp_path / "m2")]) == 2  # no val scans
    # a reviewed copy of a val scan (segmented, corrected, marked reviewed) is refused before any training
    from toothseg.io import read_scan

    val = read_scan(data / "synth/003_lower.ply")
    write_ply(reviewed / "r0.ply", val.mesh, val.face_labels)
    capsys.readouterr()
    assert main(["train", "--data", str(data), "--data", str(reviewed), "--out", str(tmp_path / "m4")]) == 2
    assert "reviewed copy of the val/test scan synth/003_lower.ply" in capsys.readouterr().err
    assert main(["train", "--data", str(data), "--data", str(tmp_path), "--out", str(tmp_path / "m3")]) == 2


def test_a_model_without_blocks_names_what_it_reads(arch_sets, tmp_path) -> None:
    """Dropped blocks are saved as zero-mask runs, read back as the blocks the model reads (what
    segmenting computes), and the older one-range ``ignore`` still loads."""
    _, _, norm = arch_sets
    ignore = block_ranges(["AGD", "SDF", "DMS"])
    nets = {"teeth": build_net("mlp", 2, ignore).eval(), "type": build_net("mlp", 8, ignore).eval()}
    d = save_model(NetBundle("nn", nets, norm), tmp_path / "m")
    meta = json.loads((d / "meta.json").read_text())
    assert meta["tasks"]["teeth"]["ignore"] == [[382, 493]]  # AGD, SDF and DMS are neighbours
    for inference in (False, True):
        assert load_model(d, inference=inference).blocks == ("CUR", "PCA", "SC", "SI", "COORD")
    meta["tasks"]["teeth"]["ignore"] = meta["tasks"]["type"]["ignore"] = [593, 600]  # as older models wrote it
    (d / "meta.json").write_text(json.dumps(meta))
    assert isinstance(load_model(d).nets["teeth"], MLP)


def test_unknown_or_every_block_dropped_is_refused(tmp_path) -> None:
    for drop, msg in ((["XYZ"], "unknown feature block"), ([b for b, _ in BLOCKS], "every feature block")):
        with pytest.raises(InputError, match=msg):
            train_variant(tmp_path / "no-data", tmp_path / "m", variant="nn", drop_blocks=drop)
