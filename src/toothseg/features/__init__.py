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
Bump ``FEATURE_VERSION`` whenever any block changes: it keys :class:`FeatureCache`, and a model
records the version it was trained on. ``VERSIONS`` lists those still computed (version 1: AGD
on the whole mesh; 3: AGD on the surface decimated to 2,000 faces, :mod:`.geodesic`; version 2, 4,000
faces, is no longer computed).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext

import numpy as np

from ..mesh import Mesh
from ..threads import numba_threads
from . import coords, curvature, geodesic, pca, sdf, shape_context, spin_image
from ._local import SurfaceSample, neighbourhood_sums, poisson_select, query_faces, surface_sample
from .cache import FeatureCache
from .normalize import FeatureNormalizer, fit_normalizer

__all__ = [
    "FEATURE_VERSION", "VERSIONS", "BLOCKS", "N_FEATURES", "IMAGE_SHAPE", "block_slices", "feature_names", "block_ranges",
    "blocks_read", "FaceFeatures", "compute_features", "poisson_select", "to_images", "FeatureCache", "FeatureNormalizer", "fit_normalizer",
]

FEATURE_VERSION = "3"
VERSIONS: dict[str, int | None] = {"1": None, "3": geodesic.SURFACE_FACES}
"""Feature versions still computed, each with the faces of the surface its AGD distances are taken on."""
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


def block_ranges(blocks: Iterable[str]) -> tuple[tuple[int, int], ...]:
    """The ``(start, stop)`` column ranges of ``blocks`` in the 600-vector, in vector order
    (a :class:`ValueError` names an unknown block)."""
    sl, wanted = block_slices(), set(blocks)
    unknown = sorted(wanted - set(sl))
    if unknown:
        raise ValueError(f"unknown feature block {', '.join(unknown)} (known: {', '.join(sl)})")
    return tuple((sl[b].start, sl[b].stop) for b, _ in BLOCKS if b in wanted)


def blocks_read(mask: np.ndarray) -> tuple[str, ...]:
    """The blocks a network reads: those with a nonzero input-mask column (``mask`` (600,))."""
    m = np.asarray(mask).reshape(-1) != 0
    return tuple(b for b, s in block_slices().items() if m[s].any())


def feature_names() -> list[str]:
    """The 600 column names, e.g. ``CUR.k1.r1``, ``SC.normal.r3.d0.a0``, ``COORD.abs_phi``."""
    return [
        *curvature.names(), *pca.names(), *shape_context.names(), *geodesic.names(),
        *sdf.sdf_names(), *sdf.dms_names(), *spin_image.names(), *coords.names(),
    ]


