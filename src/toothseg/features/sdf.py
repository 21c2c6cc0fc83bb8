"""SDF (72 dims) and DMS (24 dims) blocks: ray-based thickness and distance to the medial surface.

Shape diameter function (Shapira et al. 2008; used by Kalogerakis et al. 2010, Guo et al. 2015
and Xu et al. 2018, Sec. 4.2). From every face centroid ``RAYS`` = 35 rays are cast into the
inside (around ``-n``) with embree: one along ``-n`` and rings of 4 or 6 rays at angles
``gamma`` = 10, 25, 40, 55, 70, 85 degrees from it (ring azimuths start at the direction to the
face's first corner, so the pattern moves with the mesh). A ray's length ``t`` is the distance
to the first surface hit; a miss (dental scans are open shells: rays through the open base
escape) or a hit farther than ``CAP_MM`` = 20 mm counts as ``CAP_MM``.

Cones: full apex angles ``SDF_CONES_DEG`` = 30, 60, 90, 120, 150, 180 (a cone holds the rays
with ``gamma`` <= half its angle: 5, 11, 17, 23, 29, 35 rays). Per cone two statistics:
``mean`` (Shapira's: rays farther than one standard deviation from the median are dropped,
the rest averaged with weights ``cos gamma``) and ``median``. For a slab of thickness ``T`` a
ray at ``gamma`` has ``t = T / cos gamma``, so the 30-degree value is within 2 % of ``T``.

DMS, distance from the medial surface: a ray at ``gamma`` hitting at ``t`` bounds the radius
of the ball tangent to the surface at the face and empty of surface by ``t / (2 cos gamma)``;
the minimum over a cone's rays is the inscribed-ball radius, i.e. the distance to the medial
surface (``T/2`` for a slab). Cones ``DMS_CONES_DEG`` = 30, 60, 120, 180; capped at ``CAP_MM``.

Each of the 12 SDF and 4 DMS raw values (mm) comes in ``NORMALISATIONS`` = 6 versions: ``mm``
(raw), ``rel`` (divided by the value's median over the mesh's faces), and ``log1``, ``log2``,
``log4``, ``log8``: ``log(1 + a x) / log(1 + a)`` with ``x`` the value rescaled to [0, 1]
between its 1st and 99th percentile over the mesh (Shapira's log normalisation with
a = 1, 2, 4, 8, percentiles instead of min/max for robustness).
Order: normalisation-major, cone fastest: SDF column ``12*k + 6*stat + cone``, DMS column
``4*k + cone``.
"""

from __future__ import annotations

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from ..mesh import Mesh
from ._local import query_faces, tangent_frames

__all__ = [
    "CAP_MM", "RING_DEG", "SDF_CONES_DEG", "DMS_CONES_DEG", "NORMALISATIONS",
    "SDF_DIM", "DMS_DIM", "sdf_names", "dms_names", "cast", "raw_values", "normalised", "compute",
]

CAP_MM = 20.0
RING_DEG = ((0.0, 1), (10.0, 4), (25.0, 6), (40.0, 6), (55.0, 6), (70.0, 6), (85.0, 6))
SDF_CONES_DEG = (30, 60, 90, 120, 150, 180)
DMS_CONES_DEG = (30, 60, 120, 180)
SDF_STATS = ("mean", "median")
NORMALISATIONS = ("mm", "rel", "log1", "log2", "log4", "log8")
SDF_DIM = len(NORMALISATIONS) * len(SDF_STATS) * len(SDF_CONES_DEG)
DMS_DIM = len(NORMALISATIONS) * len(DMS_CONES_DEG)
_RAY_OFFSET_MM = 1e-3


def sdf_names() -> list[str]:
    return [f"SDF.{k}.{s}.c{c}" for k in NORMALISATIONS for s in SDF_STATS for c in SDF_CONES_DEG]


def dms_names() -> list[str]:
    return [f"DMS.{k}.c{c}" for k in NORMALISATIONS for c in DMS_CONES_DEG]


