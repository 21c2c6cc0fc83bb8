"""Rough teeth/gingiva regions that steer the simplification (Section 4.1, Eq. 1–4).

On a mesh in the canonical frame (``z`` occlusal), each face gets a teeth probability from three
cues (Eq. 2–3): height, geodesic closeness to the nearest sharp point and distance from the mesh
centre in XY. A binary graph cut (Eq. 1, PyMaxflow) with the angular-distance pairwise term of
Eq. 4 splits teeth from gingiva, and 5 BFS rings of faces around the cut form the boundary band.

Sharp points (the paper's "local shape extremities" [3]) are taken as local height maxima: a
vertex in the upper half of the height range that is the highest vertex within ``sharp_radius``
millimetres (measured in edge rings of the median edge length) — the cusp tips and incisal
edges. Geodesic distances to them are shortest paths over the mesh edges (scipy Dijkstra).

Two deviations from the paper, both measured on the 202 shared scans (docs/RESULTS.md,
"Front-end"): with the paper's λ = 100 and Eq. 3 as written the cut is degenerate (one label
everywhere on most scans: 43 % agreement with the ground truth), so the defaults are λ = 3 at
16k faces (scaled by √F, see ``lam``) and Eq. 3's E1(l=0) remapped so that 0.75, not 0.5, is
the point of indifference (intraoral scans have no base, so the crowns start higher up the
height range than on the paper's casts). The paper's values are one argument away.

Region codes: 0 gingiva, 1 teeth, 2 boundary band.
"""

from __future__ import annotations

from dataclasses import dataclass

import maxflow
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from .mesh import Mesh

__all__ = ["GINGIVA", "TEETH", "BOUNDARY", "RoughRegions", "Regions", "sharp_points", "rough_regions"]

GINGIVA, TEETH, BOUNDARY = 0, 1, 2


def _vertex_graph(mesh: Mesh, weights: np.ndarray | None = None) -> sp.csr_matrix:
    """(V, V) symmetric sparse graph over the mesh edges (weights default to 1)."""
    e = mesh.edges_unique
    w = np.ones(len(e)) if weights is None else weights
    n = mesh.n_vertices
    return sp.csr_matrix(
        (np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]]))),
        shape=(n, n),
    )


def _ring_max(graph: sp.csr_matrix, values: np.ndarray, rings: int) -> np.ndarray:
    """Maximum of ``values`` over each vertex's ``rings``-ring neighbourhood (vectorised)."""
    m = values.copy()
    ptr, idx = graph.indptr, graph.indices
    has = np.diff(ptr) > 0
    for _ in range(rings):
        nb = np.full(len(m), -np.inf)
        nb[has] = np.maximum.reduceat(m[idx], ptr[:-1][has])
        m = np.maximum(m, nb)
    return m


def sharp_points(mesh: Mesh, radius: float = 2.0, min_height: float = 0.5) -> np.ndarray:
    """Indices of the sharp vertices: local height maxima within ``radius`` mm, above ``min_height``
    of the height range (``z`` of the canonical frame)."""
    z = mesh.vertices[:, 2]
    rings = max(1, int(np.ceil(radius / max(float(np.median(mesh.edge_lengths)), 1e-9))))
    peak = _ring_max(_vertex_graph(mesh), z, rings)
    high = z >= z.min() + min_height * (z.max() - z.min())
    return np.flatnonzero((z >= peak) & high)


@dataclass(frozen=True)
class Regions:
    """Per-face result: ``codes`` (0 gingiva / 1 teeth / 2 boundary), the binary ``teeth`` cut,
    the teeth ``probability`` ``E1(l=0)`` (Eq. 3) and the ``sharp`` vertex indices."""

    codes: np.ndarray
    teeth: np.ndarray
    probability: np.ndarray
    sharp: np.ndarray


