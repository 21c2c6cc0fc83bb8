"""The input check every scan passes before the first stage: reject what cannot be a jaw scan,
repair what can, and map the labels found on the repaired mesh back onto every input face.

Structural problems (NaN/inf coordinates, face indices out of range, no faces, non-triangles)
are caught earlier, by :mod:`toothseg.io`. Here (documented in docs/USAGE.md, "Bad input"):

* errors (:class:`~toothseg.errors.InputError`): fewer than :data:`MIN_FACES` usable faces, zero
  total area, a largest extent below :data:`METRES_BELOW` (metres: the user scales by 1000, so that
  the canonical frame stays a rigid transform of the input) or outside :data:`EXTENT_MM`; two jaws
  in one file (:func:`holds_two_jaws`: a bite scan);
* repairs: zero-area faces and duplicate faces (same three vertices, either winding) are left out
  of the mesh the stages see — a duplicate takes the label of its first copy, a zero-area face the
  label of the nearest kept face; vertices without faces are left out. Faces wound against their
  neighbours are flipped to match them, and a scan whose normals point inward
  (:func:`outward_score` < 0) has every face flipped: the stages see the same faces in the same
  order, so labels need no mapping (the output keeps the input's faces as they were).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .errors import InputError
from .mesh import Mesh

__all__ = [
    "MIN_FACES", "METRES_BELOW", "EXTENT_MM", "TWO_JAWS_MIN_SHARE", "TWO_JAWS_MIN_COS", "CheckedScan", "check_scan",
    "outward_score", "holds_two_jaws",
]

MIN_FACES = 1000
"""Fewest usable faces of a jaw scan (the scans of the paper have 100k or more)."""
METRES_BELOW = 1.0
"""A scan whose largest extent is below this is in metres (a jaw spans 40–100 mm)."""
EXTENT_MM = (10.0, 400.0)
"""Largest extent, in millimetres, that a jaw scan can have: from a segment of two lower incisors (about 11 mm
with its gingiva) to a cast with its base; a whole jaw in centimetres (5–9 units) stays below it."""
TWO_JAWS_MIN_SHARE = 0.2
"""Two jaws: the second-largest connected piece holds at least this share of the area ..."""
TWO_JAWS_MIN_COS = 0.5
"""... and each piece's occlusal direction is within 60° of the line to the other, toward it (facing)."""


@dataclass(frozen=True)
class CheckedScan:
    """The mesh the stages see and how its faces map back to the input's.

    ``source`` (F_input,) is the index of the checked face whose label each input face takes;
    ``repairs`` lists what was done, one phrase each (empty when the input was used as is).
    """

    mesh: Mesh
    source: np.ndarray
    repairs: tuple[str, ...]

    def to_input(self, values: np.ndarray) -> np.ndarray:
        """Per-face values on the checked mesh (first axis) → per input face, in input order."""
        return np.asarray(values)[self.source]


