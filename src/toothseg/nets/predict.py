"""Trained networks as one object: saving, loading (the bundled model by default) and the
per-face probabilities handed to label optimisation (Sec. 4.4).

A model directory holds ``meta.json`` (variant, feature version, tasks, training command and
results), ``normalizer.npz`` (feature normalisation fitted on the training split) and one
``TASK.pt`` state dict per network. The bundled models live in ``toothseg/models/`` (:data:`BUNDLED`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError, reading
from ..features import FEATURE_VERSION, N_FEATURES, VERSIONS, FeatureNormalizer, blocks_read, compute_features
from ..mesh import Mesh
from .inference import NumpyMLP, read_state_dict

if TYPE_CHECKING:
    from torch import nn

    from .models import Ignore

__all__ = ["BUNDLED", "NetBundle", "default_model_dir", "save_model", "load_model", "teeth_type_probabilities", "predict_proba"]


@dataclass
class NetBundle:
    """Networks of one variant (task name → network, see :mod:`.tasks`: torch modules, or
    :class:`~toothseg.nets.inference.NumpyMLP` when loaded for inference), the feature
    normaliser they were trained with, the metadata of ``meta.json`` and the ``directory`` it was
    loaded from or saved to (None: built in memory), where its other files (arch, crowns, review) lie."""

    variant: str
    nets: dict[str, nn.Module | NumpyMLP]
    normalizer: FeatureNormalizer
    meta: dict = field(default_factory=dict)
    directory: Path | None = None

    @property
    def feature_version(self) -> str:
        """The feature version the networks were trained on (:data:`toothseg.features.VERSIONS`)."""
        return str(self.meta.get("feature_version", FEATURE_VERSION))

    @property
    def blocks(self) -> tuple[str, ...]:
        """The feature blocks some network reads (:func:`toothseg.features.blocks_read`): the only
        ones worth computing for this model."""
        masks = [np.asarray(net.input_mask) for net in self.nets.values()]
        return blocks_read(np.max(masks, axis=0)) if masks else ()

    def probabilities(self, feats: np.ndarray, normalized: bool = False) -> dict[str, np.ndarray]:
        """Softmax output of every network for features (F, 600) → task → (F, n_classes)."""
        x = feats if normalized else self.normalizer.transform(np.asarray(feats, dtype=np.float32))
        return {task: _probabilities(net, x) for task, net in self.nets.items()}


def _probabilities(net: nn.Module | NumpyMLP, x: np.ndarray) -> np.ndarray:
    """Softmax output of a torch or NumPy network for normalised features (N, 600)."""
    if isinstance(net, NumpyMLP):
        return net.probabilities(x)
    from .models import class_probabilities

    return class_probabilities(net, x)


BUNDLED = ("default", "two-level")
"""Models inside the package: ``default`` (the two-level hierarchy with MLPs, variant ``nn``,
chosen on the val split) and ``two-level`` (the paper's Table 1 CNNs); docs/RESULTS.md has both."""


def default_model_dir(name: str = "default") -> Path:
    """Where a bundled model is installed (package data ``toothseg/models/NAME``)."""
    return Path(str(files("toothseg"))) / "models" / name


def model_file(model: str | Path | None, filename: str) -> Path | None:
    """``filename`` of a model directory (or of a bundled model by name; None: the bundled
    default), else the bundled default's; None where neither has it."""
    d = Path(model) if model is not None else default_model_dir()
    if model is not None and str(model) in BUNDLED and not d.exists():
        d = default_model_dir(str(model))
    for where in (d, default_model_dir()):
        if (where / filename).is_file():
            return where / filename
    return None


def _zero_runs(mask: np.ndarray) -> list[list[int]]:
    """The ``[start, stop)`` runs of zero columns of an input mask (meta.json's ``ignore``)."""
    z = np.concatenate([[0], (np.asarray(mask) == 0).astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(z))
    return [[int(a), int(b)] for a, b in zip(edges[::2], edges[1::2])]


def _ignore(spec: list | None) -> Ignore:
    """meta.json's ``ignore``: runs ``[[a, b], ...]``, or one ``[a, b]`` / null as older models wrote it."""
    if not spec:
        return ()
    runs = [spec] if isinstance(spec[0], int) else spec
    return tuple((int(a), int(b)) for a, b in runs)


def save_model(bundle: NetBundle, directory: str | Path) -> Path:
    """Write ``bundle`` (torch networks) to ``directory`` (created); returns the directory."""
    import torch

    from .models import ARCHITECTURES

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    tasks = {}
    for task, net in bundle.nets.items():
        torch.save(net.state_dict(), d / f"{task}.pt")
        arch = next(name for name, cls in ARCHITECTURES.items() if isinstance(net, cls))
        tasks[task] = {"arch": arch, "n_classes": net.n_classes, "ignore": _zero_runs(net.input_mask.numpy()),
                       "file": f"{task}.pt"}
    bundle.normalizer.save(d / "normalizer.npz")
    meta = dict(bundle.meta) | {"variant": bundle.variant, "feature_version": FEATURE_VERSION, "tasks": tasks}
    (d / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    bundle.meta, bundle.directory = meta, d
    return d


def load_model(path: str | Path | None = None, inference: bool = False) -> NetBundle:
    """The networks saved in ``path`` (default: the bundled model; a name of :data:`BUNDLED`
    that is not a folder here means that bundled model). With ``inference``, a model whose
    networks are all MLPs is loaded as :class:`~toothseg.nets.inference.NumpyMLP` (no torch
    import; for prediction only), any other as torch modules.

    Raises :class:`~toothseg.errors.InputError` when the directory holds no model, a damaged or
    incomplete one (naming the file), or one trained on another feature version than the one this
    toothseg computes.
    """
    d = Path(path) if path is not None else default_model_dir()
    if path is not None and str(path) in BUNDLED and not d.exists():
        d = default_model_dir(str(path))
    meta_file = d / "meta.json"
    if not meta_file.is_file():
        raise InputError(f"no trained model in {d} (meta.json missing); train one with `toothseg train`")
    with reading(meta_file):
        meta = json.loads(meta_file.read_text())
        variant, specs = str(meta["variant"]), meta["tasks"].items()
    if meta.get("feature_version") not in VERSIONS:
        raise InputError(
            f"model in {d} was trained on feature version {meta.get('feature_version')!r}, but this toothseg "
            f"computes feature versions {', '.join(VERSIONS)}; retrain it with `toothseg train` on the current features"
        )
    nets = {}
    with reading(meta_file):
        numpy_nets = inference and all(spec["arch"] == "mlp" for _, spec in specs)
    for task, spec in specs:
        if numpy_nets:
            with reading(meta_file):
                weights, n_classes = d / spec["file"], int(spec["n_classes"])
            with reading(weights):
                nets[task] = NumpyMLP(read_state_dict(weights), n_classes)
            continue
        import torch

        from .models import build_net

        with reading(meta_file):
            net, weights = build_net(spec["arch"], spec["n_classes"], _ignore(spec["ignore"])), d / spec["file"]
        with reading(weights):
            net.load_state_dict(torch.load(weights, weights_only=True))
        nets[task] = net.eval()
    with reading(d / "normalizer.npz"):
        normalizer = FeatureNormalizer.load(d / "normalizer.npz")
    return NetBundle(variant, nets, normalizer, meta, d)


def teeth_type_probabilities(probs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(p_teeth (F, 2), p_type (F, 8))`` from the outputs of any variant: the two networks of
    the hierarchy directly; a one-level 17-class network through its gingiva probability and its
    tooth probabilities summed over left and right (renormalised over the teeth)."""
    if "teeth" in probs and "type" in probs:
        return probs["teeth"], probs["type"]
    p = probs["fdi17"]
    p_teeth = np.stack([p[:, 0], 1.0 - p[:, 0]], axis=1)
    t = p[:, 1:9] + p[:, 9:17]
    return p_teeth, t / np.maximum(t.sum(axis=1, keepdims=True), 1e-12)


def predict_proba(
    model: NetBundle, mesh: Mesh, feats: np.ndarray | None = None, min_tooth_prob: float = 0.0,
    faces: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-face probabilities of both networks for ``mesh`` in the canonical frame (Sec. 4.1):
    ``p_teeth`` (Q, 2) = (gingiva, tooth) of TGCNN and ``p_type`` (Q, 8) = tooth types 1–8 of
    TTCNN (left and right merged; meaningful on tooth faces), for the query ``faces`` (None: all
    F faces). ``feats`` are the raw (unnormalised) 600-vectors of those faces when already computed.

    The hierarchy's second level only concerns tooth faces (Sec. 4.3.1): TTCNN runs on the faces
    whose tooth probability is at least ``min_tooth_prob``; the others get uniform types."""
    f = (compute_features(mesh, blocks=model.blocks, faces=faces, version=model.feature_version)
         if feats is None else np.asarray(feats))
    rows = mesh.n_faces if faces is None else len(faces)
    if f.shape != (rows, N_FEATURES):
        raise InputError(f"features of shape {f.shape} for {rows} faces")
    if not {"teeth", "type"} <= set(model.nets):
        return teeth_type_probabilities(model.probabilities(f))
    x = model.normalizer.transform(np.asarray(f, dtype=np.float32))
    p_teeth = _probabilities(model.nets["teeth"], x)
    p_type = np.full((len(x), model.nets["type"].n_classes), 1.0 / model.nets["type"].n_classes, np.float32)
    rows = p_teeth[:, 1] >= min_tooth_prob
    if rows.any():
        p_type[rows] = _probabilities(model.nets["type"], x[rows])
    return p_teeth, p_type
