"""Inference without torch (:mod:`toothseg.nets.inference`): the state-dict reader, the NumPy MLP
against torch's, the loader's choice, and a segment process that never imports torch."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from toothseg.nets import build_net, class_probabilities, load_model
from toothseg.nets.inference import NumpyMLP, read_state_dict
from toothseg.nets.predict import default_model_dir


def test_state_dict_reader_matches_torch(tmp_path) -> None:
    for task in ("teeth", "type"):
        path = default_model_dir() / f"{task}.pt"
        ours, ref = read_state_dict(path), torch.load(path, weights_only=True)
        assert list(ours) == list(ref)
        for k, v in ref.items():
            assert ours[k].dtype == v.numpy().dtype and np.array_equal(ours[k], v.numpy()), k
    # a non-contiguous tensor (a transposed view) keeps its strides' meaning
    t = torch.arange(12, dtype=torch.float64).reshape(3, 4)
    torch.save({"a": t.t(), "b": torch.tensor([1, 2], dtype=torch.int64)}, tmp_path / "x.pt")
    back = read_state_dict(tmp_path / "x.pt")
    assert np.array_equal(back["a"], t.t().numpy()) and back["b"].tolist() == [1, 2]


def test_state_dict_reader_refuses_other_objects(tmp_path) -> None:
    torch.save({"net": torch.nn.Linear(2, 2)}, tmp_path / "module.pt")
    with pytest.raises(Exception, match="not a plain state dict"):
        read_state_dict(tmp_path / "module.pt")


@pytest.mark.parametrize("ignore", [(), ((593, 600),), ((0, 64), (377, 392), (593, 600))])
def test_numpy_mlp_matches_torch(tmp_path, ignore) -> None:
    torch.manual_seed(0)
    net = build_net("mlp", 5, ignore).eval()
    for m in net.modules():  # slopes away from PReLU's 0.25 start, so each one is checked
        if isinstance(m, torch.nn.PReLU):
            m.weight.data.uniform_(-0.5, 0.5)
    torch.save(net.state_dict(), tmp_path / "net.pt")
    x = np.random.default_rng(1).normal(size=(5000, 600)).astype(np.float32)
    ours = NumpyMLP(read_state_dict(tmp_path / "net.pt"), 5).probabilities(x, batch_size=1024)
    ref = class_probabilities(net, x)
    assert ours.dtype == np.float32 and ours.shape == ref.shape
    np.testing.assert_allclose(ours, ref, atol=1e-5)
    assert (ours.argmax(1) == ref.argmax(1)).mean() > 0.999


def test_numpy_mlp_rejects_a_wrong_class_count(tmp_path) -> None:
    torch.save(build_net("mlp", 3).state_dict(), tmp_path / "net.pt")
    with pytest.raises(ValueError):
        NumpyMLP(read_state_dict(tmp_path / "net.pt"), 4)


def test_load_model_for_inference() -> None:
    fast, ref = load_model(inference=True), load_model()
    assert all(isinstance(n, NumpyMLP) for n in fast.nets.values())
    assert all(isinstance(n, torch.nn.Module) for n in ref.nets.values())
    x = np.random.default_rng(2).normal(size=(300, 600)).astype(np.float32)
    for task in ref.nets:
        np.testing.assert_allclose(fast.probabilities(x)[task], ref.probabilities(x)[task], atol=1e-5)
    cnn = load_model("two-level", inference=True)  # not an MLP: torch modules as before
    assert all(isinstance(n, torch.nn.Module) for n in cnn.nets.values())


def test_segment_never_imports_torch(tmp_path) -> None:
    code = (
        "import sys\n"
        "from toothseg.pipeline import Segmenter\n"
        "from toothseg.synth import make_arch\n"
        "seg = Segmenter().segment(make_arch('upper', 4000, seed=0).mesh)\n"
        "assert seg.teeth, 'no teeth'\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_damaged_weights_name_the_file(tmp_path) -> None:
    import shutil

    from toothseg.errors import InputError

    d = shutil.copytree(default_model_dir(), tmp_path / "model")
    (d / "type.pt").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="type.pt"):
        load_model(d, inference=True)