def check_scan(mesh: Mesh) -> CheckedScan:
    """Check ``mesh`` as a jaw scan; raise :class:`InputError` (one line) or return it repaired."""
    f = mesh.faces
    if not np.isfinite(mesh.vertices).all():
        raise InputError("vertices with NaN or infinite coordinates")
    if mesh.n_faces < MIN_FACES:
        raise InputError(f"only {mesh.n_faces} faces; a jaw scan has at least {MIN_FACES}")
    if not mesh.area > 0:
        raise InputError("every face has zero area")
    s = np.sort(f, axis=1)
    degenerate = (s[:, 0] == s[:, 1]) | (s[:, 1] == s[:, 2]) | (mesh.face_areas <= 1e-12 * mesh.area / len(f))
    _, first, inv = np.unique(s, axis=0, return_index=True, return_inverse=True)
    copy_of = first[inv.reshape(-1)]  # each face's first face with the same three vertices
    keep = ~degenerate & (copy_of == np.arange(len(f)))
    if keep.sum() < MIN_FACES:
        raise InputError(f"only {int(keep.sum())} faces with non-zero area; a jaw scan has at least {MIN_FACES}")
    repairs = []
    n_zero, n_dup = int(degenerate.sum()), int((~degenerate & ~keep).sum())
    if n_zero:
        repairs.append(f"{n_zero} zero-area faces labelled like their nearest neighbour")
    if n_dup:
        repairs.append(f"{n_dup} duplicate faces labelled like their first copy")
    if np.bincount(f.reshape(-1), minlength=mesh.n_vertices).min() == 0:
        repairs.append(f"{mesh.n_vertices - len(np.unique(f))} vertices without faces ignored")
    clean, kept = mesh.submesh(keep) if repairs else (mesh, np.arange(len(f)))
    extent = float(np.ptp(clean.vertices, axis=0).max())
    if extent < METRES_BELOW:
        raise InputError(f"spans only {extent:.3g} units: looks like metres; scale it by 1000 to millimetres")
    lo, hi = EXTENT_MM
    if not lo <= extent <= hi:
        raise InputError(f"spans {extent:.3g} mm; a jaw scan in millimetres spans {lo:g}-{hi:g} mm")
    if holds_two_jaws(clean):
        raise InputError("holds two jaws (a bite scan?): save each jaw in its own file")
    clean, winding = _wound_outward(clean)
    repairs += winding
    rank = np.full(len(f), -1, dtype=np.int64)
    rank[kept] = np.arange(len(kept))
    source = rank[copy_of]
    lost = np.flatnonzero(degenerate)
    if len(lost):
        source[lost] = cKDTree(mesh.face_centroids[kept]).query(mesh.face_centroids[lost])[1]
    return CheckedScan(clean, source, tuple(repairs))


def _against_neighbours(mesh: Mesh) -> np.ndarray:
    """(F,) faces to flip so that the two faces of every manifold edge run along it in opposite
    directions: per patch (faces joined across manifold edges) the winding with more area is kept;
    a non-orientable patch is left as it is."""
    n = mesh.n_faces
    edge = mesh.face_edges.reshape(-1)  # row 3f + k: edge k of face f, from its corner k to corner k + 1
    order = np.argsort(edge, kind="stable")
    run = np.flatnonzero((edge[order[:-1]] == edge[order[1:]]) & (mesh.edge_face_count[edge[order[:-1]]] == 2))
    h1, h2 = order[run], order[run + 1]
    start = mesh.faces.reshape(-1)  # the corner each face edge starts at
    alike = start[h1] == start[h2]  # both start at the same vertex: wound against each other
    if not alike.any():
        return np.zeros(n, dtype=bool)
    # the double cover: node f is face f as wound, node f + n face f flipped; a manifold edge joins
    # the two windings of its faces that agree
    a, b = h1 // 3, h2 // 3
    rows = np.concatenate([a, a + n])
    cols = np.concatenate([np.where(alike, b + n, b), np.where(alike, b, b + n)])
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * n, 2 * n))
    n_sheets, sheet = connected_components(graph, directed=False)
    own, other = sheet[:n], sheet[n:]
    area = np.bincount(own, weights=mesh.face_areas, minlength=n_sheets)
    return (own != other) & ((area[own] < area[other]) | ((area[own] == area[other]) & (own > other)))


def _means(ids: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) the mean of ``rows`` per id in ``range(n)`` (NaN for an id without rows)."""
    sums = np.stack([np.bincount(ids, weights=w, minlength=n) for w in rows.T], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return sums / np.bincount(ids, minlength=n)[:, None]


def _cone_volumes(mesh: Mesh, border: np.ndarray, piece: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per piece (``piece``: (V,) ids, faces by their first vertex), the signed and the unsigned
    volume (×6) of the cones from the centroid of the piece's open ``border`` ((B, 2) vertex pairs;
    a closed piece: of its vertices) over its faces."""
    n = int(piece.max()) + 1
    apex = _means(piece, mesh.vertices, n)
    ends = piece[border[:, 0]]
    open_ = np.bincount(ends, minlength=n) > 0
    apex[open_] = _means(ends, mesh.vertices[border].mean(axis=1), n)[open_]
    face_piece = piece[mesh.faces[:, 0]]
    t = mesh.triangles - apex[face_piece][:, None]
    det = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2]))
    return np.bincount(face_piece, weights=det, minlength=n), np.bincount(face_piece, weights=np.abs(det), minlength=n)


