"""Canonical frame (Section 4.1) and jaw detection.

Every scan is moved into one frame before any later stage looks at it:

* ``z`` = occlusal: from the gingiva toward the crown tips, for both jaws;
* ``y`` = anterior: toward the incisors;
* ``x`` = ``y × z``: the frame is right-handed (a rotation, never a reflection);
* origin at the arch centre (the middle of the arch's robust bounding box).

Handedness. Anatomically superior × anterior = patient's left, so with ``z`` occlusal and ``y``
anterior the ``+x`` side is the patient's **left on an upper jaw** (occlusal = inferior) and the
patient's **right on a lower jaw** (occlusal = superior). No rigid motion can put quadrant 3 at
``+x`` with ``z`` occlusal and ``y`` anterior: that would be a mirror image. :func:`toothseg.fdi.left_sign`
(re-exported here) gives the sign of ``x`` on the patient's left (+1 upper, −1 lower); on the 202
shared scans, whose left/right was checked against their geometry, it holds for every one.

Two ways to find ``z`` (Section 4.1):

* plaster casts: the largest plane found by a greedy flood fill over face normals is the base;
  its normal, turned toward the bulk of the mesh, is ``z``;
* intraoral scans (no base): the least principal axis of the surface, signed by the vector area
  (the open scan faces the scanner), then refined as the least principal axis of the crown half
  (the upper half of the surface by height), i.e. the normal of the occlusal layer.

``y`` comes from the arch's opening: around the centre of the crown layer the arch covers every
direction but the posterior one, so the widest empty angular sector points backwards; its angle is
refined by fitting a parabola ``y = c0 + c1 x + c2 x²`` (symmetric about its own axis) to the crown
layer over a range of rotations. In-plane PCA is not used for ``x``/``y``: arches are nearly as
deep as wide, and on the shared scans the principal axis was off by up to 50°.

Jaw detection: an upper scan (or cast) covers the palate inside the arch, a lower one leaves the
tongue space open. :class:`JawDetector` measures how much of the area enclosed by the crown layer is
covered by the surface seen from above.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .errors import InputError
from .fdi import Jaw, left_sign
from .mesh import Mesh

__all__ = [
    "Frame", "Orienter", "canonical_frame", "JawDetector", "detect_jaw", "resolve_jaw", "jaw_features",
    "left_sign", "largest_plane",
]


@dataclass(frozen=True)
class Frame:
    """The rigid transform from a scan's own coordinates to the canonical frame.

    ``matrix`` is 4×4 homogeneous, ``p_canonical = matrix @ p_input``; ``mode`` says how ``z`` was
    found (``"cast"``: base plane, ``"intraoral"``: principal axes and vector area); ``round_layer``:
    the crown layer had no opening and was not elongated (``Orienter(accept_round=True)``), so ``y``
    is only the layer's least axis.
    """

    matrix: np.ndarray
    mode: str
    round_layer: bool = False

    @cached_property
    def inverse(self) -> np.ndarray:
        """4×4 transform back to the input's coordinates."""
        inv = np.eye(4)
        r = self.matrix[:3, :3]
        inv[:3, :3] = r.T
        inv[:3, 3] = -r.T @ self.matrix[:3, 3]
        return inv

    @property
    def rotation(self) -> np.ndarray:
        """3×3 rotation; rows are the canonical x, y, z axes in input coordinates."""
        return self.matrix[:3, :3]

    def apply(self, mesh: Mesh) -> Mesh:
        """A new mesh in the canonical frame (the input is not changed)."""
        return mesh.transformed(self.matrix)

    def apply_points(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) input-frame points to the canonical frame."""
        return np.asarray(points, dtype=np.float64) @ self.matrix[:3, :3].T + self.matrix[:3, 3]

    def restore_points(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) canonical points back to the input frame."""
        return np.asarray(points, dtype=np.float64) @ self.inverse[:3, :3].T + self.inverse[:3, 3]


