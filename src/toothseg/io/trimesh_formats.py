"""OBJ, OFF and STL through trimesh, order-preserving.

trimesh needs ``process=False, maintain_order=True``: ``process=False`` alone still drops
unreferenced vertices. STL stores a triangle soup with no shared vertices, so after reading
exact duplicate coordinates are merged in order of first appearance; face order is the file's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..mesh import Mesh
from .atomic import atomic_path
from .ply import _checked_mesh

__all__ = ["read_trimesh_format", "write_trimesh_format", "merge_soup"]


def merge_soup(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical vertices, numbering them in order of first appearance."""
    uniq, first, inv = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return uniq[order], rank[inv.reshape(-1)][faces]


def read_trimesh_format(path: Path) -> Mesh:
    """Read OBJ, OFF or STL (ASCII or binary) with vertex and face order kept."""
    import trimesh

    ext = path.suffix.lower().lstrip(".")
    if ext == "stl":
        _check_binary_stl(path)
    try:
        scene = trimesh.load_scene(str(path), file_type=ext, process=False, maintain_order=True)
        tm = scene.to_mesh()  # what trimesh.load(force="mesh") returns: a point cloud's vertices are dropped
        v = np.asarray(tm.vertices, dtype=np.float64)
        f = np.asarray(tm.faces, dtype=np.int64).reshape(-1, 3)
        if len(f) == 0:  # keep a point cloud's vertices, so that the error says what the file holds
            v = np.concatenate([np.zeros((0, 3)), *(g.vertices for g in scene.geometry.values())])
    except Exception as e:  # trimesh raises many types on malformed files
        cause: Exception = e
        try:
            path.read_bytes().decode("utf-8")
        except UnicodeDecodeError as u:
            cause = u  # binary garbage in a text format: say so, not how trimesh's decoding fallback failed
        raise InputError(f"{path}: not a readable {ext.upper()} mesh ({type(cause).__name__}: {cause})") from None
    if ext == "stl" and len(f):
        v, f = merge_soup(v, f)
    return _checked_mesh(path, v, f)


def _check_binary_stl(path: Path) -> None:
    """A binary STL is 84 bytes + 50 per triangle; anything else must be ASCII (``solid ...``)."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(84)
    n = int(np.frombuffer(head[80:84], "<u4")[0]) if len(head) == 84 else -1
    if size != 84 + 50 * n and not head.startswith(b"solid"):
        raise InputError(f"{path}: truncated or damaged binary STL ({size} bytes; its header's {max(n, 0)} "
                         f"triangles need {84 + 50 * max(n, 0)})")


def write_trimesh_format(path: str | Path, mesh: Mesh) -> Path:
    """Write OBJ, OFF or binary STL (format from the suffix), atomically."""
    ext = Path(path).suffix.lower().lstrip(".")
    with atomic_path(path) as tmp:
        mesh.to_trimesh().export(str(tmp), file_type=ext)
    return Path(path)