def outward_score(mesh: Mesh, border: np.ndarray | None = None) -> float:
    """In [-1, 1], positive when the normals point outward: the signed volume enclosed by the
    surface and the cone from the centroid of its open ``border`` (its (B, 2) vertex pairs; default:
    found; a closed surface: from its vertices' centroid) over the unsigned one. An arch scan is a
    shell open at the gingiva: outward normals enclose the jaw (positive volume), inward ones the
    outside. Winding-only: no frame, no orientation needed; exactly negated by reversing every face."""
    if border is None:
        border = mesh.border_edges
    signed, unsigned = _cone_volumes(mesh, border, np.zeros(mesh.n_vertices, dtype=np.int64))
    return float(signed[0] / max(unsigned[0], 1e-300))


def _wound_outward(mesh: Mesh) -> tuple[Mesh, tuple[str, ...]]:
    """The mesh with its faces wound consistently and outward (same faces, same order) and the notes."""
    notes = []
    border = mesh.border_edges  # flips leave the border where it is
    flip = _against_neighbours(mesh)
    if flip.any():
        mesh = Mesh(mesh.vertices, np.where(flip[:, None], mesh.faces[:, ::-1], mesh.faces))
        notes.append(f"winding made consistent: {int(flip.sum())} of {mesh.n_faces} faces flipped to match "
                     "their neighbours")
    if outward_score(mesh, border) < 0:
        mesh = Mesh(mesh.vertices, mesh.faces[:, ::-1])
        notes.append("face winding reversed (normals pointing inward): every face flipped for the stages")
    return mesh, tuple(notes)


def holds_two_jaws(mesh: Mesh) -> bool:
    """True for two jaws in one file (a bite scan): two connected pieces (faces joined through shared
    vertices), the smaller with at least :data:`TWO_JAWS_MIN_SHARE` of the area, whose occlusal
    directions (each piece's vector area, turned outward by its own :func:`outward_score`: winding
    does not matter) point at each other within acos(:data:`TWO_JAWS_MIN_COS`) of the line between
    their centroids. Two halves of one arch lie side by side, and the vector area of a cut-open
    half points away from its cut: neither is refused. Closed pieces (casts) have no vector area
    and are not recognised."""
    n_v, f = mesh.n_vertices, mesh.faces
    graph = sp.csr_matrix((np.ones(2 * len(f)), (f[:, [0, 1]].reshape(-1), f[:, [1, 2]].reshape(-1))),
                          shape=(n_v, n_v))  # two edges per face join its three corners
    piece = connected_components(graph, directed=False)[1]
    member = sp.csr_matrix((mesh.face_areas, (piece[f[:, 0]], np.arange(len(f)))))  # (pieces, F) of face areas
    area = member.sum(axis=1).A1
    big = np.argsort(area)[::-1][:2]
    if len(big) < 2 or area[big[1]] < TWO_JAWS_MIN_SHARE * mesh.area:
        return False
    outward = np.sign(_cone_volumes(mesh, mesh.border_edges, piece)[0][big])
    occlusal = (member[big] @ mesh.face_normals) * outward[:, None]
    line = (member[big] @ mesh.face_centroids) / area[big, None]
    line = line[1] - line[0]
    cos = occlusal @ line / np.maximum(np.linalg.norm(occlusal, axis=1) * np.linalg.norm(line), 1e-300)
    return bool(cos[0] >= TWO_JAWS_MIN_COS and -cos[1] >= TWO_JAWS_MIN_COS)
