"""Boundary-aware simplification (Section 4.1) and back-projection of labels (Section 4.5).

Simplification is pymeshlab's quadric edge collapse [71] with the collapse cost multiplied by a
weight per region (0 gingiva / 1 teeth / 2 boundary band, from :mod:`toothseg.regions`): the
paper's 1, 20 and 500. pymeshlab takes the weight as per-vertex quality, rescales it to [0, 1]
and multiplies the cost by ``1 + 99·q²``, so raw weights are distorted and nothing above 100 can
be expressed. We pass ``q = sqrt((w − 1) / 99)`` with ``w`` capped at 100, which makes the cost
factor exactly ``w`` (1, 20, 100). Keeping the band out of the collapse instead (decimating only
the selected gingiva and teeth faces) keeps it dense but cannot reach the target: on a 250k-face
arch the band alone holds about 26k faces, more than the 16k default (measured in docs/RESULTS.md,
"Front-end"). A vertex takes the largest weight of its faces. ``mode="uniform"`` is the plain
collapse (the Table 4 ablation).

The target is a face count: ``target_faces`` (default :data:`DEFAULT_TARGET_FACES`, the
resolution of the scans the bundled model is trained on) or ``ratio`` × the input's faces. A mesh
already at or below the target is returned unchanged. A much coarser scan is first brought up to
the working resolution by :func:`upsample` (midpoint subdivision): the networks' features and the
label optimisation's λ (Eq. 8, whose smoothness term grows against the data term as faces get
coarser) are tuned at that resolution, and on a 5k-face arch the teeth/gingiva cut otherwise
removes every tooth.

Large scans: the region cut and the weighted collapse cost time in proportion to
the input's faces (on a 213k-face arch 1.9 s for the regions, 13.4 s for pymeshlab's collapse). A
mesh with more than ``pre_decimate`` × the target's faces is therefore first brought down to that
many by :meth:`Simplifier.pre_decimated`, a plain quadric collapse (fast-simplification, its open
border kept; 0.6 s at 213k), and the caller computes the regions and runs the boundary-aware pass on
that (:class:`toothseg.pipeline.Segmenter`, which also orients the scan on it). Not exact: the
weighted pass then starts from a mesh the plain collapse has already thinned where the surface is
flattest; at 2 × (the default; 4 × until commit bf35a44) the labels' area accuracy on exactly
labelled synthetic 213k and 400k arches is within 0.05 points of no pre-decimation, every tooth found
(docs/RESULTS.md, "Large scans: QEM pre-decimation"). Scans at or below the threshold (32,000 faces:
every shared real scan) are untouched.

Back-projection (4.5) gives every face of one mesh the values of its nearest faces on another,
by face centroids (scipy cKDTree): labels by (distance-weighted) vote, probabilities by a
distance-weighted mean. The two meshes must be in the same coordinates.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .mesh import Mesh

__all__ = [
    "DEFAULT_TARGET_FACES", "DEFAULT_PRE_DECIMATE", "REGION_WEIGHTS", "Simplifier", "simplify", "qem_decimate",
    "subdivide", "upsample", "backproject", "nearest_faces", "neighbours", "spread", "carry",
    "quality_from_weights",
]

DEFAULT_TARGET_FACES = 16_000
"""Faces after simplification: the shared training scans have 10k–16k faces (Fig. 10's
accuracy-vs-ratio experiment is where a better default would come from)."""

DEFAULT_PRE_DECIMATE = 2.0
"""Meshes above this many × the target's faces are pre-decimated to it (chosen by measurement:
docs/RESULTS.md, "Large scans: QEM pre-decimation")."""

REGION_WEIGHTS = (1.0, 20.0, 500.0)
"""Collapse-cost weights of gingiva, teeth and boundary band (Section 4.1)."""

_MAX_WEIGHT = 100.0  # 1 + 99·q² at q = 1: the most pymeshlab's quality weighting can express


def quality_from_weights(weights: np.ndarray) -> np.ndarray:
    """Per-vertex quality ``q`` for which pymeshlab's factor ``1 + 99·q²`` equals the weight
    (weights clipped to [1, 100]; 100 maps to q = 1, so the [0, 1] rescaling leaves q as is
    whenever some vertex has the top weight)."""
    w = np.clip(np.asarray(weights, dtype=np.float64), 1.0, _MAX_WEIGHT)
    return np.sqrt((w - 1.0) / (_MAX_WEIGHT - 1.0))


class Simplifier:
    """Quadric edge collapse, boundary-aware or uniform.

    Parameters
    ----------
    mode : ``"boundary"`` (region-weighted, Section 4.1) or ``"uniform"``.
    target_faces : faces to keep; ``None`` with ``ratio`` None means :data:`DEFAULT_TARGET_FACES`.
    ratio : alternatively, the share of the input's faces to keep (the paper's 0.2).
    weights : collapse-cost weights of region codes 0, 1, 2 (capped at 100, see module docstring).
    preserve_border : keep the scan's open border in place.
    pre_decimate : a mesh with more than this many × the target's faces is brought down to that
        many by a plain quadric collapse before the regions and the weighted pass
        (:meth:`pre_decimated`: much faster on large scans, not exact); ``None`` turns it off.
    """

    def __init__(
        self,
        mode: str = "boundary",
        target_faces: int | None = None,
        ratio: float | None = None,
        weights: tuple[float, float, float] = REGION_WEIGHTS,
        preserve_border: bool = True,
        pre_decimate: float | None = DEFAULT_PRE_DECIMATE,
    ) -> None:
        if mode not in ("boundary", "uniform"):
            raise ValueError(f"mode must be 'boundary' or 'uniform', not {mode!r}")
        if target_faces is not None and ratio is not None:
            raise ValueError("give target_faces or ratio, not both")
        if ratio is not None and not 0.0 < ratio <= 1.0:
            raise ValueError("ratio must be in (0, 1]")
        if pre_decimate is not None and not pre_decimate > 1.0:
            raise ValueError("pre_decimate must be above 1 (or None)")
        self.mode = mode
        self.target_faces = target_faces
        self.ratio = ratio
        self.weights = weights
        self.preserve_border = preserve_border
        self.pre_decimate = pre_decimate

    def target(self, n_faces: int) -> int:
        """The face count a mesh of ``n_faces`` faces is simplified to."""
        if self.ratio is not None:
            return max(4, int(round(self.ratio * n_faces)))
        return int(self.target_faces if self.target_faces is not None else DEFAULT_TARGET_FACES)

    def pre_decimated(self, mesh: Mesh) -> Mesh:
        """``mesh`` brought down to ``pre_decimate`` × its target's faces by :func:`qem_decimate`
        when it has more than that; otherwise (or with ``pre_decimate`` None) ``mesh`` itself."""
        if self.pre_decimate is None:
            return mesh
        n = int(round(self.pre_decimate * self.target(mesh.n_faces)))
        return qem_decimate(mesh, n, self.preserve_border) if mesh.n_faces > n else mesh

    def network_mesh(self, mesh: Mesh) -> Mesh:
        """The mesh the networks see of a canonical-frame ``mesh``: a coarse one :func:`upsample`-d to
        half the target first, then one above the target simplified to it (in boundary mode with the
        regions of :func:`toothseg.regions.rough_regions`). Inference and training both come here."""
        work = upsample(mesh, self.target(mesh.n_faces) // 2)
        if work.n_faces <= self.target(work.n_faces):
            return work
        if self.mode != "boundary":
            return self.simplify(work)
        from .regions import rough_regions

        return self.simplify(work, rough_regions(work).codes)

    def vertex_weights(self, mesh: Mesh, codes: np.ndarray) -> np.ndarray:
        """(V,) collapse weight of each vertex: the largest of its faces' region weights."""
        w = np.asarray(self.weights, dtype=np.float64)[np.asarray(codes, dtype=np.int64)]
        vw = np.ones(mesh.n_vertices)
        np.maximum.at(vw, mesh.faces.ravel(), np.repeat(w, 3))
        return vw

    def simplify(self, mesh: Mesh, codes: np.ndarray | None = None) -> Mesh:
        """The simplified mesh; ``codes`` (per-face regions 0/1/2) are needed in boundary mode."""
        target = self.target(mesh.n_faces)
        if mesh.n_faces <= target:
            return mesh
        import pymeshlab

        weighted = self.mode == "boundary"
        if weighted:
            if codes is None or len(codes) != mesh.n_faces:
                raise ValueError("boundary-aware simplification needs one region code per face")
            q = quality_from_weights(self.vertex_weights(mesh, codes))
            weighted = bool(np.ptp(q) > 0)
            pm = pymeshlab.Mesh(vertex_matrix=mesh.vertices, face_matrix=mesh.faces, v_scalar_array=q)
        else:
            pm = pymeshlab.Mesh(vertex_matrix=mesh.vertices, face_matrix=mesh.faces)
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pm)
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=target,
            qualityweight=weighted,
            preserveboundary=self.preserve_border,
            preservetopology=True,
            preservenormal=True,
            optimalplacement=True,
            planarquadric=True,  # without it flat patches can collapse into folded faces of 100s of mm²
            autoclean=True,
        )
        out = ms.current_mesh()
        return Mesh(out.vertex_matrix(), out.face_matrix())


