"""On-disk feature cache keyed by the mesh and the feature version.

A mesh's key is the sha1 of ``FEATURE_VERSION``, the array shapes and the raw bytes of
``Mesh.vertices`` (float64) and ``Mesh.faces`` (int64), so the same mesh in the same frame
always finds its features and any change of geometry, order or feature code misses. Each entry
is one ``<key>.npy`` file (float32, (F, 600)) written atomically.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_path
from ..mesh import Mesh

__all__ = ["mesh_key", "FeatureCache"]


def mesh_key(mesh: Mesh, version: str) -> str:
    """Hex sha1 of ``version``, shapes and the vertex and face bytes of ``mesh``."""
    h = hashlib.sha1()
    h.update(f"toothseg-features:{version}:{mesh.vertices.shape}:{mesh.faces.shape}:".encode())
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


class FeatureCache:
    """Features stored in ``directory`` as ``<mesh_key>.npy``; counts its ``hits`` and ``misses``."""

    def __init__(self, directory: str | Path, version: str | None = None) -> None:
        from . import FEATURE_VERSION

        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.version = FEATURE_VERSION if version is None else str(version)
        self.hits = 0
        self.misses = 0

    def key(self, mesh: Mesh) -> str:
        return mesh_key(mesh, self.version)

    def path(self, mesh: Mesh) -> Path:
        return self.directory / f"{self.key(mesh)}.npy"

    def get(self, mesh: Mesh) -> np.ndarray | None:
        """The cached features of ``mesh``, or None."""
        p = self.path(mesh)
        if not p.is_file():
            return None
        feats = np.load(p)
        return feats if feats.shape[0] == mesh.n_faces else None

    def put(self, mesh: Mesh, feats: np.ndarray) -> Path:
        p = self.path(mesh)
        with atomic_path(p) as tmp, open(tmp, "wb") as fh:
            np.save(fh, np.asarray(feats, dtype=np.float32))
        return p

    def get_or_compute(self, mesh: Mesh) -> np.ndarray:
        """Cached features, or compute (:func:`compute_features`), store and return them."""
        from . import compute_features

        feats = self.get(mesh)
        if feats is not None:
            self.hits += 1
            return feats
        self.misses += 1
        feats = compute_features(mesh, version=self.version)
        self.put(mesh, feats)
        return feats