class RoughRegions:
    """Eq. 1–4 and the BFS band.

    Parameters
    ----------
    alpha : weights of height, geodesic and XY-distance cues (Eq. 2), summing to 1.
    lam : λ of Eq. 1, the weight of the pairwise term, for a mesh of ``reference_faces`` faces.
        The unary sum grows with the face count F and a cut's length with √F, so the λ applied
        is ``lam · sqrt(F / reference_faces)``: the same balance at every resolution.
    eta_convex, eta_concave : η of the angular distance for convex and concave edges (Eq. 4).
    band_rings : BFS iterations around the cut that form the boundary band.
    threshold : the value of Eq. 3's E1(l=0) at which both labels cost the same; the paper's
        formula puts it at 0.5, other values remap E1(l=0) piecewise linearly so that
        ``threshold`` goes to 0.5 (see docs/RESULTS.md "Front-end" for why and by how much).
    sharp_radius, sharp_min_height : see :func:`sharp_points`.
    """

    def __init__(
        self,
        alpha: tuple[float, float, float] = (0.4, 0.5, 0.1),
        lam: float = 3.0,
        reference_faces: int = 16_000,
        eta_convex: float = 0.05,
        eta_concave: float = 1.0,
        band_rings: int = 5,
        threshold: float = 0.75,
        sharp_radius: float = 2.0,
        sharp_min_height: float = 0.5,
    ) -> None:
        if not np.isclose(sum(alpha), 1.0):
            raise ValueError("alpha must sum to 1 (Eq. 2)")
        self.alpha = alpha
        self.lam = lam
        self.reference_faces = reference_faces
        self.eta_convex = eta_convex
        self.eta_concave = eta_concave
        self.band_rings = band_rings
        self.threshold = threshold
        self.sharp_radius = sharp_radius
        self.sharp_min_height = sharp_min_height

    def gingiva_cost(self, mesh: Mesh, sharp: np.ndarray) -> np.ndarray:
        """E1(l=0) per face (Eq. 2–3): high where a face looks like teeth."""
        c = mesh.face_centroids
        lo, hi = c.min(axis=0), c.max(axis=0)
        size = np.maximum(hi - lo, 1e-9)  # L, W, H of the bounding box
        centre = 0.5 * (lo + hi)
        e_height = (c[:, 2] - lo[2]) / size[2]
        if len(sharp):
            g = _vertex_graph(mesh, mesh.edge_lengths)
            dv = dijkstra(g, directed=False, indices=sharp, min_only=True)
            finite = np.isfinite(dv)
            dv[~finite] = dv[finite].max() if finite.any() else 1.0
            gd = dv[mesh.faces].mean(axis=1)
            e_geo = 1.0 - gd / max(gd.max(), 1e-9)
        else:
            e_geo = np.zeros(mesh.n_faces)
        e_xy = np.sqrt(((c[:, 0] - centre[0]) / (0.5 * size[0])) ** 2 + ((c[:, 1] - centre[1]) / (0.5 * size[1])) ** 2)
        a1, a2, a3 = self.alpha
        p = np.clip(a1 * e_height + a2 * e_geo + a3 * np.minimum(e_xy, 1.0), 0.0, 1.0)
        t = self.threshold
        return np.where(p < t, 0.5 * p / t, 0.5 + 0.5 * (p - t) / (1.0 - t))

    def pairwise(self, mesh: Mesh) -> np.ndarray:
        """E2 for each pair of ``mesh.face_adjacency`` when the labels differ (Eq. 4)."""
        eta = np.where(mesh.face_adjacency_convex, self.eta_convex, self.eta_concave)
        ad = eta * (1.0 - np.cos(mesh.face_adjacency_angles))
        return 1.0 / (1.0 + ad / max(float(ad.mean()), 1e-12))

    def cut(self, mesh: Mesh, gingiva_cost: np.ndarray) -> np.ndarray:
        """Binary graph cut of Eq. 1: True = teeth."""
        g = maxflow.Graph[float]()
        nodes = g.add_nodes(mesh.n_faces)
        fa = mesh.face_adjacency
        w = self.lam * np.sqrt(mesh.n_faces / self.reference_faces) * self.pairwise(mesh)
        g.add_edges(nodes[fa[:, 0]], nodes[fa[:, 1]], w, w)
        # source side = gingiva (pays the sink capacity E1(l=0)), sink side = teeth (pays E1(l=1))
        g.add_grid_tedges(nodes, 1.0 - gingiva_cost, gingiva_cost)
        g.maxflow()
        return g.get_grid_segments(nodes).astype(bool)

    def band(self, mesh: Mesh, teeth: np.ndarray) -> np.ndarray:
        """Faces within ``band_rings`` BFS rings of the teeth–gingiva cut."""
        fa = mesh.face_adjacency
        cross = fa[teeth[fa[:, 0]] != teeth[fa[:, 1]]]
        near = np.zeros(mesh.n_faces, dtype=bool)
        near[cross.ravel()] = True
        adj = mesh.face_adjacency_matrix
        for _ in range(self.band_rings - 1):
            near |= (adj @ near.astype(np.float64)) > 0
        return near

    def fit_predict(self, mesh: Mesh) -> Regions:
        """Regions of a mesh in the canonical frame."""
        sharp = sharp_points(mesh, self.sharp_radius, self.sharp_min_height)
        p = self.gingiva_cost(mesh, sharp)
        teeth = self.cut(mesh, p)
        codes = np.where(teeth, TEETH, GINGIVA).astype(np.int8)
        codes[self.band(mesh, teeth)] = BOUNDARY
        return Regions(codes=codes, teeth=teeth, probability=p, sharp=sharp)


def rough_regions(mesh: Mesh, **params) -> Regions:
    """:class:`RoughRegions` with defaults (or ``params``) applied to a canonical-frame mesh."""
    return RoughRegions(**params).fit_predict(mesh)
