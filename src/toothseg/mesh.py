"""The triangle mesh every stage takes: vertices, faces and lazily cached derived arrays.

Modelled on trimesh's cache: the arrays are read-only after construction, so every derived
quantity is computed once on first use and kept. Order is never changed: face ``i`` of a
``Mesh`` is face ``i`` of the file it came from.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
import scipy.sparse as sp

__all__ = ["Mesh"]


class Mesh:
    """A triangle mesh.

    Parameters
    ----------
    vertices : (V, 3) float array, millimetres.
    faces : (F, 3) int array of vertex indices.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
        f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("face index out of range")
        v.setflags(write=False)
        f.setflags(write=False)
        self.vertices = v
        self.faces = f

    def __repr__(self) -> str:
        return f"Mesh(vertices={len(self.vertices)}, faces={len(self.faces)})"

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @cached_property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) corner coordinates."""
        return self.vertices[self.faces]

    @cached_property
    def _cross(self) -> np.ndarray:
        t = self.triangles
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(F,) triangle areas in mm²."""
        return 0.5 * np.linalg.norm(self._cross, axis=1)

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(F, 3) unit normals (right-hand rule on the face's vertex order; zero for degenerate faces)."""
        n = self._cross
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)

    @cached_property
    def face_centroids(self) -> np.ndarray:
        """(F, 3) barycentres."""
        return self.triangles.mean(axis=1)

    @cached_property
    def area(self) -> float:
        return float(self.face_areas.sum())

    @cached_property
    def vector_area(self) -> np.ndarray:
        """(3,) sum of area-weighted normals (zero for a closed surface)."""
        return 0.5 * self._cross.sum(axis=0)

    @cached_property
    def _edges_sorted(self) -> np.ndarray:
        """(3F, 2) each face's edges (v0v1, v1v2, v2v0), smaller index first; row 3f+k is edge k of face f."""
        e = self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        return np.sort(e, axis=1)

    @cached_property
    def _edge_inverse(self) -> tuple[np.ndarray, np.ndarray]:
        """Unique edges (lexicographic order) and each face edge's index in them; ``np.unique`` on
        one int64 key per edge, which sorts as the rows do and is much faster than ``axis=0``."""
        e = self._edges_sorted
        _, first, inv = np.unique(e[:, 0] * self.n_vertices + e[:, 1], return_index=True, return_inverse=True)
        return e[first], inv.reshape(-1)

    @cached_property
    def edges_unique(self) -> np.ndarray:
        """(E, 2) undirected edges, each once."""
        return self._edge_inverse[0]

    @cached_property
    def face_edges(self) -> np.ndarray:
        """(F, 3) index into ``edges_unique`` of each face's three edges."""
        return self._edge_inverse[1].reshape(-1, 3)

    @cached_property
    def edge_face_count(self) -> np.ndarray:
        """(E,) number of faces on each unique edge (1 = border, 2 = manifold, >2 = non-manifold)."""
        return np.bincount(self._edge_inverse[1], minlength=len(self.edges_unique))

    @cached_property
    def border_edges(self) -> np.ndarray:
        """(B, 2) the unique edges that only one face has: the open border, holes included."""
        return self.edges_unique[self.edge_face_count == 1]

    @cached_property
    def face_adjacency(self) -> np.ndarray:
        """(A, 2) pairs of faces sharing an edge, ``a < b``; non-manifold edges give every pair."""
        inv = self._edge_inverse[1]
        face = np.arange(len(inv)) // 3
        order = np.argsort(inv, kind="stable")
        inv_s, face_s = inv[order], face[order]
        # all pairs inside each run of equal edge ids (runs are short: 2 on a manifold)
        pairs = []
        counts = np.bincount(inv_s)
        maxc = counts.max() if counts.size else 0
        start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        for i in range(maxc):
            for j in range(i + 1, maxc):
                ok = counts > j
                pairs.append(np.stack([face_s[start[ok] + i], face_s[start[ok] + j]], axis=1))
        if not pairs:
            return np.zeros((0, 2), dtype=np.int64)
        p = np.sort(np.concatenate(pairs), axis=1)
        p = p[p[:, 0] != p[:, 1]]
        return p[np.unique(p[:, 0] * self.n_faces + p[:, 1], return_index=True)[1]]  # rows sorted, each once

    @cached_property
    def face_adjacency_edges(self) -> np.ndarray:
        """(A, 2) the two vertices of the edge shared by each pair in ``face_adjacency``."""
        fa = self.face_adjacency
        fe_a = self.face_edges[fa[:, 0]]
        fe_b = self.face_edges[fa[:, 1]]
        shared = (fe_a[:, :, None] == fe_b[:, None, :]).any(axis=2)
        return self.edges_unique[fe_a[np.arange(len(fa)), shared.argmax(axis=1)]]

    @cached_property
    def edge_lengths(self) -> np.ndarray:
        """(E,) length of each edge of ``edges_unique``."""
        return self._lengths(self.edges_unique)

    @cached_property
    def face_adjacency_edge_lengths(self) -> np.ndarray:
        """(A,) length of the edge shared by each pair in ``face_adjacency``."""
        return self._lengths(self.face_adjacency_edges)

    def _lengths(self, edges: np.ndarray) -> np.ndarray:
        """(N,) lengths of (N, 2) vertex pairs."""
        return np.linalg.norm(self.vertices[edges[:, 0]] - self.vertices[edges[:, 1]], axis=1)

    @cached_property
    def face_adjacency_angles(self) -> np.ndarray:
        """(A,) angle in radians between the normals of each adjacent pair (0 = flat)."""
        n = self.face_normals
        fa = self.face_adjacency
        d = np.einsum("ij,ij->i", n[fa[:, 0]], n[fa[:, 1]])
        return np.arccos(np.clip(d, -1.0, 1.0))

    @cached_property
    def face_adjacency_convex(self) -> np.ndarray:
        """(A,) True where the shared edge is convex (the surface bends away from the normals)."""
        fa = self.face_adjacency
        # vertex of face b not on the shared edge, tested against face a's plane
        fb = self.faces[fa[:, 1]]
        e = self.face_adjacency_edges
        other = np.where((fb != e[:, [0]]) & (fb != e[:, [1]]), fb, -1).max(axis=1)
        d = self.vertices[other] - self.face_centroids[fa[:, 0]]
        return np.einsum("ij,ij->i", d, self.face_normals[fa[:, 0]]) <= 0

    @cached_property
    def face_adjacency_matrix(self) -> sp.csr_matrix:
        """(F, F) symmetric sparse face-face adjacency (1 where two faces share an edge)."""
        fa = self.face_adjacency
        n = self.n_faces
        data = np.ones(2 * len(fa))
        rows = np.concatenate([fa[:, 0], fa[:, 1]])
        cols = np.concatenate([fa[:, 1], fa[:, 0]])
        return sp.csr_matrix((data, (rows, cols)), shape=(n, n))

    @cached_property
    def vertex_face_matrix(self) -> sp.csr_matrix:
        """(V, F) sparse incidence: 1 where vertex v is a corner of face f."""
        f = self.faces
        rows = f.reshape(-1)
        cols = np.repeat(np.arange(len(f)), 3)
        return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(self.n_vertices, len(f)))

    @cached_property
    def face_components(self) -> np.ndarray:
        """(F,) connected-component id of each face (faces joined through shared edges)."""
        from scipy.sparse.csgraph import connected_components

        return connected_components(self.face_adjacency_matrix, directed=False)[1]

    def transformed(self, matrix: np.ndarray) -> "Mesh":
        """A new mesh with vertices moved by the 4×4 homogeneous ``matrix``; faces unchanged."""
        m = np.asarray(matrix, dtype=np.float64)
        return Mesh(self.vertices @ m[:3, :3].T + m[:3, 3], self.faces)

    def submesh(self, face_mask: np.ndarray) -> tuple["Mesh", np.ndarray]:
        """The mesh of the selected faces, unreferenced vertices dropped; also the kept face indices."""
        idx = np.flatnonzero(face_mask)
        f = self.faces[idx]
        used, inv = np.unique(f, return_inverse=True)
        return Mesh(self.vertices[used], inv.reshape(-1, 3)), idx

    def to_trimesh(self):
        """The same mesh as a ``trimesh.Trimesh`` (order kept, nothing merged) for ray casting etc."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False, maintain_order=True)