def _ray_pattern() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per ray: angle gamma from -n (rad), azimuth (rad), and ring index."""
    gam, psi, ring = [], [], []
    for r, (deg, count) in enumerate(RING_DEG):
        off = 0.5 * np.pi * r / max(count, 1)  # stagger successive rings
        for k in range(count):
            gam.append(np.radians(deg))
            psi.append(off + 2.0 * np.pi * k / count)
            ring.append(r)
    return np.array(gam), np.array(psi), np.array(ring)


def cast(mesh: Mesh, faces: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Ray lengths ``(Q, R)`` in mm from the query ``faces`` (None: all; misses and hits beyond the
    cap -> ``CAP_MM``) and ray angles ``(R,)``."""
    gam, psi, _ = _ray_pattern()
    c, n, corner = query_faces(mesh, faces)
    n = n.copy()
    n[np.linalg.norm(n, axis=1) == 0] = (0.0, 0.0, 1.0)  # degenerate faces: any direction
    t1, t2 = tangent_frames(n, corner - c)
    side = np.cos(psi)[None, :, None] * t1[:, None] + np.sin(psi)[None, :, None] * t2[:, None]
    dirs = -np.cos(gam)[None, :, None] * n[:, None] + np.sin(gam)[None, :, None] * side  # (F, R, 3)
    origin = mesh.vertices.min(axis=0)  # shift for float32 precision
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene=scene, vertices=(mesh.vertices - origin).astype(np.float32),
                 indices=mesh.faces.astype(np.int32))
    start = (c - origin)[:, None, :] + _RAY_OFFSET_MM * dirs
    res = scene.run(start.reshape(-1, 3).astype(np.float32), dirs.reshape(-1, 3).astype(np.float32), output=1)
    t = res["tfar"].astype(np.float64) + _RAY_OFFSET_MM
    t[res["primID"] < 0] = CAP_MM
    return np.minimum(t, CAP_MM).reshape(len(c), len(gam)), gam


def _cone_columns(cone_deg: float, gam: np.ndarray) -> np.ndarray:
    return np.flatnonzero(gam <= np.radians(cone_deg) / 2 + 1e-9)


def _shapira_mean(t: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted mean of each row over the rays within one standard deviation of the row median."""
    med = np.median(t, axis=1, keepdims=True)
    keep = np.abs(t - med) <= t.std(axis=1, keepdims=True) + 1e-9
    ww = keep * w[None, :]
    return (ww * t).sum(axis=1) / ww.sum(axis=1)


def _normalised(raw: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(Q, 6, C): the ``NORMALISATIONS`` of each column of ``raw`` (Q, C), with the medians and
    percentiles of the same columns of ``reference`` (the mesh's faces)."""
    med = np.median(reference, axis=0)
    rel = raw / np.maximum(med, 1e-6)
    lo, hi = np.percentile(reference, [1.0, 99.0], axis=0)
    x = np.clip((raw - lo) / np.maximum(hi - lo, 1e-6), 0.0, 1.0)
    logs = [np.log1p(a * x) / np.log1p(a) for a in (1.0, 2.0, 4.0, 8.0)]
    return np.stack([raw, rel, *logs], axis=1)


def raw_values(mesh: Mesh, faces: np.ndarray | None = None) -> np.ndarray:
    """(Q, 16) the 12 SDF values (stat-major, cone fastest) and the 4 DMS values, in mm, of the
    query ``faces`` (None: all)."""
    t, gam = cast(mesh, faces)
    cosg = np.cos(gam)
    sdf = []
    for stat in SDF_STATS:
        for cone in SDF_CONES_DEG:
            cols = _cone_columns(cone, gam)
            tc = t[:, cols]
            sdf.append(_shapira_mean(tc, cosg[cols]) if stat == "mean" else np.median(tc, axis=1))
    ball = np.minimum(t / (2.0 * np.maximum(cosg, 1e-6))[None, :], CAP_MM)
    dms = [ball[:, _cone_columns(cone, gam)].min(axis=1) for cone in DMS_CONES_DEG]
    return np.stack(sdf + dms, axis=1)


def normalised(raw: np.ndarray, reference: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(SDF (Q, 72), DMS (Q, 24))`` float32 from :func:`raw_values`, in the column orders of the
    module docstring, normalised over ``reference`` (raw values of the mesh's faces; None: ``raw``)."""
    ref = raw if reference is None else reference
    n_sdf = len(SDF_STATS) * len(SDF_CONES_DEG)
    f = len(raw)
    return (
        _normalised(raw[:, :n_sdf], ref[:, :n_sdf]).reshape(f, SDF_DIM).astype(np.float32),
        _normalised(raw[:, n_sdf:], ref[:, n_sdf:]).reshape(f, DMS_DIM).astype(np.float32),
    )


def compute(mesh: Mesh, faces: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(SDF (Q, 72), DMS (Q, 24))`` float32 of the query ``faces`` (None: all), in the column
    orders of the module docstring (normalised over the query faces)."""
    return normalised(raw_values(mesh, faces))
