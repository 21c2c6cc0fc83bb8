"""Atypical dentitions made from a real labelled jaw on the mesh, so that they pass every stage.

The jaw is in its canonical frame (z occlusal, y anterior: :mod:`toothseg.orient`). :func:`remove_crown`
takes a tooth out with its space kept (a missing tooth): its crown becomes a membrane spanning its gingival
margin (a healed ridge), labelled gingiva. :func:`close_spaces` does that to a pair of premolars or molars,
one on each side, and closes the spaces as an orthodontic extraction case ends: the teeth in front of
them are moved back (−y) by the removed crowns' length less ``gap_mm``, those behind stay, and the gingiva,
the palate and the removed crowns between follow smoothly (a harmonic field on the mesh). Faces and their
order are kept (labels stay per face; no face is made or removed), so a variant is labelled exactly.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from ..mesh import Mesh

__all__ = ["remove_crown", "close_spaces", "harmonic", "new_folds", "FOLD_RAD"]

_BLEND_MM = 5.0  # the two sides' retractions are blended over this half-width about the midline (x = 0)
#: adjacent faces whose normals lie more than this apart (radians) are folded onto each other
FOLD_RAD = 2 * np.pi / 3
#: weight of the pull toward the given values of vertices that no fixed vertex reaches (keeps the solve regular)
_EPS = 1e-8


def harmonic(mesh: Mesh, faces: np.ndarray, fixed: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(V, C) ``values`` with every vertex of ``faces`` that is not ``fixed`` replaced by the harmonic
    interpolation (uniform graph Laplacian over the edges of ``faces``) of the ``fixed`` vertices' values:
    smooth, with no extremum inside, so a membrane spanned by a closed margin has no fold."""
    e = mesh.edges_unique[np.unique(mesh.face_edges[faces])]
    n = mesh.n_vertices
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj = adj + adj.T
    free = np.zeros(n, dtype=bool)
    free[mesh.faces[faces].ravel()] = True
    free &= ~np.asarray(fixed, dtype=bool)
    out = np.array(values, dtype=np.float64)
    if not free.any():
        return out
    i, b = np.flatnonzero(free), np.flatnonzero(~free)
    a_ii = adj[i][:, i]
    lap = sp.diags(np.asarray(adj[i].sum(1)).ravel() + _EPS) - a_ii
    rhs = adj[i][:, b] @ out[b] + _EPS * out[i]
    out[i] = spsolve(lap.tocsc(), rhs).reshape(len(i), -1)
    return out


def new_folds(before: Mesh, after: Mesh) -> int:
    """Pairs of adjacent faces of ``after`` folded onto each other (normals over :data:`FOLD_RAD` apart) that
    were not in ``before`` (the same faces, other vertex positions): the realism of a variant (a real scan
    has next to none)."""
    return int(np.sum((after.face_adjacency_angles > FOLD_RAD) & (before.face_adjacency_angles <= FOLD_RAD)))


def _crown(mesh: Mesh, labels: np.ndarray, fdi: int) -> tuple[np.ndarray, np.ndarray]:
    """The faces of tooth ``fdi`` (mask) and the vertices on its border with other labels (mask)."""
    own = labels == fdi
    mine = np.zeros(mesh.n_vertices, dtype=bool)
    mine[mesh.faces[own].ravel()] = True
    other = np.zeros(mesh.n_vertices, dtype=bool)
    other[mesh.faces[~own].ravel()] = True
    return own, mine & other


def remove_crown(mesh: Mesh, labels: np.ndarray, fdi: int) -> tuple[Mesh, np.ndarray]:
    """Tooth ``fdi`` missing, its space kept: its crown's vertices become the membrane (:func:`harmonic`)
    spanning its gingival margin, no higher than they were; its faces labelled gingiva."""
    lab = np.asarray(labels)
    own, margin = _crown(mesh, lab, fdi)
    if not margin.any() or not own.any():
        raise ValueError(f"no tooth {fdi} with a margin in these labels")
    v = harmonic(mesh, own, margin, mesh.vertices)
    v[:, 2] = np.minimum(v[:, 2], mesh.vertices[:, 2])
    return Mesh(v, mesh.faces), np.where(own, 0, lab)


def close_spaces(mesh: Mesh, labels: np.ndarray, pair: tuple[int, int], gap_mm: float = 0.5) -> tuple[Mesh, np.ndarray]:
    """Teeth ``pair`` (a premolar or molar on each side, e.g. 14 and 24) extracted and their spaces closed:
    :func:`remove_crown` on each; every other crown moved back (−y) as one piece, by ``length − gap_mm``
    (``length``: the removed crown's extent in y on its side, blended across the midline) if it lies in
    front of its side's removed crown, else not; the other vertices by the :func:`harmonic` interpolation
    of the crowns' shifts, so that the gingiva and the removed crowns between are squeezed smoothly."""
    lab = np.asarray(labels)
    if len(pair) != 2 or any(t % 10 < 4 for t in pair):
        raise ValueError(f"closing spaces takes a premolar or molar on each side, not {pair}")
    x, y = mesh.vertices[:, 0], mesh.vertices[:, 1]
    sides = []
    for t in pair:
        own, _ = _crown(mesh, lab, t)
        if not own.any():
            raise ValueError(f"no tooth {t} in these labels")
        verts = np.unique(mesh.faces[own])
        sides.append((float(np.sign(x[verts].mean())), float(y[verts].mean()), max(np.ptp(y[verts]) - gap_mm, 0.0)))
    (s0, c0, l0), (s1, c1, l1) = sides
    if s0 == s1:
        raise ValueError(f"teeth {pair} lie on one side of the arch")
    for t in pair:
        mesh, lab = remove_crown(mesh, lab, t)
    shift = np.zeros(mesh.n_vertices)
    fixed = np.zeros(mesh.n_vertices, dtype=bool)
    for t in np.unique(lab[lab > 0]):  # every other crown moves as one piece
        verts = np.unique(mesh.faces[lab == t])
        cx, cy = x[verts].mean(), y[verts].mean()
        toward_1 = float(np.clip(0.5 + 0.5 * s1 * cx / _BLEND_MM, 0.0, 1.0))  # 1 on pair[1]'s side
        in_front = cy > (c1 if toward_1 >= 0.5 else c0)
        shift[verts] = ((1.0 - toward_1) * l0 + toward_1 * l1) * in_front
        fixed[verts] = True
    shift = harmonic(mesh, np.ones(mesh.n_faces, dtype=bool), fixed, shift[:, None])[:, 0]
    v = mesh.vertices.copy()
    v[:, 1] -= shift
    return Mesh(v, mesh.faces), lab