class FaceFeatures:
    """The features (Sec. 4.2) of any faces of one mesh in the canonical frame, of feature ``version``
    (one of :data:`VERSIONS`: a model's own), one call per set of query faces.

    ``blocks`` (None: all) are the blocks computed; the columns of the others are zero (a model
    that does not read a block, :func:`blocks_read`, need not pay for it). What the queries share
    is computed once, at the first call that needs it: the surface sample of the neighbourhood
    blocks, AGD's vertex statistics, and the per-mesh normalisation of SDF and DMS, taken over the
    first call's faces (so a row equals the whole mesh's when the first call describes every face;
    with fewer ``blocks`` to float rounding, the neighbourhood sums being added in another order).
    SDF's rays and AGD's solves (compiled libraries; AGD's statistics hold the interpreter) run in a
    second thread beside the neighbourhood blocks' numba pass (0.56 → 0.52 s per warm 16k call),
    which then runs on one thread, not three threads on two cores (0.44 → 0.40 s; docs/RESULTS.md,
    "Speed (per stage)").
    ``timings``, if given, receives the seconds spent per stage, summed over calls (``sample`` is
    the surface sample; ``CUR+PCA+SC+SI`` share one ball query per face, ``SDF+DMS`` their rays).
    """

    def __init__(
        self, mesh: Mesh, blocks: Iterable[str] | None = None, version: str = FEATURE_VERSION,
        timings: dict[str, float] | None = None,
    ) -> None:
        if version not in VERSIONS:
            raise ValueError(f"unknown feature version {version!r} (computed: {', '.join(VERSIONS)})")
        block_ranges(blocks if blocks is not None else ())  # an unknown name fails here
        self.mesh, self.version = mesh, version
        self.blocks = {b for b, _ in BLOCKS} if blocks is None else {b for b, _ in BLOCKS if b in set(blocks)}
        self.timings = timings if timings is not None else {}
        self._sample: SurfaceSample | None = None
        self._agd: geodesic.VertexStatistics | None = None
        self._sdf_reference: np.ndarray | None = None

    def _timed(self, name: str, fn: Callable[[], object]) -> object:
        t0 = time.perf_counter()
        res = fn()
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
        return res

    def __call__(self, faces: np.ndarray | None = None) -> np.ndarray:
        """(Q, 600) float32 rows of the query ``faces`` (None: every face), in their order."""
        mesh, want, sl = self.mesh, self.blocks, block_slices()
        rows = mesh.n_faces if faces is None else len(faces)
        out = np.zeros((rows, N_FEATURES), dtype=np.float32)
        if rows == 0 or not want:
            return out
        beside = want & {"AGD", "SDF", "DMS"}  # the second thread's blocks: then the numba pass takes one core
        with ThreadPoolExecutor(1) as pool, numba_threads(1) if beside else nullcontext():
            rest = pool.submit(self._rays_and_distances, faces, out)
            self._neighbourhoods(faces, out)
            rest.result()
        if "COORD" in want:
            out[:, sl["COORD"]] = self._timed("COORD", lambda: coords.compute(mesh, faces))
        bad = ~np.isfinite(out).all(axis=0)
        if bad.any():
            names = feature_names()
            raise ValueError(f"non-finite features: {', '.join(names[i] for i in np.flatnonzero(bad)[:5])}")
        return out

    def _neighbourhoods(self, faces: np.ndarray | None, out: np.ndarray) -> None:
        """CUR, PCA, SC and SI (those wanted) into ``out``, from one ball pass over the surface sample."""
        mesh, want, sl = self.mesh, self.blocks, block_slices()
        local = {"CUR": curvature, "PCA": pca, "SC": shape_context, "SI": spin_image}
        if want & set(local):
            if self._sample is None:
                self._sample = self._timed("sample", lambda: surface_sample(mesh))
            params = {k: v for name, block in local.items() if name in want for k, v in block.SUMS.items()}
            sums = self._timed("CUR+PCA+SC+SI", lambda: neighbourhood_sums(mesh, self._sample, faces, **params))
            normals = query_faces(mesh, faces)[1]
            for name, value in sums.items():
                out[:, sl[name]] = self._timed("CUR+PCA+SC+SI", lambda: local[name].from_sums(value, normals))

    def _rays_and_distances(self, faces: np.ndarray | None, out: np.ndarray) -> None:
        """SDF, DMS and AGD (those wanted) into ``out``; the rays first, beside the surface sample
        (NumPy, holding the interpreter), then AGD's statistics (NumPy too) beside the numba pass."""
        mesh, want, sl = self.mesh, self.blocks, block_slices()
        if want & {"SDF", "DMS"}:
            out[:, sl["SDF"]], out[:, sl["DMS"]] = self._timed("SDF+DMS", lambda: self._sdf(faces))
        if "AGD" in want:
            if self._agd is None:
                self._agd = self._timed("AGD", lambda: geodesic.VertexStatistics(mesh, VERSIONS[self.version]))
            out[:, sl["AGD"]] = self._timed("AGD", lambda: self._agd.faces(faces))

    def _sdf(self, faces: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        raw = sdf.raw_values(self.mesh, faces)
        if self._sdf_reference is None:
            self._sdf_reference = raw
        return sdf.normalised(raw, self._sdf_reference)


def compute_features(
    mesh: Mesh, timings: dict[str, float] | None = None, blocks: Iterable[str] | None = None,
    faces: np.ndarray | None = None, version: str = FEATURE_VERSION,
) -> np.ndarray:
    """(Q, 600) float32 features of the query ``faces`` (None: all) of a mesh in the canonical frame:
    one call of :class:`FaceFeatures` (SDF and DMS normalised over the queries)."""
    return FaceFeatures(mesh, blocks, version, timings)(faces)


def to_images(feats: np.ndarray) -> np.ndarray:
    """(F, 600) -> (F, 1, 20, 30) float32: pixel (r, c) is column ``30 r + c`` (docs/FEATURES.md)."""
    f = np.asarray(feats, dtype=np.float32)
    if f.ndim != 2 or f.shape[1] != N_FEATURES:
        raise ValueError(f"expected (F, {N_FEATURES}) features, got {f.shape}")
    return np.ascontiguousarray(f.reshape(len(f), 1, *IMAGE_SHAPE))
