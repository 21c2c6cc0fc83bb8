"""The input both peer networks see (issue #14 [peers]): a scan as ~10,000 cells.

A *cell* is one triangle of the scan simplified to 10,000 faces, as in MeshSegNet (Lian et al.,
IEEE TMI 2020: scans downsampled to 10,000 cells) and in the DGCNN runs on dental scans.
:func:`prepare` does, in order:

1. the canonical frame exactly as toothseg's pipeline (:func:`toothseg.orient.canonical_frame`),
   or, with ``frame=False`` (the peers trained with their papers' random rotations), the scan in
   its own coordinates as the user gives it;
2. the jaw: given (training: the manifest's) or detected (:func:`toothseg.orient.resolve_jaw`, in
   the canonical frame whatever ``frame`` says); the papers assume the jaw is known, toothseg does
   not, so neither do the peers at inference;
3. uniform quadric simplification to 10,000 faces (:class:`toothseg.simplify.Simplifier`,
   ``mode="uniform"``); scans with ≤ 10,000 faces are kept as they are;
4. labels carried to the cells from the nearest original face (:func:`toothseg.simplify.backproject`);
5. the 15 per-cell inputs of MeshSegNet: the 3 corners' coordinates (9), the
   centroid (3), the unit normal (3), normalised per scan (:func:`cell_inputs`).

Classes are jaw-specific (one model for both jaws, as TGNet / Teeth3DS): 17 classes, 0 gingiva,
1..8 = FDI 11..18 (upper) / 31..38 (lower), 9..16 = FDI 21..28 (upper) / 41..48 (lower). FDI 1x on
an upper jaw and 3x on a lower jaw both lie at canonical −x (:func:`toothseg.fdi.left_sign`), so a
class is a canonical side and a tooth type.

Prepared cells of the shared scans are cached in ``/work/cache/peers`` (never in the repository),
one ``.npz`` per scan, keyed by the file's path, size and mtime and :data:`PREP_VERSION`.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from toothseg.data import SharedDataset
from toothseg.fdi import Jaw
from toothseg.mesh import Mesh
from toothseg.orient import canonical_frame, resolve_jaw
from toothseg.simplify import Simplifier, backproject

__all__ = [
    "PREP_VERSION", "N_CELLS", "N_CLASSES", "N_INPUTS", "CACHE", "Cells", "prepare", "cell_inputs",
    "fdi_to_class", "class_to_fdi", "prepare_dataset", "sample_cells", "random_rotation",
]

PREP_VERSION = "peers-cells-1"
"""Changes whenever :func:`prepare` would give other cells; part of every cache key."""
N_CELLS = 10_000
"""Faces after simplification (MeshSegNet's 10,000 cells)."""
N_CLASSES = 17
N_INPUTS = 15
CACHE = Path(os.environ.get("TOOTHSEG_PEERS_CACHE", "/work/cache/peers"))


@dataclass(frozen=True)
class Cells:
    """One scan as cells, in the canonical frame (or the scan's own: :func:`prepare`'s ``frame``).

    mesh : the simplified mesh (cells = its faces), mm.
    inputs : (N, 15) float32 network inputs (:func:`cell_inputs`).
    centroids, normals : (N, 3) raw cell centroids (mm) and unit normals, in ``mesh``'s frame.
    areas : (N,) cell areas (mm²), the weights of area-weighted accuracy.
    labels : (N,) int64 classes (0..16), or None for an unlabelled scan.
    jaw : the given or detected jaw.  matrix : 4×4 input → ``mesh`` transform (identity without frame).
    name, source : where the scan came from (empty for a mesh given directly).
    """

    mesh: Mesh
    inputs: np.ndarray
    centroids: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    labels: np.ndarray | None
    jaw: Jaw
    matrix: np.ndarray
    name: str = ""
    source: str = ""

    @property
    def n(self) -> int:
        return self.mesh.n_faces

    def rotated(self, rotation: np.ndarray) -> "Cells":
        """The same cells rotated by the 3×3 ``rotation`` about the canonical origin, inputs
        recomputed (the ``--rotate`` augmentation; labels and jaw unchanged)."""
        m = np.eye(4)
        m[:3, :3] = rotation
        small = self.mesh.transformed(m)
        return replace(self, mesh=small, inputs=cell_inputs(small), centroids=small.face_centroids,
                       normals=small.face_normals, matrix=m @ self.matrix)


# --- classes -------------------------------------------------------------------------------------

def _class_tables() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per jaw: FDI → class (256 entries, −1 = not of this jaw) and class → FDI (17 entries)."""
    out = {}
    for jaw, (neg_x, pos_x) in {"upper": (1, 2), "lower": (3, 4)}.items():
        to_fdi = np.array([0] + [10 * neg_x + t for t in range(1, 9)] + [10 * pos_x + t for t in range(1, 9)])
        to_class = np.full(256, -1, dtype=np.int64)
        to_class[to_fdi] = np.arange(N_CLASSES)
        out[jaw] = (to_class, to_fdi)
    return out


_TABLES = _class_tables()


def fdi_to_class(labels: np.ndarray, jaw: Jaw) -> np.ndarray:
    """(N,) classes 0..16 of FDI ``labels`` on a ``jaw`` (ValueError for a label of the other jaw)."""
    lab = np.asarray(labels, dtype=np.int64)
    if lab.size and (lab.min() < 0 or lab.max() > 255):
        raise ValueError("FDI labels must be in 0..255")
    cls = _TABLES[jaw][0][lab]
    if np.any(cls < 0):
        raise ValueError(f"labels {sorted(set(lab[cls < 0].tolist()))} are not teeth of a {jaw} jaw")
    return cls


def class_to_fdi(classes: np.ndarray, jaw: Jaw) -> np.ndarray:
    """(N,) FDI numbers of classes 0..16 on a ``jaw``."""
    return _TABLES[jaw][1][np.asarray(classes, dtype=np.int64)]


# --- inputs --------------------------------------------------------------------------------------

def cell_inputs(small: Mesh) -> np.ndarray:
    """(N, 15) float32 MeshSegNet inputs of a mesh's cells (Lian et al. 2020), normalised per scan.

    Columns 0–8: the three corners (x, y, z each), 9–11: the centroid, 12–14: the unit normal.
    Coordinates and centroids: minus the mean of the mesh's vertices, divided by the per-axis
    standard deviation of the vertices (one mean and std per axis x, y, z, shared by corners and
    centroids). Normals: unit face normals, then minus their per-axis mean and divided by their
    per-axis standard deviation over the cells. (Std's below 1e-8 are taken as 1.)
    """
    v = small.vertices
    mean, std = v.mean(axis=0), v.std(axis=0)
    std = np.where(std > 1e-8, std, 1.0)
    corners = (small.triangles - mean) / std  # (N, 3, 3)
    cen = (small.face_centroids - mean) / std
    n = small.face_normals
    nstd = n.std(axis=0)
    nrm = (n - n.mean(axis=0)) / np.where(nstd > 1e-8, nstd, 1.0)
    return np.concatenate([corners.reshape(-1, 9), cen, nrm], axis=1).astype(np.float32)


def prepare(mesh: Mesh, labels: np.ndarray | None = None, jaw: str | None = None,
            n_cells: int = N_CELLS, name: str = "", source: str = "", frame: bool = True) -> Cells:
    """The :class:`Cells` of a scan (steps 1–5 of the module docstring).

    ``labels``: (F,) FDI per input face, or None.  ``jaw``: "upper"/"lower", or None/"auto" to detect it.
    ``frame``: cells in the canonical frame (True) or in the scan's own coordinates (False).
    """
    known = jaw in ("upper", "lower")
    canonical = canonical_frame(mesh) if frame or not known else None
    oriented = canonical.apply(mesh) if canonical is not None else None
    j = jaw if known else resolve_jaw(oriented, jaw)
    full, matrix = (oriented, canonical.matrix) if frame else (mesh, np.eye(4))
    small = Simplifier(mode="uniform", target_faces=n_cells).simplify(full)
    cls = None
    if labels is not None:
        lab = np.asarray(labels, dtype=np.int64)
        if len(lab) != mesh.n_faces:
            raise ValueError(f"{len(lab)} labels for {mesh.n_faces} faces")
        cls = fdi_to_class(lab if small is full else backproject(full, small, lab), j)
    return _cells(small, cls, j, matrix, name, source)


def _cells(small: Mesh, cls: np.ndarray | None, jaw: Jaw, matrix: np.ndarray, name: str, source: str) -> Cells:
    return Cells(small, cell_inputs(small), small.face_centroids, small.face_normals, small.face_areas,
                 cls, jaw, np.asarray(matrix, dtype=np.float64), name, source)


# --- cache and dataset ---------------------------------------------------------------------------

def _key(path: Path, n_cells: int) -> str:
    st = path.stat()
    raw = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{PREP_VERSION}|{n_cells}"
    return hashlib.sha1(raw.encode()).hexdigest()[:20]


def _load(f: Path, name: str, source: str) -> Cells:
    z = np.load(f)
    small = Mesh(z["vertices"], z["faces"])
    return _cells(small, z["labels"].astype(np.int64), str(z["jaw"]), z["matrix"], name, source)


def _save(f: Path, c: Cells) -> None:
    f.parent.mkdir(parents=True, exist_ok=True)
    tmp = f.with_name(f.name + f".{os.getpid()}.tmp.npz")
    np.savez(tmp, vertices=c.mesh.vertices, faces=c.mesh.faces, labels=c.labels, jaw=c.jaw, matrix=c.matrix)
    os.replace(tmp, f)


def prepare_dataset(split: str | list[str], sources: list[str] | None = None, root: str | Path | None = None,
                    cache: Path | None = CACHE, n_cells: int = N_CELLS, limit: int | None = None) -> list[Cells]:
    """The :class:`Cells` of every shared scan of ``split`` (and ``sources``; None = all), with the
    manifest's labels and jaw, from the cache when there (``cache`` None: no cache).
    ``root``: the shared data folder (None: :func:`toothseg.data.find_shared_data`). ``limit``: the first N scans."""
    from rich.progress import track

    ds = SharedDataset(root, split=split, source=sources)
    n = len(ds) if limit is None else min(limit, len(ds))
    out = []
    for i in track(range(n), description=f"cells of {n} {split} scans", total=n, transient=True):
        e = ds.entries[i]
        path = ds.path(i)
        f = None if cache is None else Path(cache) / f"{_key(path, n_cells)}.npz"
        if f is not None and f.is_file():
            out.append(_load(f, e.file, e.source))
            continue
        item = ds[i]
        c = prepare(item.mesh, item.labels, item.jaw, n_cells, e.file, e.source)
        if f is not None:
            _save(f, c)
        out.append(c)
    return out


# --- sampling and augmentation -------------------------------------------------------------------

def sample_cells(cells: Cells, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) indices of ``n`` cells for one training sample (MeshSegNet: 6,000 of the 10,000 cells
    per sample, tooth cells favoured): all tooth cells and random gingival cells to
    fill, as the authors' training does; ``n`` random tooth cells if there are more than ``n``;
    without replacement, but with replacement if the scan has fewer than ``n`` cells. Unlabelled
    cells: uniform."""
    if cells.n < n:
        return rng.choice(cells.n, n, replace=True)
    if cells.labels is None:
        return rng.choice(cells.n, n, replace=False)
    teeth, gum = np.flatnonzero(cells.labels > 0), np.flatnonzero(cells.labels == 0)
    if len(teeth) >= n:
        return rng.choice(teeth, n, replace=False)
    idx = np.concatenate([teeth, rng.choice(gum, n - len(teeth), replace=False)])
    return rng.permutation(idx)


def random_rotation(rng: np.random.Generator, max_angle: float = np.pi) -> np.ndarray:
    """A 3×3 rotation by angles uniform in [−max_angle, max_angle] about x, y and z (in that order)."""
    return Rotation.from_euler("xyz", rng.uniform(-max_angle, max_angle, 3)).as_matrix()
