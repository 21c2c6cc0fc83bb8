"""Per-face geometric features (Xu et al. 2018, Sec. 4.2): 600 numbers per face, one 20 x 30 image.

Eight blocks, in this order (``BLOCKS``); the first seven (593 dims) are those of Guo et al.
2015 / Kalogerakis et al. 2010, the last is the paper's coordinate block:

=====  ====  ==========================================  ==============================
block  dims  what                                        module
=====  ====  ==========================================  ==============================
CUR     64   curvatures, 8 quantities x 8 radii           :mod:`.curvature`
PCA     48   covariance eigen-features, 12 x 4 radii      :mod:`.pca`
SC     270   shape context, 3 angles x 3 radii x 5 x 6    :mod:`.shape_context`
AGD     15   geodesic-distance statistics                 :mod:`.geodesic`
SDF     72   shape diameter, 6 norms x 2 stats x 6 cones  :mod:`.sdf`
DMS     24   medial distance, 6 norms x 4 cones           :mod:`.sdf`
SI     100   10 x 10 spin image                           :mod:`.spin_image`
COORD    7   x, y, z, rho, theta, phi, abs(phi)           :mod:`.coords`
=====  ====  ==========================================  ==============================

The input mesh must already be in the canonical frame (only COORD depends on it). Every
column is documented in ``docs/FEATURES.md`` and in its module; :func:`feature_names` names
them. :func:`to_images` packs a row into a 20 x 30 image row-major, i.e. the vector order
itself: blocks are contiguous and inside each block the scale (or bin) index runs fastest.
Bump ``FEATURE_VERSION`` whenever any block changes: it keys :class:`FeatureCache`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ..mesh import Mesh
from . import coords, curvature, geodesic, pca, sdf, shape_context, spin_image
from ._local import surface_sample
from .cache import FeatureCache
from .normalize import FeatureNormalizer, fit_normalizer

__all__ = [
    "FEATURE_VERSION", "BLOCKS", "N_FEATURES", "IMAGE_SHAPE", "block_slices", "feature_names",
    "compute_features", "to_images", "FeatureCache", "FeatureNormalizer", "fit_normalizer",
]

FEATURE_VERSION = "1"
BLOCKS: tuple[tuple[str, int], ...] = (
    ("CUR", curvature.DIM),
    ("PCA", pca.DIM),
    ("SC", shape_context.DIM),
    ("AGD", geodesic.DIM),
    ("SDF", sdf.SDF_DIM),
    ("DMS", sdf.DMS_DIM),
    ("SI", spin_image.DIM),
    ("COORD", coords.DIM),
)
N_FEATURES = sum(d for _, d in BLOCKS)
IMAGE_SHAPE = (20, 30)
assert N_FEATURES == IMAGE_SHAPE[0] * IMAGE_SHAPE[1] == 600


def block_slices() -> dict[str, slice]:
    """Column range of each block in the 600-vector."""
    out, start = {}, 0
    for name, dim in BLOCKS:
        out[name] = slice(start, start + dim)
        start += dim
    return out


def feature_names() -> list[str]:
    """The 600 column names, e.g. ``CUR.k1.r1``, ``SC.normal.r3.d0.a0``, ``COORD.abs_phi``."""
    return [
        *curvature.names(), *pca.names(), *shape_context.names(), *geodesic.names(),
        *sdf.sdf_names(), *sdf.dms_names(), *spin_image.names(), *coords.names(),
    ]


def compute_features(mesh: Mesh, timings: dict[str, float] | None = None) -> np.ndarray:
    """(F, 600) float32 features of a mesh in the canonical frame (Sec. 4.2).

    ``timings``, if given, receives the seconds spent per stage (``sample`` is the shared
    surface sample of the neighbourhood blocks; ``SDF+DMS`` share their rays).
    """
    out = np.empty((mesh.n_faces, N_FEATURES), dtype=np.float32)
    if mesh.n_faces == 0:
        return out
    sl = block_slices()
    clock = timings if timings is not None else {}

    def timed(name: str, fn: Callable[[], object]) -> object:
        t0 = time.perf_counter()
        res = fn()
        clock[name] = clock.get(name, 0.0) + time.perf_counter() - t0
        return res

    smp = timed("sample", lambda: surface_sample(mesh))
    out[:, sl["CUR"]] = timed("CUR", lambda: curvature.compute(mesh, smp))
    out[:, sl["PCA"]] = timed("PCA", lambda: pca.compute(mesh, smp))
    out[:, sl["SC"]] = timed("SC", lambda: shape_context.compute(mesh, smp))
    out[:, sl["AGD"]] = timed("AGD", lambda: geodesic.compute(mesh))
    out[:, sl["SDF"]], out[:, sl["DMS"]] = timed("SDF+DMS", lambda: sdf.compute(mesh))
    out[:, sl["SI"]] = timed("SI", lambda: spin_image.compute(mesh, smp))
    out[:, sl["COORD"]] = timed("COORD", lambda: coords.compute(mesh))
    bad = ~np.isfinite(out).all(axis=0)
    if bad.any():
        names = feature_names()
        raise ValueError(f"non-finite features: {', '.join(names[i] for i in np.flatnonzero(bad)[:5])}")
    return out


def to_images(feats: np.ndarray) -> np.ndarray:
    """(F, 600) -> (F, 1, 20, 30) float32: pixel (r, c) is column ``30 r + c`` (docs/FEATURES.md)."""
    f = np.asarray(feats, dtype=np.float32)
    if f.ndim != 2 or f.shape[1] != N_FEATURES:
        raise ValueError(f"expected (F, {N_FEATURES}) features, got {f.shape}")
    return np.ascontiguousarray(f.reshape(len(f), 1, *IMAGE_SHAPE))
