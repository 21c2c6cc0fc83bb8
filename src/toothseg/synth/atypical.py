"""Atypical dentitions made from a real labelled jaw on the mesh, so that they pass every stage.

The jaw is in its canonical frame (z occlusal, y anterior: :mod:`toothseg.orient`). :func:`remove_crown`
takes a tooth out with its space kept (a missing tooth): its crown is lowered to the height of its
gingival margin and labelled gingiva. :func:`close_spaces` does that to a pair of premolars or molars,
one on each side, and closes the spaces as an orthodontic extraction case ends: the teeth in front of
them, with their gingiva and the palate, are moved back (−y) by the removed crowns' length, and the
removed crowns' strips are squeezed to ``gap_mm``. Faces and their order are kept (labels stay per face;
no face is made or removed), so a variant is labelled exactly.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..mesh import Mesh

__all__ = ["remove_crown", "close_spaces"]

_BLEND_MM = 5.0  # the two sides' retractions are blended over this half-width about the midline (x = 0)
_SPREAD_MM = 8.0  # how much wider (each way in y) the squeezed band is far from a removed crown


def _crown_vertices(mesh: Mesh, labels: np.ndarray, fdi: int) -> tuple[np.ndarray, np.ndarray]:
    """The vertices of tooth ``fdi`` only (inside its crown) and those on its border with other labels."""
    f = mesh.faces
    mine = np.zeros(mesh.n_vertices, dtype=bool)
    mine[f[labels == fdi].ravel()] = True
    other = np.zeros(mesh.n_vertices, dtype=bool)
    other[f[labels != fdi].ravel()] = True
    return np.flatnonzero(mine & ~other), np.flatnonzero(mine & other)


def remove_crown(mesh: Mesh, labels: np.ndarray, fdi: int) -> tuple[Mesh, np.ndarray]:
    """Tooth ``fdi`` missing, its space kept: each vertex inside its crown lowered to the height of its
    gingival margin there (the inverse-distance mean of the 8 nearest margin vertices in the occlusal
    plane), its faces labelled gingiva."""
    lab = np.asarray(labels)
    inside, margin = _crown_vertices(mesh, lab, fdi)
    if not len(inside) or not len(margin):
        raise ValueError(f"no tooth {fdi} with a margin in these labels")
    v = mesh.vertices.copy()
    d, j = cKDTree(v[margin, :2]).query(v[inside, :2], k=min(8, len(margin)))
    w = 1.0 / np.maximum(np.atleast_2d(d), 1e-3)
    v[inside, 2] = np.minimum(v[inside, 2], (w * v[margin[np.atleast_2d(j)], 2]).sum(1) / w.sum(1))
    return Mesh(v, mesh.faces), np.where(lab == fdi, 0, lab)


def close_spaces(mesh: Mesh, labels: np.ndarray, pair: tuple[int, int], gap_mm: float = 0.5) -> tuple[Mesh, np.ndarray]:
    """Teeth ``pair`` (a premolar or molar on each side, e.g. 14 and 24) extracted and their spaces closed:
    :func:`remove_crown` on each, then every vertex moved back (−y) by ``ramp × (length − gap_mm)``, where
    ``length`` is the removed crown's extent in y and ``ramp`` rises from 0 behind it to 1 in front of it
    (each side by its own crown, blended across the midline); every other crown moves as one piece (by
    the median of its vertices' shifts), so that only gingiva and the removed crowns are squeezed."""
    lab = np.asarray(labels)
    if len(pair) != 2 or any(t % 10 < 4 for t in pair):
        raise ValueError(f"closing spaces takes a premolar or molar on each side, not {pair}")
    y = mesh.vertices[:, 1]
    x = mesh.vertices[:, 0]
    sides = []
    for t in pair:
        inside, margin = _crown_vertices(mesh, lab, t)
        ys = y[np.r_[inside, margin]]
        if not len(ys):
            raise ValueError(f"no tooth {t} in these labels")
        y0, y1 = ys.min(), ys.max()
        # away from the crown (across the palate, down the gingiva) the squeeze is spread over a wider band
        wide = np.clip(cKDTree(mesh.vertices[np.r_[inside, margin], :2]).query(mesh.vertices[:, :2])[0] - 2.0,
                       0.0, _SPREAD_MM)
        ramp = np.clip((y - y0 + wide) / np.maximum(y1 - y0 + 2 * wide, 1e-6), 0.0, 1.0) * max(y1 - y0 - gap_mm, 0.0)
        sides.append((float(np.sign(mesh.vertices[np.r_[inside, margin], 0].mean())), ramp))
    (s0, r0), (s1, r1) = sides
    if s0 == s1:
        raise ValueError(f"teeth {pair} lie on one side of the arch")
    toward_1 = np.clip(0.5 + 0.5 * s1 * x / _BLEND_MM, 0.0, 1.0)  # 1 on tooth pair[1]'s side, 0 on the other
    shift = (1.0 - toward_1) * r0 + toward_1 * r1
    for t in np.unique(lab[(lab > 0) & ~np.isin(lab, pair)]):  # every other crown moves as one piece
        verts = np.unique(mesh.faces[lab == t])
        shift[verts] = np.median(shift[verts])
    for t in pair:
        mesh, lab = remove_crown(mesh, lab, t)
    v = mesh.vertices.copy()
    v[:, 1] -= shift
    return Mesh(v, mesh.faces), lab
