"""Augmentation of training faces in feature space, so that cached features serve every epoch.

Of the 600 dimensions (Sec. 4.2) only the COORD block depends on where the arch sits in the
canonical frame: every other block is built from distances and angles between normals, which
rigid motions and mirror images leave unchanged (a mirrored mesh has its face order reversed
too, so its normals stay outward). So the scan-level augmentations act on COORD alone:

- mirrored arch (x → −x), with the left/right FDI labels swapped (:func:`toothseg.fdi.mirror`);
  in COORD this negates ``x`` and ``phi`` and keeps the rest;
- a small rotation about ``z`` and tilt about ``x``/``y`` (the residual error of the canonical
  frame, Sec. 4.1) and a scaling (arch size);

and then every normalised feature gets Gaussian noise (scan noise). Each face draws its own
transform; COORD is recomputed with :func:`toothseg.features.coords.compute`.
"""

from __future__ import annotations

import numpy as np

from ..fdi import mirror
from ..features import FeatureNormalizer, block_slices
from ..features import coords as coords_block
from ..mesh import Mesh

__all__ = ["coord_columns", "FeatureAugmenter"]


def coord_columns() -> tuple[int, int]:
    """``(start, stop)`` of the COORD block in the 600-vector."""
    sl = block_slices()["COORD"]
    return sl.start, sl.stop


def _rotations(rng: np.random.Generator, n: int, yaw: float, tilt: float) -> np.ndarray:
    """(n, 3, 3) rotations: about z by U(−yaw, yaw), then about x and y by U(−tilt, tilt) (rad)."""
    a, b, c = rng.uniform(-yaw, yaw, n), rng.uniform(-tilt, tilt, n), rng.uniform(-tilt, tilt, n)
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    one, zero = np.ones(n), np.zeros(n)
    rz = np.stack([ca, -sa, zero, sa, ca, zero, zero, zero, one], 1).reshape(n, 3, 3)
    rx = np.stack([one, zero, zero, zero, cb, -sb, zero, sb, cb], 1).reshape(n, 3, 3)
    ry = np.stack([cc, zero, sc, zero, one, zero, -sc, zero, cc], 1).reshape(n, 3, 3)
    return ry @ rx @ rz


class FeatureAugmenter:
    """Callable ``(feats, labels, rng) -> (feats, labels)`` on normalised feature rows (N, 600)
    and their FDI labels; see the module docstring. ``mirror_p``: probability of a mirrored
    face; ``yaw_deg`` / ``tilt_deg``: rotation ranges; ``scale``: relative size range
    ``1 ± scale``; ``noise``: standard deviation of the noise in normalised units."""

    def __init__(
        self,
        normalizer: FeatureNormalizer,
        mirror_p: float = 0.5,
        yaw_deg: float = 5.0,
        tilt_deg: float = 3.0,
        scale: float = 0.07,
        noise: float = 0.05,
    ) -> None:
        self.normalizer, self.mirror_p, self.yaw_deg, self.tilt_deg = normalizer, mirror_p, yaw_deg, tilt_deg
        self.scale, self.noise = scale, noise

    def __call__(
        self, feats: np.ndarray, labels: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        n = len(feats)
        lo, hi = coord_columns()
        mean, std = self.normalizer.mean[lo:hi], self.normalizer.std[lo:hi]
        xyz = feats[:, lo : lo + 3].astype(np.float64) * std[:3] + mean[:3]
        flip = rng.random(n) < self.mirror_p
        xyz[flip, 0] *= -1.0
        rot = _rotations(rng, n, np.radians(self.yaw_deg), np.radians(self.tilt_deg))
        xyz = np.einsum("nij,nj->ni", rot, xyz) * rng.uniform(1 - self.scale, 1 + self.scale, n)[:, None]
        points = Mesh(xyz, np.repeat(np.arange(n), 3).reshape(n, 3))  # one degenerate face per point
        out = np.array(feats, dtype=np.float32, copy=True)
        out[:, lo:hi] = (coords_block.compute(points) - mean) / std
        if self.noise > 0:
            out += self.noise * rng.standard_normal(out.shape, dtype=np.float32)
        lab = np.array(labels, copy=True)
        lab[flip] = mirror(lab[flip])
        return out, lab
