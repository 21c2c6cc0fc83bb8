"""Inference without torch: the MLP variant's forward pass in NumPy.

Importing torch is most of a ``toothseg segment`` process's start-up, and the bundled default
model is an :class:`toothseg.nets.models.MLP`, whose eval-mode forward pass is a few matrix
products. :func:`read_state_dict` reads a ``TASK.pt`` file written by ``torch.save(state_dict)``
(a zip of one pickle and the raw tensor storages) into NumPy arrays without importing torch;
:class:`NumpyMLP` evaluates the same network in float32 (Linear ``x W^T + b``, PReLU, softmax;
dropout is the identity in eval mode), equal to torch's output to float32 rounding.
"""

from __future__ import annotations

import pickle
import zipfile
from collections import OrderedDict
from pathlib import Path

import numpy as np

__all__ = ["read_state_dict", "NumpyMLP", "NumpyPointNet"]

_DTYPES = {"FloatStorage": np.float32, "DoubleStorage": np.float64, "LongStorage": np.int64,
           "IntStorage": np.int32, "HalfStorage": np.float16, "BoolStorage": np.bool_}


def _rebuild_tensor(storage: np.ndarray, offset: int, size: tuple, stride: tuple, *_: object) -> np.ndarray:
    """A tensor's array: ``size`` elements of its storage from ``offset`` with ``stride`` (in elements)."""
    item = storage.itemsize
    return np.lib.stride_tricks.as_strided(storage[offset:], shape=tuple(size),
                                           strides=tuple(s * item for s in stride)).copy()


class _StateDictUnpickler(pickle.Unpickler):
    """Unpickles a torch state dict: tensors become arrays over the zip's storages; nothing else
    may be named (any other global raises, so a file holding code is refused)."""

    def __init__(self, fh, archive: zipfile.ZipFile, prefix: str) -> None:
        super().__init__(fh)
        self.archive, self.prefix = archive, prefix

    def find_class(self, module: str, name: str):
        if (module, name) == ("collections", "OrderedDict"):
            return OrderedDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return _rebuild_tensor
        if module == "torch" and name in _DTYPES:
            return _DTYPES[name]
        raise pickle.UnpicklingError(f"not a plain state dict: it names {module}.{name}")

    def persistent_load(self, pid: tuple) -> np.ndarray:
        _, dtype, key, _, numel = pid  # ("storage", storage type, key, location, numel)
        data = self.archive.read(f"{self.prefix}/data/{key}")
        return np.frombuffer(data, dtype=np.dtype(dtype).newbyteorder("<"), count=int(numel))


def read_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """The tensors of a state dict saved by ``torch.save`` (zip format), as NumPy arrays."""
    with zipfile.ZipFile(path) as z:
        pkl = next(n for n in z.namelist() if n.endswith("/data.pkl"))
        prefix = pkl[: -len("/data.pkl")]
        order = f"{prefix}/byteorder"
        if order in z.namelist() and z.read(order).strip() != b"little":
            raise pickle.UnpicklingError(f"{path}: big-endian tensors are not supported")
        with z.open(pkl) as fh:
            return dict(_StateDictUnpickler(fh, z, prefix).load())


class NumpyMLP:
    """An eval-mode :class:`toothseg.nets.models.MLP` from its state dict: ``input_mask`` (600,; its
    zero columns are dropped from the first layer), then ``layers.K.weight``/``.bias`` of each Linear and ``layers.K.weight`` of each PReLU, in
    the order of ``K``."""

    def __init__(self, state: dict[str, np.ndarray], n_classes: int) -> None:
        self.n_classes = n_classes
        self.input_mask = np.asarray(state["input_mask"], dtype=np.float32)
        self.columns = np.flatnonzero(self.input_mask)  # masked-out columns never enter the product
        index = sorted({int(k.split(".")[1]) for k in state if k.startswith("layers.")})
        self.steps: list[tuple[str, tuple[np.ndarray, ...]]] = []
        for k in index:
            w, b = state[f"layers.{k}.weight"], state.get(f"layers.{k}.bias")
            if b is not None:
                if not self.steps:
                    w = w[:, self.columns] * self.input_mask[self.columns]
                self.steps.append(("linear", (np.ascontiguousarray(w.T, dtype=np.float32), b.astype(np.float32))))
            else:
                self.steps.append(("prelu", (w.astype(np.float32),)))
        if not self.steps or self.steps[-1][0] != "linear" or self.steps[-1][1][1].shape != (n_classes,):
            raise ValueError(f"not an MLP with {n_classes} outputs")

    def probabilities(self, x: np.ndarray, batch_size: int = 4096) -> np.ndarray:
        """Softmax output for normalised features ``x`` (N, 600) → (N, n_classes) float32."""
        out = np.empty((len(x), self.n_classes), dtype=np.float32)
        for s in range(0, len(x), batch_size):
            h = np.asarray(x[s : s + batch_size], dtype=np.float32).reshape(-1, len(self.input_mask))[:, self.columns]
            for kind, p in self.steps:
                if kind == "linear":
                    h = h @ p[0]
                    h += p[1]
                else:
                    np.multiply(h, p[0], out=h, where=h < 0)
            h -= h.max(axis=1, keepdims=True)
            np.exp(h, out=h)
            out[s : s + batch_size] = h / h.sum(axis=1, keepdims=True)
        return out


def _fold_batchnorm(w: np.ndarray, state: dict[str, np.ndarray], bn: str, eps: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """(W^T, b) of a bias-free layer ``w`` (out, in[, 1]) followed by the eval-mode batch norm ``bn``."""
    scale = state[f"{bn}.weight"] / np.sqrt(state[f"{bn}.running_var"] + eps)
    w2 = w.reshape(len(w), -1) * scale[:, None]
    return np.ascontiguousarray(w2.T, dtype=np.float32), (state[f"{bn}.bias"] - state[f"{bn}.running_mean"] * scale).astype(np.float32)


class NumpyPointNet:
    """An eval-mode :class:`toothseg.nets.crownnet.PointNetCrown` from its state dict: the per-point
    1×1 convolutions and the head's linear layers with their batch norms folded in, ReLU between,
    max- and mean-pooling over the points; equal to torch's output to float32 rounding."""

    def __init__(self, state: dict[str, np.ndarray], n_classes: int) -> None:
        self.n_classes = n_classes
        self.points = [_fold_batchnorm(state[f"points.{i}.weight"], state, f"points.{i + 1}") for i in (0, 3, 6)]
        self.head = [_fold_batchnorm(state[f"head.fc.{i}.weight"], state, f"head.fc.{i + 1}") for i in (0, 4)]
        self.last = (np.ascontiguousarray(state["head.fc.7.weight"].T, dtype=np.float32),
                     state["head.fc.7.bias"].astype(np.float32))
        if self.last[1].shape != (n_classes,):
            raise ValueError(f"not a PointNet with {n_classes} outputs")

    def probabilities(self, x: np.ndarray) -> np.ndarray:
        """Softmax output for clouds ``x`` (K, 6, N) → (K, n_classes) float32."""
        h = np.asarray(x, dtype=np.float32).transpose(0, 2, 1)
        for w, b in self.points:
            h = np.maximum(h @ w + b, 0.0)
        h = np.concatenate([h.max(axis=1), h.mean(axis=1)], axis=1)
        for w, b in self.head:
            h = np.maximum(h @ w + b, 0.0)
        h = h @ self.last[0] + self.last[1]
        h = np.exp(h - h.max(axis=1, keepdims=True))
        return h / h.sum(axis=1, keepdims=True)
