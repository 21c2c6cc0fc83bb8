"""Partial arches made from a real labelled jaw: the crops a clinic scans for a crown, a bridge or an
implant, or a whole-arch scan that stopped short.

A crop keeps the faces of some teeth and the gingiva within a margin of them (face centroids, nearest
tooth face), so the scan ends in the gingiva as a scanner stops there. The kinds (:data:`PARTIAL_KINDS`):

* ``quadrant``: one side's teeth (types 1..8);
* ``anterior``: canine to canine;
* ``posterior``: one side's premolars and molars;
* ``quadrant+2``: one side's teeth and the other side's two incisors;
* ``run``: a short run of 2..8 teeth next to each other in arch order, anywhere on the arch.

:func:`crop_teeth` cuts one crop; :func:`partial_teeth` says which teeth a kind keeps; :func:`random_run`
draws a run; :func:`random_crop` draws a kind, its side, the run and the margin (training, :class:`toothseg.nets.meshaug.Partial`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..fdi import is_left, tooth_type
from ..mesh import Mesh

__all__ = ["PARTIAL_KINDS", "along_arch", "partial_teeth", "crop_teeth", "random_run", "random_crop"]

PARTIAL_KINDS = ("quadrant", "anterior", "posterior", "quadrant+2", "run")
_RUN_TEETH = (2, 8)


def along_arch(teeth: np.ndarray) -> np.ndarray:
    """``teeth`` (FDI numbers of one jaw) sorted along the arch, from the right third molar to the left one."""
    t = np.asarray(teeth, dtype=np.int64)
    return t[np.argsort(np.where(is_left(t), 1, -1) * tooth_type(t), kind="stable")]


def partial_teeth(kind: str, teeth: np.ndarray, left: bool = False, start: int = 0, length: int = 2) -> np.ndarray:
    """The FDI numbers among ``teeth`` that a crop of ``kind`` keeps: ``left`` picks the side of a
    quadrant, a posterior segment or a quadrant+2; a ``run`` keeps ``length`` teeth from position
    ``start`` of :func:`along_arch`."""
    t = np.asarray(teeth, dtype=np.int64)
    ty, side = tooth_type(t), is_left(t) == left
    if kind == "quadrant":
        return t[side]
    if kind == "anterior":
        return t[ty <= 3]
    if kind == "posterior":
        return t[side & (ty >= 4)]
    if kind == "quadrant+2":
        return t[side | (ty <= 2)]
    if kind == "run":
        return along_arch(t)[start:start + length]
    raise ValueError(f"unknown partial kind {kind!r} (known: {', '.join(PARTIAL_KINDS)})")


def crop_teeth(mesh: Mesh, labels: np.ndarray, keep: np.ndarray, margin_mm: float) -> tuple[Mesh, np.ndarray]:
    """The faces of the teeth ``keep`` (FDI numbers) and the gingiva within ``margin_mm`` of them, and
    their labels (face order kept)."""
    lab = np.asarray(labels)
    c = mesh.face_centroids
    tooth = np.isin(lab, keep)
    d = cKDTree(c[tooth]).query(c, distance_upper_bound=margin_mm)[0]
    sub, idx = mesh.submesh(tooth | ((lab == 0) & (d <= margin_mm)))
    return sub, lab[idx]


def random_run(n_teeth: int, rng: np.random.Generator) -> tuple[int, int]:
    """``(start, length)`` of a run of 2..8 neighbouring teeth (at most ``n_teeth``) along the arch."""
    length = int(rng.integers(_RUN_TEETH[0], min(_RUN_TEETH[1], max(n_teeth, 2)) + 1))
    return int(rng.integers(max(n_teeth - length, 0) + 1)), length


def random_crop(mesh: Mesh, labels: np.ndarray, rng: np.random.Generator, margin_mm: tuple[float, float] = (1.5, 5.0),
                ) -> tuple[Mesh, np.ndarray]:
    """One partial arch of the jaw: a kind of :data:`PARTIAL_KINDS` drawn uniformly, its side, a run's
    start and length (2..8 teeth) and the gingival margin ``U(*margin_mm)``; the jaw as it is where the
    kind keeps fewer than 2 of its teeth (e.g. an anterior crop of a jaw without canines)."""
    teeth = np.unique(np.asarray(labels)[np.asarray(labels) > 0])
    kind = PARTIAL_KINDS[rng.integers(len(PARTIAL_KINDS))]
    start, length = random_run(len(teeth), rng)
    keep = partial_teeth(kind, teeth, bool(rng.integers(2)), start, length)
    margin = float(rng.uniform(*margin_mm))
    return crop_teeth(mesh, labels, keep, margin) if len(keep) >= 2 else (mesh, np.asarray(labels))
