"""Mesh and label I/O, one module per format, chosen by file extension.

Reading keeps vertex and face order exactly as in the file. Labels are always per face (FDI,
0 = gingiva): PLY carries them as a face property ``label``; OBJ carries them in a Teeth3DS JSON
beside it (see :mod:`toothseg.io.teeth3ds`); STL and OFF carry
none. Every unreadable input raises :class:`toothseg.errors.InputError` with one line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fdi import Jaw, is_valid, jaw_of
from ..mesh import Mesh
from .atomic import atomic_path, write_text_atomic
from .ply import read_ply, write_ply
from .teeth3ds import instances_from_labels, read_teeth3ds_json, write_teeth3ds_json
from .trimesh_formats import read_trimesh_format, write_trimesh_format

__all__ = [
    "Scan", "READ_FORMATS", "read_scan", "read_mesh", "write_mesh", "write_ply",
    "write_teeth3ds_json", "write_tooth_meshes", "instances_from_labels", "atomic_path", "write_text_atomic",
]

READ_FORMATS = (".ply", ".obj", ".stl", ".off")


@dataclass(frozen=True)
class Scan:
    """A mesh read from disk, its per-face FDI labels (or None) and its jaw (or None)."""

    mesh: Mesh
    face_labels: np.ndarray | None
    jaw: Jaw | None
    path: Path
    id_patient: str | None = None


def _check_file(path: Path) -> None:
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    if path.suffix.lower() not in READ_FORMATS:
        raise InputError(f"{path}: unsupported format '{path.suffix}' (use one of {', '.join(READ_FORMATS)})")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: the file is empty")
    with path.open("rb") as fh:
        is_ply = fh.read(4) in (b"ply\n", b"ply\r")
    if is_ply and path.suffix.lower() != ".ply":
        raise InputError(f"{path}: a PLY file named '{path.suffix}'; give it the right extension")
    if not is_ply and path.suffix.lower() == ".ply":
        raise InputError(f"{path}: not a readable PLY mesh (no 'ply' header line)")


def read_scan(path: str | Path) -> Scan:
    """Read a mesh and whatever labels its format carries."""
    p = Path(path)
    _check_file(p)
    labels, jaw, pid = None, None, None
    if p.suffix.lower() == ".ply":
        mesh, labels = read_ply(p)
    else:
        mesh = read_trimesh_format(p)
        js = p.with_suffix(".json")
        if p.suffix.lower() == ".obj" and js.is_file():
            labels, jaw, pid = read_teeth3ds_json(js, mesh)
    if labels is not None:
        if len(labels) != mesh.n_faces:
            raise InputError(f"{p}: {len(labels)} labels for {mesh.n_faces} faces")
        bad = ~is_valid(labels)
        if bad.any():
            raise InputError(f"{p}: {int(bad.sum())} faces carry labels that are not FDI numbers (e.g. {int(labels[bad][0])})")
        jaw = jaw or jaw_of(labels)
    return Scan(mesh, labels, jaw, p, pid)


def read_mesh(path: str | Path) -> Mesh:
    """Read only the mesh."""
    return read_scan(path).mesh


def write_mesh(
    path: str | Path,
    mesh: Mesh,
    face_labels: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
    jaw: Jaw | None = None,
) -> list[Path]:
    """Write in the format of the suffix; labels go where the format carries them (PLY property,
    or a Teeth3DS JSON beside an OBJ, which then needs ``jaw``). Returns the files written."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext == ".ply":
        return [write_ply(p, mesh, face_labels, confidence)]
    if ext not in READ_FORMATS:
        raise InputError(f"{p}: unsupported output format '{p.suffix}'")
    out = [write_trimesh_format(p, mesh)]
    if ext == ".obj" and face_labels is not None:
        if jaw is None:
            raise ValueError("writing Teeth3DS labels needs the jaw")
        out.append(write_teeth3ds_json(p.with_suffix(".json"), mesh, face_labels, jaw, p.stem.split("_")[0]))
    return out


def write_tooth_meshes(
    out_dir: str | Path, stem: str, mesh: Mesh, face_labels: np.ndarray, ext: str = ".stl"
) -> list[Path]:
    """One mesh file per tooth, ``OUT_DIR/STEM_FDI.ext``, and one of the gingiva, ``OUT_DIR/STEM_gingiva.ext``,
    each with its faces of ``mesh`` in its coordinates (unreferenced vertices dropped)."""
    lab = np.asarray(face_labels)
    paths = []
    for t in np.unique(lab):
        sub, _ = mesh.submesh(lab == t)
        paths += write_mesh(Path(out_dir) / f"{stem}_{int(t) if t else 'gingiva'}{ext}", sub)
    return paths
