"""PLY (ASCII and binary) with per-face ``label``, RGB and ``confidence`` properties, via plyfile."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement, PlyElementParseError

from ..errors import InputError
from ..fdi import colors
from ..mesh import Mesh
from .atomic import atomic_path

__all__ = ["read_ply", "read_face_confidence", "write_ply"]


_TRIANGLES = {"face": {"vertex_indices": 3, "vertex_index": 3}}


def _read(path: Path) -> PlyData:
    """The parsed file: a binary file of triangles through plyfile's memory map (lists of known
    length: fast), anything else (ASCII, polygons) through its general reader."""
    try:
        return PlyData.read(str(path), known_list_len=_TRIANGLES)
    except PlyElementParseError:  # a face that is not a triangle: read it all to report it
        return PlyData.read(str(path))


def read_face_confidence(path: str | Path) -> np.ndarray | None:
    """(F,) the face ``confidence`` property of a PLY written by :func:`write_ply` (None without it)."""
    try:
        face = _read(Path(path))["face"]
    except Exception as e:  # plyfile raises many types on malformed files
        raise InputError(f"{path}: not a readable PLY mesh ({type(e).__name__}: {e})") from None
    return np.asarray(face["confidence"], dtype=np.float64) if "confidence" in face.data.dtype.names else None


def read_ply(path: Path) -> tuple[Mesh, np.ndarray | None]:
    """Mesh and per-face FDI labels (None when the file has no face ``label`` property)."""
    try:
        ply = _read(path)
        vert = ply["vertex"]
        v = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64)
        if "face" not in ply:  # a point cloud
            return _checked_mesh(path, v, np.zeros((0, 3), np.int64)), None
        face = ply["face"]
        names = face.data.dtype.names
        key = "vertex_indices" if "vertex_indices" in names else "vertex_index"
        raw = face[key]
    except InputError:
        raise
    except Exception as e:  # plyfile raises many types on malformed files
        raise InputError(f"{path}: not a readable PLY mesh ({type(e).__name__}: {e})") from None
    if len(raw) and raw.dtype != object:
        f = np.asarray(raw).reshape(len(raw), -1)
    else:
        lengths = np.fromiter((len(r) for r in raw), dtype=np.int64, count=len(raw))
        if np.any(lengths != 3):
            raise InputError(f"{path}: only triangle faces are supported ({int((lengths != 3).sum())} faces are not triangles)")
        f = np.stack(raw).reshape(-1, 3) if len(raw) else np.zeros((0, 3), np.int64)
    if f.shape[1] != 3:
        raise InputError(f"{path}: only triangle faces are supported (faces have {f.shape[1]} corners)")
    labels = np.asarray(face["label"]).astype(np.int64) if "label" in names else None
    return _checked_mesh(path, v, f), labels


def _checked_mesh(path: Path, v: np.ndarray, f: np.ndarray) -> Mesh:
    """Build a Mesh, turning structural problems into one InputError line."""
    if len(f) == 0:
        cloud = f", only {len(v)} vertices (a point cloud?); segmenting needs a triangle mesh" if len(v) else ""
        raise InputError(f"{path}: the mesh has no faces{cloud}")
    if not np.isfinite(v).all():
        raise InputError(f"{path}: {int((~np.isfinite(v)).any(axis=1).sum())} vertices have NaN or infinite coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"{path}: face vertex index out of range (0..{len(v) - 1})")
    return Mesh(v, f)


def write_ply(
    path: str | Path,
    mesh: Mesh,
    face_labels: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
    binary: bool = True,
) -> Path:
    """Write a binary little-endian PLY: float32 vertices; faces with ``label`` (uchar FDI),
    ``red/green/blue`` from :data:`toothseg.fdi.palette` and ``confidence`` (float32, 0–1) when given.
    Vertex and face order are those of ``mesh``. Written atomically."""
    vdata = np.empty(mesh.n_vertices, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    vdata["x"], vdata["y"], vdata["z"] = mesh.vertices.T
    fields: list[tuple] = [("vertex_indices", "<i4", (3,))]
    if face_labels is not None:
        fields += [("label", "u1"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if confidence is not None:
        fields += [("confidence", "<f4")]
    fdata = np.empty(mesh.n_faces, dtype=fields)
    fdata["vertex_indices"] = mesh.faces
    if face_labels is not None:
        lab = np.asarray(face_labels).reshape(-1)
        if len(lab) != mesh.n_faces:
            raise ValueError(f"{len(lab)} labels for {mesh.n_faces} faces")
        fdata["label"] = lab
        rgb = colors(lab)
        fdata["red"], fdata["green"], fdata["blue"] = rgb.T
    if confidence is not None:
        fdata["confidence"] = np.clip(np.asarray(confidence, dtype=np.float64).reshape(-1), 0, 1)
    face_el = PlyElement.describe(fdata, "face", len_types={"vertex_indices": "u1"})
    ply = PlyData([PlyElement.describe(vdata, "vertex"), face_el], text=not binary, byte_order="<")
    with atomic_path(path) as tmp:
        if binary:
            _write_binary(tmp, ply, vdata, fdata)
        else:
            ply.write(str(tmp))
    return Path(path)


def _write_binary(path: Path, ply: PlyData, vdata: np.ndarray, fdata: np.ndarray) -> None:
    """The bytes plyfile's binary writer gives (it loops over the faces in Python): the header,
    the vertex records, then the face records with the list length (3) before ``vertex_indices``."""
    names = fdata.dtype.names
    rec = np.empty(len(fdata), dtype=[("n", "u1")] + [(n, fdata.dtype.fields[n][0]) for n in names])
    rec["n"] = 3
    for n in names:
        rec[n] = fdata[n]
    with open(path, "wb") as fh:
        fh.write(ply.header.encode("ascii") + b"\n")
        fh.write(vdata.tobytes())
        fh.write(rec.tobytes())
