"""Feature standardisation fitted on a training split and saved beside the model.

``x' = clip((x - mean) / std, -clip, clip)``. Statistics are per column (``per="dim"``) or
shared by all columns of a block (``per="block"``: the block's pooled mean and std, which keeps
the relative sizes of histogram bins). They are accumulated in float64 over any iterable of
(F, 600) arrays, one mesh at a time, so a whole training set never has to sit in memory.
Columns with (near) zero spread get std 1.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_path

__all__ = ["FeatureNormalizer", "fit_normalizer"]


@dataclass(frozen=True)
class FeatureNormalizer:
    """Per-column ``mean`` and ``std`` (600,) and the clip bound applied after standardising."""

    mean: np.ndarray
    std: np.ndarray
    per: str = "dim"
    clip: float = 10.0

    def transform(self, feats: np.ndarray) -> np.ndarray:
        """(F, 600) -> standardised, clipped float32."""
        z = (np.asarray(feats, dtype=np.float32) - self.mean.astype(np.float32)) / self.std.astype(np.float32)
        return np.clip(z, -self.clip, self.clip, out=z)

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        with atomic_path(p) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, mean=self.mean, std=self.std, per=np.array(self.per), clip=np.array(self.clip))
        return p

    @classmethod
    def load(cls, path: str | Path) -> "FeatureNormalizer":
        with np.load(path) as z:
            return cls(z["mean"], z["std"], str(z["per"]), float(z["clip"]))


def fit_normalizer(arrays: Iterable[np.ndarray], per: str = "dim", clip: float = 10.0) -> FeatureNormalizer:
    """Mean and std over all rows of ``arrays`` (each (F, 600)); ``per`` = ``"dim"`` or ``"block"``."""
    from . import BLOCKS, N_FEATURES

    if per not in ("dim", "block"):
        raise ValueError(f"per must be 'dim' or 'block', not {per!r}")
    n = 0
    s1 = np.zeros(N_FEATURES)
    s2 = np.zeros(N_FEATURES)
    shift = None  # first array's column means: sums of squares about it stay accurate
    for a in arrays:
        x = np.asarray(a, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != N_FEATURES:
            raise ValueError(f"expected (F, {N_FEATURES}) arrays, got {x.shape}")
        if len(x) == 0:
            continue
        if shift is None:
            shift = x.mean(axis=0)
        d = x - shift
        n += len(x)
        s1 += d.sum(axis=0)
        s2 += (d * d).sum(axis=0)
    if n == 0:
        raise ValueError("no feature rows to fit on")
    if per == "block":
        start = 0
        for _, dim in BLOCKS:
            blk = slice(start, start + dim)
            m_cols = shift[blk] + s1[blk] / n
            m = m_cols.mean()
            # pooled: E[(x - m)^2] over the block's columns
            var_cols = s2[blk] / n - (s1[blk] / n) ** 2
            s1[blk] = m
            s2[blk] = np.mean(var_cols + (m_cols - m) ** 2)
            start += dim
        mean, var = s1, s2
    else:
        mean = shift + s1 / n
        var = s2 / n - (s1 / n) ** 2
    std = np.sqrt(np.maximum(var, 0.0))
    std = np.where(std > 1e-8 * np.maximum(np.abs(mean), 1.0), std, 1.0)
    return FeatureNormalizer(mean.astype(np.float64), std.astype(np.float64), per, float(clip))