def qem_decimate(mesh: Mesh, n_faces: int, preserve_border: bool = True) -> Mesh:
    """``mesh`` decimated to about ``n_faces`` faces by plain (unweighted) quadric edge collapse
    (fast-simplification's, deterministic), its open border kept in place with ``preserve_border``;
    unreferenced vertices are dropped."""
    import fast_simplification

    # the bindings take writeable arrays only (a Mesh's are read-only): copies
    v, f = fast_simplification.simplify(np.array(mesh.vertices, dtype=np.float64),
                                        np.array(mesh.faces, dtype=np.int64),
                                        target_count=int(n_faces), preserve_border=preserve_border)
    return Mesh(v, f)


def subdivide(mesh: Mesh, times: int = 1, face_values: np.ndarray | None = None) -> tuple[Mesh, np.ndarray | None]:
    """``mesh`` midpoint-subdivided ``times`` times (every face into 4, trimesh; the 4 children of
    face ``p`` are faces ``4p … 4p + 3``), and ``face_values`` (labels, or None) carried to the
    children. ``times = 0`` returns the mesh itself."""
    v, f, vals = mesh.vertices, mesh.faces, face_values
    for _ in range(times):
        from trimesh.remesh import subdivide as midpoint  # here: a scan at the working resolution never imports trimesh

        v, f = midpoint(v, f)
        vals = None if vals is None else np.repeat(vals, 4, axis=0)
    return (mesh if times == 0 else Mesh(v, f)), vals


