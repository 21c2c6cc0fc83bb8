"""Simulated network output: per-face class probabilities made from ground-truth labels.

For testing and benchmarking the stages after the networks (label optimisation, numbering,
refinement) without trained networks: the logits are ``margin`` on the true class plus spatially
smooth Gaussian noise, so wrong classes win in blobs and along boundaries the way a per-face
classifier's errors look (paper Fig. 3a, 3c), not as salt-and-pepper.
"""

from __future__ import annotations

import numpy as np

from .mesh import Mesh

__all__ = ["smooth_noise", "simulate_probabilities"]


def smooth_noise(mesh: Mesh, n_channels: int, smoothing: int, seed: int) -> np.ndarray:
    """(F, n_channels) Gaussian noise averaged ``smoothing`` times over face neighbourhoods,
    rescaled to unit standard deviation per channel."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((mesh.n_faces, n_channels))
    adj = mesh.face_adjacency_matrix
    deg = np.asarray(adj.sum(axis=1)).reshape(-1, 1) + 1.0
    for _ in range(smoothing):
        x = (adj @ x + x) / deg
    return (x - x.mean(axis=0)) / np.maximum(x.std(axis=0), 1e-12)


def simulate_probabilities(
    mesh: Mesh,
    labels: np.ndarray,
    classes: np.ndarray,
    margin: float = 2.0,
    noise: float = 1.5,
    smoothing: int = 8,
    seed: int = 0,
) -> np.ndarray:
    """(F, C) softmax probabilities over the ascending ``classes`` for true face ``labels``.

    Logits: ``margin`` on the true class plus ``noise`` × :func:`smooth_noise`. Larger ``noise``
    or smaller ``margin`` gives more wrong argmax faces.
    """
    cls = np.asarray(classes)
    lab = np.asarray(labels).reshape(-1)
    col = np.clip(np.searchsorted(cls, lab), 0, len(cls) - 1)
    if np.any(np.diff(cls) <= 0) or not np.array_equal(cls[col], lab):
        raise ValueError("classes must be ascending and contain every label")
    logits = noise * smooth_noise(mesh, len(cls), smoothing, seed)
    logits[np.arange(len(lab)), col] += margin
    logits -= logits.max(axis=1, keepdims=True)
    p = np.exp(logits)
    return p / p.sum(axis=1, keepdims=True)