def _weighted_axes(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted mean, eigenvalues (ascending) and eigenvectors (columns) of the covariance."""
    w = weights / weights.sum()
    mu = w @ points
    d = points - mu
    val, vec = np.linalg.eigh((d * w[:, None]).T @ d)
    return mu, val, vec


def _weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    order = np.argsort(values)
    cw = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cw, q * cw[-1])])


def largest_plane(
    mesh: Mesh,
    angle_deg: float = 3.0,
    axis: np.ndarray | None = None,
    max_tilt_deg: float = 90.0,
    n_seeds: int = 64,
    n_fills: int = 12,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """The largest planar region: greedy flood fill over face normals (Section 4.1).

    Of ``n_seeds`` seed faces (drawn with probability ∝ area, seeded), the ``n_fills`` whose normal
    is shared by the most area are grown: the fill spreads over edge-adjacent faces whose normal
    is within ``angle_deg`` of the seed's. The largest region by area wins; a seed already inside a
    found region, or whose normal-sharing area cannot beat the best region, is skipped. With
    ``axis``, only seeds whose normal is within ``max_tilt_deg`` of ``±axis`` are grown (a base
    lies across the model's thinnest direction, not along a side wall).

    Returns the face mask of the region and its unit normal (area-weighted mean, as wound).
    """
    n = mesh.face_normals
    a = mesh.face_areas
    p = a.copy()
    if axis is not None:
        p[np.abs(n @ axis) < np.cos(np.radians(max_tilt_deg))] = 0.0
    if not p.any():
        return np.zeros(mesh.n_faces, dtype=bool), np.asarray(axis, dtype=np.float64)
    rng = np.random.default_rng(seed)
    cand = rng.choice(mesh.n_faces, size=min(n_seeds, int((p > 0).sum())), replace=False, p=p / p.sum())
    cos_t = np.cos(np.radians(angle_deg))
    support = np.array([a[n @ n[s] > cos_t].sum() for s in cand])
    fa = mesh.face_adjacency
    best_mask, best_area = np.zeros(mesh.n_faces, dtype=bool), 0.0
    covered = np.zeros(mesh.n_faces, dtype=bool)
    order = np.argsort(-support)[:n_fills]
    for s, sup in zip(cand[order], support[order]):
        if sup <= best_area:
            break  # no remaining seed can beat the best region
        if covered[s]:
            continue
        ok = n @ n[s] > cos_t
        keep = ok[fa[:, 0]] & ok[fa[:, 1]]
        g = sp.coo_matrix((np.ones(keep.sum()), (fa[keep, 0], fa[keep, 1])), shape=(mesh.n_faces,) * 2)
        comp = connected_components(g, directed=False)[1]
        mask = ok & (comp == comp[s])
        covered |= mask
        area = a[mask].sum()
        if area > best_area:
            best_mask, best_area = mask, area
    normal = (n[best_mask] * a[best_mask, None]).sum(axis=0)
    return best_mask, normal / np.linalg.norm(normal)


class Orienter:
    """Finds the canonical frame of a scan (see the module docstring).

    Parameters
    ----------
    plane_angle_deg : normal tolerance of the base-plane flood fill.
    min_plane_fraction : a plane covering at least this share of the area, with (nearly) all the
        surface on one side of it, makes the scan a cast (closed meshes are casts regardless).
    max_tilt_deg : a base plane's normal lies within this angle of the least principal axis.
    crown_quantile : the faces above this area quantile of height form the crown half (z refinement).
    arch_quantile : the faces above this area quantile of height form the crown layer (x, y, origin).
    n_bins : angular bins for the arch's opening.
    search_deg : the parabola fit searches ± this many degrees around the opening, at 1° steps.
    segment_aspect : a crown layer with no opening around its centre is a straight segment (a
        posterior or anterior part scanned alone) when its in-plane extent is at least this many
        times longer than wide; anything rounder is refused as no dental arch unless ``accept_round``.
    accept_round : a rounder layer without an opening on an open surface (a short round anterior
        crop, or no teeth at all; a closed mesh, i.e. a cast, is still refused) gets a frame too, its
        ``y`` across the layer's least axis, marked ``Frame.round_layer``: the caller tells a crop from
        a dome by the teeth it finds (:class:`toothseg.pipeline.Segmenter`).
    max_axis_area_deg : an intraoral scan's least principal axis more than this far from its vector
        area lies along the surface, not through it (a canine-to-canine strip or a short run of
        incisors is thinner labio-lingually than tall): the vector area starts the refinement
        instead. Whole shared scans lie within 28° of it (docs/RESULTS.md, "Partial arches").
    """

    def __init__(
        self,
        plane_angle_deg: float = 3.0,
        min_plane_fraction: float = 0.15,
        max_tilt_deg: float = 30.0,
        crown_quantile: float = 0.5,
        arch_quantile: float = 0.7,
        n_bins: int = 72,
        search_deg: float = 35.0,
        segment_aspect: float = 2.0,
        accept_round: bool = False,
        max_axis_area_deg: float = 45.0,
    ) -> None:
        self.plane_angle_deg = plane_angle_deg
        self.min_plane_fraction = min_plane_fraction
        self.max_tilt_deg = max_tilt_deg
        self.crown_quantile = crown_quantile
        self.arch_quantile = arch_quantile
        self.n_bins = n_bins
        self.search_deg = search_deg
        self.segment_aspect = segment_aspect
        self.accept_round = accept_round
        self.max_axis_area_deg = max_axis_area_deg

    def frame(self, mesh: Mesh) -> Frame:
        """The canonical :class:`Frame` of ``mesh`` (which is not changed)."""
        if mesh.n_faces < 4 or mesh.area <= 0:
            raise InputError("mesh too small to orient")
        c, a = mesh.face_centroids, mesh.face_areas
        z, mode = self._occlusal_axis(mesh)
        mu = (a @ c) / a.sum()
        h = (c - mu) @ z
        arch = h >= _weighted_quantile(h, a, self.arch_quantile)
        e1, e2 = self._plane_basis(c[arch], a[arch], z)
        uv = np.stack([(c[arch] - mu) @ e1, (c[arch] - mu) @ e2], axis=1)
        ant, round_ = self._anterior(uv, a[arch], self.accept_round and not _is_closed(mesh))
        y = ant[0] * e1 + ant[1] * e2
        x = np.cross(y, z)
        rot = np.stack([x, y, z])
        p = (c[arch] - mu) @ rot.T
        lo = np.array([_weighted_quantile(p[:, k], a[arch], 0.01) for k in range(3)])
        hi = np.array([_weighted_quantile(p[:, k], a[arch], 0.99) for k in range(3)])
        m = np.eye(4)
        m[:3, :3] = rot
        m[:3, 3] = -rot @ mu - 0.5 * (lo + hi)
        return Frame(matrix=m, mode=mode, round_layer=round_)

    def _occlusal_axis(self, mesh: Mesh) -> tuple[np.ndarray, str]:
        c, a = mesh.face_centroids, mesh.face_areas
        va = mesh.vector_area
        mu, _, vec = _weighted_axes(c, a)
        closed = _is_closed(mesh)
        mask, normal = largest_plane(mesh, self.plane_angle_deg, axis=vec[:, 0], max_tilt_deg=self.max_tilt_deg)
        if mask.any() and (closed or a[mask].sum() >= self.min_plane_fraction * mesh.area):
            # cast: the base's normal, turned toward the bulk of the model; a base is the bottom,
            # so (nearly) all the surface lies on one side of it
            above = ((c - c[mask].mean(axis=0)) @ normal) > 0
            share = a[above].sum() / mesh.area
            if closed or min(share, 1.0 - share) < 0.05:
                return (normal if share > 0.5 else -normal), "cast"
        z0 = vec[:, 0] * (1.0 if vec[:, 0] @ va >= 0 else -1.0)
        if abs(vec[:, 0] @ va) < np.cos(np.radians(self.max_axis_area_deg)) * np.linalg.norm(va):
            z0 = va / np.linalg.norm(va)  # the least axis lies along the surface (a strip of incisors), not through it
        border = mesh.border_edges
        if len(border) and (mesh.vertices[border].mean(axis=(0, 1)) - mu) @ z0 > 0:
            z0 = -z0  # inward winding: the open border lies at the gingival end, not the crowns
        z = z0
        for _ in range(3):  # least axis of the crown half = normal of the occlusal layer
            h = (c - mu) @ z
            top = h >= _weighted_quantile(h, a, self.crown_quantile)
            _, _, vec = _weighted_axes(c[top], a[top])
            z = vec[:, 0] * (1.0 if vec[:, 0] @ z0 >= 0 else -1.0)
        return z, "intraoral"

    def _segment_direction(self, d: np.ndarray, w: np.ndarray, accept_round: bool) -> tuple[np.ndarray, bool]:
        """Unit 2-vector across a straight segment (its least in-plane axis, the sign by the skew of
        the crown layer along it): which end of the arch the segment came from is the numbering's
        to find (it scores a partial arch in every in-plane turn). A rounder layer is refused, or
        with ``accept_round`` given the same direction and True."""
        ev, vec = np.linalg.eigh(np.cov(d.T, aweights=w))
        round_ = bool(ev[1] < self.segment_aspect ** 2 * max(ev[0], 1e-12))
        if round_ and not accept_round:
            raise InputError("no dental arch found: the crown layer surrounds its centre in every direction")
        minor = vec[:, 0]
        return (minor if w @ (d @ minor) ** 3 >= 0 else -minor), round_

    @staticmethod
    def _plane_basis(points: np.ndarray, weights: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """An orthonormal in-plane basis tied to the data (so results do not depend on the input pose)."""
        _, _, vec = _weighted_axes(points, weights)
        e1 = vec[:, 2] - (vec[:, 2] @ z) * z
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(z, e1)

    def _anterior(self, uv: np.ndarray, w: np.ndarray, accept_round: bool = False) -> tuple[np.ndarray, bool]:
        """Unit 2-vector toward the incisors: opposite the widest empty sector, refined by a parabola;
        and whether the layer was round without an opening (:meth:`_segment_direction`)."""
        cen = (w @ uv) / w.sum()
        d = uv - cen
        nb = self.n_bins
        b = np.floor((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * nb).astype(np.int64) % nb
        occupied = np.bincount(b, weights=w, minlength=nb) > 0.002 * w.sum()
        if occupied.all():
            return self._segment_direction(d, w, accept_round)
        # widest circular run of empty bins
        start = int(np.argmax(occupied))  # an occupied bin: runs never wrap past it
        ring = np.roll(~occupied, -start)
        edges = np.diff(np.concatenate([[0], ring.astype(np.int8), [0]]))
        s, e = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        k = int(np.argmax(e - s))
        gap_mid = -np.pi + (start + 0.5 * (s[k] + e[k])) * 2 * np.pi / nb
        theta = gap_mid + np.pi  # opposite the gap
        thetas = theta + np.radians(np.arange(-self.search_deg, self.search_deg + 0.5, 1.0))
        sw = np.sqrt(w)
        res = np.empty(len(thetas))
        for i, t in enumerate(thetas):
            yv = np.array([np.cos(t), np.sin(t)])
            xs, ys = d @ np.array([yv[1], -yv[0]]), d @ yv
            A = np.stack([np.ones_like(xs), xs, xs * xs], axis=1) * sw[:, None]
            coef = np.linalg.lstsq(A, ys * sw, rcond=None)[0]
            res[i] = np.sum((A @ coef - ys * sw) ** 2)
        t = thetas[int(np.argmin(res))]
        return np.array([np.cos(t), np.sin(t)]), False


def _is_closed(mesh: Mesh) -> bool:
    """A closed surface (a cast): its vector area nearly cancels; an open scan faces the scanner."""
    return bool(np.linalg.norm(mesh.vector_area) < 0.05 * mesh.area)


def canonical_frame(mesh: Mesh, **params) -> Frame:
    """The canonical :class:`Frame` of ``mesh`` with :class:`Orienter` defaults (or ``params``)."""
    return Orienter(**params).frame(mesh)


def _palate_coverage(mesh: Mesh, crown: np.ndarray) -> float:
    """Share of the crown layer's convex hull (seen along z) that the surface covers."""
    from scipy.spatial import ConvexHull

    c = mesh.face_centroids
    xy = c[crown, :2]
    hull = xy[ConvexHull(xy).vertices]  # counter-clockwise
    cell = max(1.0, 2.0 * float(np.median(mesh.edge_lengths)))
    lo = xy.min(axis=0)
    shape = np.ceil((xy.max(axis=0) - lo) / cell).astype(np.int64) + 1
    pts = np.concatenate([mesh.vertices[:, :2], c[:, :2]])
    ij = np.floor((pts - lo) / cell).astype(np.int64)
    ok = (ij >= 0).all(axis=1) & (ij < shape).all(axis=1)
    occupied = np.zeros(shape, dtype=bool)
    occupied[ij[ok, 0], ij[ok, 1]] = True
    gi, gj = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    centres = lo + (np.stack([gi.ravel(), gj.ravel()], axis=1) + 0.5) * cell
    edge = np.roll(hull, -1, axis=0) - hull
    rel = centres[:, None, :] - hull[None, :, :]
    inside = (edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0] > 0).all(axis=1)
    return float(occupied.ravel()[inside].mean()) if inside.any() else 0.0


def jaw_features(mesh: Mesh) -> np.ndarray:
    """The four jaw cues of a mesh in the canonical frame (see :class:`JawDetector`).

    ``[coverage, wilson, lingual, incisor]``:

    * coverage: share of the area enclosed by the crown layer that the surface covers seen from
      above (upper: the palate; lower: the tongue space is open);
    * wilson: in 2 mm slices across the posterior half of the arch, how far (mm) the cusp tips
      (top 0.7 mm) sit outward of the crown top (top 4 mm); the lower molars' buccal cusps are the
      high ones, the upper's palatal ones (curve of Wilson);
    * lingual: how far (mm) the surface runs back from the incisors, 2–9 mm below their edges,
      within 4 mm of the midline (the gentle anterior palate against the steep lower lingual wall);
      capped at 25;
    * incisor: incisal height (mm) above the median cusp height of the posterior slices (the lower
      arch's curve of Spee lifts its incisors).
    """
    c, a = mesh.face_centroids, mesh.face_areas
    h = c[:, 2]
    band = h >= _weighted_quantile(h, a, 0.6)
    crown = h >= _weighted_quantile(h, a, 0.7)
    ylo = _weighted_quantile(c[band, 1], a[band], 0.01)
    yhi = _weighted_quantile(c[band, 1], a[band], 0.99)
    # posterior slices: 2 mm along y, split by side
    n_sl = max(1, int(0.5 * (yhi - ylo) // 2.0))
    sl = np.floor((c[:, 1] - ylo) / 2.0).astype(np.int64)
    sel = band & (sl >= 0) & (sl < n_sl)
    g = np.where(sel, 2 * sl + (c[:, 0] > 0), -1)
    idx = np.flatnonzero(sel)
    hm = np.full(2 * n_sl, -np.inf)
    np.maximum.at(hm, g[idx], h[idx])
    counts = np.bincount(g[idx], minlength=2 * n_sl)
    top_of = hm[g[idx]]
    ax, w = np.abs(c[idx, 0]), a[idx]

    def _mean_abs_x(mask: np.ndarray) -> np.ndarray:
        s = np.bincount(g[idx][mask], weights=(ax * w)[mask], minlength=2 * n_sl)
        return s / np.maximum(np.bincount(g[idx][mask], weights=w[mask], minlength=2 * n_sl), 1e-12)

    good = counts >= 10
    offsets = (_mean_abs_x(h[idx] > top_of - 0.7) - _mean_abs_x(h[idx] > top_of - 4.0))[good]
    wilson = float(np.median(offsets)) if offsets.size else 0.0
    posterior_top = float(np.median(hm[good])) if good.any() else float(h.max())
    mid = np.abs(c[:, 0]) < 4.0
    front = mid & (c[:, 1] > yhi - 6.0)
    z_inc = float(h[front].max()) if front.any() else float(h.max())
    behind = mid & (h < z_inc - 2.0) & (h > z_inc - 9.0) & (c[:, 1] < yhi)
    lingual = min(25.0, yhi - _weighted_quantile(c[behind, 1], a[behind], 0.05)) if behind.sum() > 5 else 0.0
    return np.array([_palate_coverage(mesh, crown), wilson, lingual, z_inc - posterior_top])


class JawDetector:
    """Upper or lower from geometry: logistic regression on :func:`jaw_features`.

    The four cues are anatomical (palate coverage, curve of Wilson, anterior palate, curve of
    Spee); their standardisation and weights are model parameters. The defaults were fitted on the
    train split (130 of the 202 shared scans; val and test held out) by
    ``benchmarks/frontend_accuracy.py --fit-jaw``; the train, val, test and leave-one-patient-out
    accuracies are in docs/RESULTS.md, "Front-end".

    Parameters
    ----------
    mean, scale : (4,) standardisation of the features.
    weights : (4,) logistic weights on the standardised features; ``bias`` the intercept.
    l2 : ridge penalty used by :meth:`fit`.
    """

    def __init__(
        self,
        mean: tuple[float, ...] = (0.7440, 0.0979, 11.6030, 0.7725),
        scale: tuple[float, ...] = (0.1845, 1.2242, 4.0637, 1.1928),
        weights: tuple[float, ...] = (1.7326, -1.8342, 1.2660, -0.7155),
        bias: float = 0.3800,
        l2: float = 1.0,
    ) -> None:
        self.mean = np.asarray(mean, dtype=np.float64)
        self.scale = np.asarray(scale, dtype=np.float64)
        self.weights = np.asarray(weights, dtype=np.float64)
        self.bias = float(bias)
        self.l2 = l2

    def fit(self, features: np.ndarray, jaws: list[Jaw] | np.ndarray) -> "JawDetector":
        """Learn the standardisation and weights from (N, 4) features and their jaws (Newton steps)."""
        f = np.asarray(features, dtype=np.float64)
        t = (np.asarray(jaws) == "upper").astype(np.float64)
        self.mean, self.scale = f.mean(axis=0), f.std(axis=0) + 1e-12
        x = np.c_[(f - self.mean) / self.scale, np.ones(len(f))]
        w = np.zeros(x.shape[1])
        ridge = self.l2 * np.diag(np.r_[np.ones(x.shape[1] - 1), 0.0])
        for _ in range(50):
            p = 1.0 / (1.0 + np.exp(-x @ w))
            step = np.linalg.solve((x * (p * (1 - p))[:, None]).T @ x + ridge, x.T @ (p - t) + ridge @ w)
            w -= step
            if np.abs(step).max() < 1e-10:
                break
        self.weights, self.bias = w[:-1], float(w[-1])
        return self

    def decision(self, features: np.ndarray) -> np.ndarray:
        """Logit of P(upper) for (N, 4) or (4,) features."""
        return ((np.asarray(features) - self.mean) / self.scale) @ self.weights + self.bias

    def proba_upper(self, mesh: Mesh) -> float:
        """P(upper) of a mesh in the canonical frame."""
        return float(1.0 / (1.0 + np.exp(-self.decision(jaw_features(mesh)))))

    def detect(self, mesh: Mesh) -> Jaw:
        """``"upper"`` or ``"lower"`` for a mesh in the canonical frame."""
        return "upper" if self.decision(jaw_features(mesh)) > 0 else "lower"


def detect_jaw(mesh_in_canonical_frame: Mesh) -> Jaw:
    """``"upper"`` or ``"lower"`` with the bundled :class:`JawDetector`."""
    return JawDetector().detect(mesh_in_canonical_frame)


def resolve_jaw(mesh_in_canonical_frame: Mesh, jaw: str | None = "auto") -> Jaw:
    """The jaw to use: the user's ``"upper"``/``"lower"`` always wins; ``"auto"`` or None detects it."""
    if jaw in ("upper", "lower"):
        return jaw
    if jaw not in ("auto", None):
        raise InputError(f"jaw must be 'auto', 'upper' or 'lower', not {jaw!r}")
    return detect_jaw(mesh_in_canonical_frame)
