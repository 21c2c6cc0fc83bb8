"""Mesh-level augmentation of training scans: variants whose features are recomputed.

:mod:`.augment` covers what acts on the COORD block alone (mirror, frame errors, scale, noise)
on cached features. What differs between scanners and labs in the *surface* needs the 600
features of a changed mesh, so each transform here makes, from a train scan and its labels, one
variant scan and its labels; training adds every variant beside its original (the features are
cached by content like any scan's, the normaliser is the originals'):

- :class:`TrimGingiva` (``trim``): the gingiva cut ``U(low, high)`` mm closer to the teeth (every
  gingival face within that Euclidean distance of the scan's open border dropped, then any piece
  left without a tooth), as labs and scanners that keep less gum give;
- :class:`Resimplify` (``density``): the scan re-simplified to ``U(low, high)`` × its faces (uniform
  quadric collapse, :class:`~toothseg.simplify.Simplifier`), labels by nearest face (Sec. 4.5);
- :class:`Atypical` (``atypical``): an atypical dentition made of the scan
  (:mod:`toothseg.synth.atypical`): both first or both second premolars extracted with the spaces
  closed, or a lateral incisor, canine, first or second molar missing with its space kept;
- :class:`Partial` (``partial``): a partial arch of the scan (:func:`toothseg.synth.partial.random_crop`:
  a quadrant, an anterior or posterior segment, a quadrant with the other side's incisors or a run of
  2–8 teeth, cut through the gingiva), brought to the mesh the networks see as at inference
  (:meth:`~toothseg.simplify.Simplifier.network_mesh`: a small crop is subdivided, then simplified).

Each variant is drawn from its own generator, seeded by the seed, the transform and the scan's name,
so it does not depend on the order or the set of scans.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from ..fdi import jaw_of
from ..mesh import Mesh
from ..orient import canonical_frame
from ..simplify import Simplifier, backproject
from ..synth.atypical import close_spaces, remove_crown
from ..synth.partial import random_crop

__all__ = ["MeshTransform", "TrimGingiva", "Resimplify", "Atypical", "Partial", "MESH_AUGMENTATIONS", "variant_rng"]


class MeshTransform(Protocol):
    """``(mesh, labels, rng) -> (variant mesh, its labels)``."""

    def __call__(self, mesh: Mesh, labels: np.ndarray, rng: np.random.Generator) -> tuple[Mesh, np.ndarray]: ...


class TrimGingiva:
    """Drop the gingival faces whose centroid lies within ``d ~ U(low_mm, high_mm)`` of the open
    border's vertices, then every connected piece without a tooth face. Tooth faces are kept."""

    def __init__(self, low_mm: float = 2.0, high_mm: float = 10.0) -> None:
        self.low_mm, self.high_mm = low_mm, high_mm

    def __call__(self, mesh: Mesh, labels: np.ndarray, rng: np.random.Generator) -> tuple[Mesh, np.ndarray]:
        d = rng.uniform(self.low_mm, self.high_mm)
        border = np.unique(mesh.border_edges)
        if len(border) == 0:
            return mesh, labels
        dist = cKDTree(mesh.vertices[border]).query(mesh.face_centroids)[0]
        kept, idx = mesh.submesh((labels > 0) | (dist >= d))
        lab = labels[idx]
        comp = kept.face_components
        with_teeth = np.unique(comp[lab > 0])
        out, idx2 = kept.submesh(np.isin(comp, with_teeth))
        return out, lab[idx2]


class Resimplify:
    """The scan re-simplified to ``r ~ U(low, high)`` × its faces (uniform quadric collapse), labels
    carried by nearest face (:func:`~toothseg.simplify.backproject`)."""

    def __init__(self, low: float = 0.5, high: float = 1.0) -> None:
        self.low, self.high = low, high

    def __call__(self, mesh: Mesh, labels: np.ndarray, rng: np.random.Generator) -> tuple[Mesh, np.ndarray]:
        target = int(round(mesh.n_faces * rng.uniform(self.low, self.high)))
        small = Simplifier(mode="uniform", target_faces=target).simplify(mesh)
        return small, (labels if small is mesh else backproject(mesh, small, labels))


class Atypical:
    """One atypical dentition of the scan, in its canonical frame: with probability ``p_extraction`` both
    first or both second premolars extracted and the spaces closed (:func:`~toothseg.synth.atypical.close_spaces`),
    else one of its lateral incisors, canines, first or second molars missing with its space kept
    (:func:`~toothseg.synth.atypical.remove_crown`); the scan as it is where it has none of them."""

    def __init__(self, p_extraction: float = 0.5) -> None:
        self.p_extraction = p_extraction

    def __call__(self, mesh: Mesh, labels: np.ndarray, rng: np.random.Generator) -> tuple[Mesh, np.ndarray]:
        jaw = jaw_of(labels)
        canon = canonical_frame(mesh).apply(mesh)
        if jaw is None:
            return canon, labels
        right, left = (1, 2) if jaw == "upper" else (4, 3)
        present = set(np.unique(labels).tolist())
        if rng.uniform() < self.p_extraction:
            pairs = [(10 * right + t, 10 * left + t) for t in (4, 5) if {10 * right + t, 10 * left + t} <= present]
            if pairs:
                return close_spaces(canon, labels, pairs[rng.integers(len(pairs))])
        single = [10 * q + t for q in (right, left) for t in (2, 3, 6, 7) if 10 * q + t in present]
        return remove_crown(canon, labels, single[rng.integers(len(single))]) if single else (canon, labels)


class Partial:
    """A partial arch of the scan (:func:`~toothseg.synth.partial.random_crop`, gingival margin
    ``U(low_mm, high_mm)``) in its own canonical frame, as the networks would see it
    (:meth:`~toothseg.simplify.Simplifier.network_mesh`), labels by nearest face."""

    def __init__(self, low_mm: float = 1.5, high_mm: float = 5.0) -> None:
        self.low_mm, self.high_mm = low_mm, high_mm

    def __call__(self, mesh: Mesh, labels: np.ndarray, rng: np.random.Generator) -> tuple[Mesh, np.ndarray]:
        sub, lab = random_crop(mesh, labels, rng, (self.low_mm, self.high_mm))
        canon = canonical_frame(sub, accept_round=True).apply(sub)
        small = Simplifier().network_mesh(canon)
        return small, (lab if small is canon else backproject(canon, small, lab))


MESH_AUGMENTATIONS: dict[str, Callable[[], MeshTransform]] = {"trim": TrimGingiva, "density": Resimplify,
                                                              "atypical": Atypical, "partial": Partial}
"""Name (``toothseg train --augment NAME``) → transform class (default parameters)."""


def variant_rng(seed: int, name: str, scan: str) -> np.random.Generator:
    """The generator of one scan's variant under one transform."""
    return np.random.default_rng([seed, zlib.crc32(name.encode()), zlib.crc32(scan.encode())])