def upsample(mesh: Mesh, min_faces: int) -> Mesh:
    """``mesh`` :func:`subdivide`-d until it has at least ``min_faces`` faces; the surface and its
    face order within each parent face are kept, so labels return to the input by
    :func:`backproject`. A mesh already that fine is returned as is."""
    times = 0
    while mesh.n_faces * 4**times < min_faces:
        times += 1
    return subdivide(mesh, times)[0]


def simplify(mesh: Mesh, codes: np.ndarray | None = None, **params) -> Mesh:
    """:class:`Simplifier` with defaults (or ``params``)."""
    return Simplifier(**params).simplify(mesh, codes)


def nearest_faces(simplified_mesh: Mesh, original_mesh: Mesh) -> np.ndarray:
    """(F,) the face of ``simplified_mesh`` nearest (by centroid) to each face of ``original_mesh``:
    ``values[nearest_faces(s, o)]`` is ``backproject(s, o, values)`` for any number of value arrays."""
    return neighbours(simplified_mesh.face_centroids, original_mesh.face_centroids)[0][:, 0]


def backproject(simplified_mesh: Mesh, original_mesh: Mesh, face_values: np.ndarray, k: int = 1) -> np.ndarray:
    """Values of ``simplified_mesh``'s faces carried to every face of ``original_mesh`` (4.5):
    :func:`carry` from face centroids to face centroids. Works in either direction (e.g. to carry
    ground truth onto a simplified mesh)."""
    if len(face_values) != simplified_mesh.n_faces:
        raise ValueError("one value per face of the simplified mesh is needed")
    return carry(simplified_mesh.face_centroids, original_mesh.face_centroids, face_values, k)


def neighbours(points: np.ndarray, to: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(idx, w)``, each (N, k'): the ``k' = min(k, P)`` points of ``points`` (P, 3) nearest each of
    ``to`` (N, 3) and their inverse-distance weights (rows summing to 1; with k' = 1 all ones)."""
    k = max(1, min(int(k), len(points)))
    dist, idx = cKDTree(points).query(to, k=k, workers=-1)
    dist, idx = dist.reshape(len(to), k), idx.reshape(len(to), k)
    w = 1.0 / np.maximum(dist, 1e-9)
    return idx, w / w.sum(axis=1, keepdims=True)


def spread(values: np.ndarray, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Values at the points of :func:`neighbours` ``(idx, w)`` carried to the points it was asked
    for: integer values (labels) by their weighted vote, float values (class probabilities) by
    their weighted mean; with one neighbour both are its value."""
    vals = np.asarray(values)
    if idx.shape[1] == 1:
        return vals[idx[:, 0]]
    if np.issubdtype(vals.dtype, np.integer) or vals.dtype == bool:
        if vals.ndim != 1:
            raise ValueError("integer values must be one label per face")
        classes, inv = np.unique(vals, return_inverse=True)
        n, c = idx.shape[0], len(classes)
        cell = np.repeat(np.arange(n) * c, idx.shape[1]) + inv[idx].ravel()
        score = np.bincount(cell, weights=w.ravel(), minlength=n * c).reshape(n, c)
        return classes[score.argmax(axis=1)]
    return np.einsum("nk,nk...->n...", w, vals[idx])


def carry(points: np.ndarray, to: np.ndarray, values: np.ndarray, k: int = 1) -> np.ndarray:
    """Values at ``points`` (P, 3) carried to the points ``to`` (N, 3) by their ``k`` nearest
    neighbours (:func:`neighbours`, :func:`spread`): labels by inverse-distance-weighted vote,
    probabilities by the weighted mean; with ``k=1`` both are the nearest point's value."""
    if len(values) != len(points):
        raise ValueError("one value per point is needed")
    return spread(values, *neighbours(points, to, k))
