"""Per-face labels: their conversion to per-vertex labels and back, one documented rule each way,
and their area accuracy (Eq. 12, shared by :mod:`toothseg.nets` and :mod:`toothseg.metrics`).

- face → vertex: each vertex takes the label that covers the largest area among its incident
  faces (ties go to the smaller label, so gingiva wins a tie); a vertex with no face gets 0.
- vertex → face: each face takes the label shared by at least two of its three corners; a face
  whose three corners all differ gets the smallest of the three (gingiva whenever it is one).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .mesh import Mesh

__all__ = ["area_accuracy", "face_to_vertex", "vertex_to_face"]


def area_accuracy(pred: np.ndarray, target: np.ndarray, areas: np.ndarray) -> float:
    """Eq. 12 over the given faces: correctly labelled area / total area (nan for no area)."""
    a = np.asarray(areas, dtype=np.float64)
    total = float(a.sum())
    return float(a[np.asarray(pred) == np.asarray(target)].sum() / total) if total > 0 else float("nan")


def face_to_vertex(mesh: Mesh, face_labels: np.ndarray) -> np.ndarray:
    """(V,) vertex labels: the area-weighted majority label of each vertex's incident faces."""
    fl = np.asarray(face_labels).reshape(-1)
    if len(fl) != mesh.n_faces:
        raise ValueError(f"{len(fl)} labels for {mesh.n_faces} faces")
    uniq, idx = np.unique(fl, return_inverse=True)
    f_by_l = sp.csr_matrix(
        (mesh.face_areas + 1e-300, (np.arange(len(fl)), idx)), shape=(len(fl), len(uniq))
    )
    score = (mesh.vertex_face_matrix @ f_by_l).toarray()
    out = uniq[score.argmax(axis=1)] if len(uniq) else np.zeros(mesh.n_vertices, fl.dtype)
    out[score.max(axis=1) <= 0] = 0
    return out.astype(fl.dtype, copy=False)


def vertex_to_face(mesh: Mesh, vertex_labels: np.ndarray) -> np.ndarray:
    """(F,) face labels: the majority of the three corner labels, else the smallest of them."""
    vl = np.asarray(vertex_labels).reshape(-1)
    if len(vl) != mesh.n_vertices:
        raise ValueError(f"{len(vl)} labels for {mesh.n_vertices} vertices")
    c = vl[mesh.faces]
    a, b, d = c[:, 0], c[:, 1], c[:, 2]
    return np.where((a == b) | (a == d), a, np.where(b == d, b, c.min(axis=1)))
