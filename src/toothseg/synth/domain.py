"""The 2D domain the surface is a height field over, triangulated without any fold.

The band along the arch is a grid in arch coordinates ``(s, v)``: columns along the normals of the
arch curve, whose lingual edge stays well inside the curve's radius of curvature, so the map is
one-to-one; each quad is split along its shorter diagonal. The upper jaw adds the palate, the
convex region between the band's lingual edge and a posterior border line: concentric rings,
scaled copies of its border toward its centroid with vertex counts shrinking in proportion, zipped
ring to ring and closed by a fan. Every triangle is counter-clockwise in xy, so a surface
``z = f(x, y)`` over the domain cannot intersect itself and every face's normal points to +z.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .arch import ArchCurve
from .gingiva import Gingiva

HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]  # z at arch coordinates (s, v)
_MAX_SLOPE = 8.0  # steeper slopes do not attract more vertices

__all__ = ["HeightFn", "Domain", "GridShape", "PalateGeometry", "palate_geometry", "grid_shape", "build_domain",
           "loop_param", "zip_loops", "signed_area"]


@dataclass(frozen=True)
class PalateGeometry:
    """Size of the palate region, independent of the resolution."""

    centre: np.ndarray  # (2,) centroid
    radius: float  # mean distance from the centroid to the border
    back: float  # length of the posterior border line


@dataclass(frozen=True)
class GridShape:
    """Vertex counts: ``ns`` columns along the arch, ``nv`` rows across; for the palate, ``n_back``
    vertices on the posterior line (ends included) and the sizes of the rings, outermost first."""

    ns: int
    nv: int
    n_back: int = 0
    rings: tuple[int, ...] = ()

    @property
    def n_faces(self) -> int:
        band = 2 * (self.ns - 1) * (self.nv - 1)
        r = self.rings
        return band + sum(a + b for a, b in zip(r[:-1], r[1:])) + (r[-1] if r else 0)

    @property
    def n_loop(self) -> int:
        """Vertices on the outer boundary loop."""
        if not self.rings:
            return 2 * (self.ns - 1) + 2 * (self.nv - 1)
        return self.ns + 2 * self.nv + self.n_back - 4


@dataclass(frozen=True)
class Domain:
    xy: np.ndarray  # (V, 2)
    s: np.ndarray  # (V,) arch coordinates of each vertex
    v: np.ndarray  # (V,)
    faces: np.ndarray  # (F, 3), counter-clockwise seen from +z
    loop: np.ndarray  # (B,) boundary vertices, counter-clockwise, starting at the right outer corner


def signed_area(xy: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(F,) signed xy area of triangles (positive = counter-clockwise)."""
    p, q, r = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
    return 0.5 * ((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))


def _ccw(xy: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """The loop counter-clockwise, still starting at its first vertex."""
    fan = np.stack([np.full(len(loop) - 2, loop[0]), loop[1:-1], loop[2:]], 1)
    return loop if signed_area(xy, fan).sum() > 0 else np.roll(loop[::-1], 1)


def loop_param(xy: np.ndarray) -> np.ndarray:
    """Arc-length position of each vertex of a closed polyline, in [0, 1)."""
    seg = np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()


def zip_loops(a: np.ndarray, ta: np.ndarray, b: np.ndarray, tb: np.ndarray) -> np.ndarray:
    """Triangles joining closed loop ``a`` to closed loop ``b`` (vertex ids, loop positions ``ta``,
    ``tb`` from :func:`loop_param`, both loops running the same way from the same start): each edge
    of either loop gets one triangle, taken in order of its midpoint's position. Triangles are
    ``(a, b, a')`` / ``(a, b, b')``: outward when ``a`` lies above ``b`` on a counter-clockwise wall."""
    na, nb = len(a), len(b)
    ma = 0.5 * (ta + np.append(ta[1:], 1.0))
    mb = 0.5 * (tb + np.append(tb[1:], 1.0))
    is_b = np.concatenate([np.zeros(na, bool), np.ones(nb, bool)])[np.argsort(np.concatenate([ma, mb]), kind="stable")]
    ib = np.cumsum(is_b) - is_b.astype(np.int64)  # b edges before each event
    ia = np.arange(na + nb) - ib  # a edges before each event
    third = np.where(is_b, b[(ib + 1) % nb], a[(ia + 1) % na])
    return np.stack([a[ia % na], b[ib % nb], third], 1)


def _quads(idx: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Triangles of the quads of a vertex-index grid, split along the shorter diagonal, oriented
    counter-clockwise in xy (the grid's orientation taken from its total area)."""
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    ac = np.sum((xy[a] - xy[c]) ** 2, axis=1) <= np.sum((xy[b] - xy[d]) ** 2, axis=1)
    t1 = np.where(ac[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(ac[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    tri = np.concatenate([t1, t2])
    return tri if signed_area(xy, tri).sum() > 0 else tri[:, ::-1]


def _inner_edge(curve: ArchCurve, gum: Gingiva, s: np.ndarray) -> np.ndarray:
    return curve.offset(s, gum.v_in(s))


def palate_geometry(curve: ArchCurve, gum: Gingiva) -> PalateGeometry:
    """Centroid, mean radius and posterior-line length of the palate region."""
    edge = _inner_edge(curve, gum, np.linspace(-gum.s_end, gum.s_end, 801))
    x, y = edge[:, 0], edge[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    centre = np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)
    return PalateGeometry(centre, float(np.linalg.norm(edge - centre, axis=1).mean()),
                          float(np.linalg.norm(edge[-1] - edge[0])))


def grid_shape(gum: Gingiva, h: float, palate: PalateGeometry | None) -> GridShape:
    """Vertex counts for a spacing of about ``h`` mm (with the palate when ``palate`` is given)."""
    s = np.linspace(-gum.s_end, gum.s_end, 200)
    width = float(np.max(gum.v_out(s) - gum.v_in(s)))
    ns = 2 * max(2, round(gum.s_end / h)) + 1
    nv = max(3, round(width / h) + 1)
    if palate is None:
        return GridShape(ns, nv)
    n_back = max(3, round(palate.back / h) + 1)
    n0 = ns + n_back - 2
    k = max(2, round(palate.radius / h))
    rings = tuple(max(6, round(n0 * (1 - i / k))) if i else n0 for i in range(k))
    return GridShape(ns, nv, n_back, rings)


def _smooth_rows(d: np.ndarray) -> np.ndarray:
    """[1 2 1]/4 along the last axis (ends kept)."""
    out = d.copy()
    out[..., 1:-1] = 0.25 * d[..., :-2] + 0.5 * d[..., 1:-1] + 0.25 * d[..., 2:]
    return out


def _equidistribute(x: np.ndarray, density: np.ndarray, n: int) -> np.ndarray:
    """(R, n) positions splitting each row of samples ``x`` (R, M) into ``n - 1`` intervals of equal
    mass, ``density`` (R, M - 1) being the mass per unit length of each sample interval."""
    mass = np.concatenate([np.zeros((len(x), 1)), np.cumsum(density * np.diff(x, axis=1), axis=1)], axis=1)
    mass /= mass[:, -1:]
    off = 2.0 * np.arange(len(x))[:, None]  # keeps all rows in one increasing sequence
    target = np.linspace(0.0, 1.0, n)[None, :] + off
    return np.interp(target.ravel(), (mass + off).ravel(), x.ravel()).reshape(len(x), n)


def _arc_density(x: np.ndarray, z: np.ndarray, axis: int) -> np.ndarray:
    """1 + capped squared slope of ``z`` over ``x`` along ``axis`` (squared arc-length density)."""
    g = np.diff(z, axis=axis) / np.diff(x, axis=axis)
    return 1.0 + np.minimum(g * g, _MAX_SLOPE**2)


def _band_lines(gum: Gingiva, shape: GridShape, height: HeightFn | None) -> tuple[np.ndarray, np.ndarray]:
    """Arc lengths of the ``ns`` columns and the (ns, nv) ``v`` of each row on them.

    With a height function, columns and (per column) rows are spread so that each grid interval
    covers about the same length of surface: steep crown walls get as many vertices as their true
    size asks for, as on a scan meshed in 3D.
    """
    ns, nv = shape.ns, shape.nv
    frac = np.linspace(0.0, 1.0, nv)
    s = np.linspace(-gum.s_end, gum.s_end, ns)
    if height is not None:
        s0 = np.linspace(-gum.s_end, gum.s_end, 2 * ns - 1)
        f0 = np.linspace(0.0, 1.0, max(8, nv // 3))
        v0 = gum.v_in(s0)[:, None] + (gum.v_out(s0) - gum.v_in(s0))[:, None] * f0
        s0g = np.broadcast_to(s0[:, None], v0.shape)
        z0 = height(s0g.ravel(), v0.ravel()).reshape(v0.shape)
        dens = np.sqrt(_arc_density(s0g, z0, axis=0).mean(axis=1))
        s = _equidistribute(s0[None], _smooth_rows(dens[None]), ns)[0]
    vin, vout = gum.v_in(s), gum.v_out(s)
    if height is None:
        return s, vin[:, None] + (vout - vin)[:, None] * frac
    fine = np.linspace(0.0, 1.0, 2 * nv - 1)
    vf = vin[:, None] + (vout - vin)[:, None] * fine
    sf = np.broadcast_to(s[:, None], vf.shape)
    zf = height(sf.ravel(), vf.ravel()).reshape(vf.shape)
    dens = np.sqrt(_arc_density(vf, zf, axis=1))
    dens = _smooth_rows(_smooth_rows(dens).T).T  # smooth along the arch too: rows do not zig-zag
    return s, _equidistribute(vf, dens, nv)


def build_domain(
    curve: ArchCurve, gum: Gingiva, shape: GridShape, palate: PalateGeometry | None, height: HeightFn | None = None
) -> Domain:
    """Triangulate the domain of ``shape``: the band, and the palate when ``palate`` is given;
    ``height`` (the surface's z at arch coordinates) adapts the band's spacing to the surface."""
    ns, nv = shape.ns, shape.nv
    s, vv = _band_lines(gum, shape, height)
    ss = np.broadcast_to(s[:, None], vv.shape)
    xy = curve.offset(ss.ravel(), vv.ravel())
    idx = np.arange(ns * nv).reshape(ns, nv)
    faces = _quads(idx, xy)
    if palate is None:
        loop = np.concatenate([idx[:, -1], idx[-1, -2:0:-1], idx[::-1, 0], idx[0, 1:-1]])
        return Domain(xy, ss.ravel().copy(), vv.ravel().copy(), faces, _ccw(xy, loop))
    pxy, pfaces, back = _palate(xy, idx[:, 0], shape, palate.centre)
    allxy = np.concatenate([xy, pxy])
    ps, pv = curve.project(pxy)
    loop = np.concatenate([idx[:, -1], idx[-1, -2::-1], back, idx[0, :-1]])
    return Domain(allxy, np.concatenate([ss.ravel(), ps]), np.concatenate([vv.ravel(), pv]),
                  np.concatenate([faces, pfaces]), _ccw(allxy, loop))


def _palate(xy: np.ndarray, inner: np.ndarray, shape: GridShape, centre: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The palate's new vertices, its triangles, and the posterior line's new vertex ids (left to right)."""
    first = len(xy)
    a, b = xy[inner[-1]], xy[inner[0]]  # left and right ends of the posterior line
    t = np.linspace(0.0, 1.0, shape.n_back)[1:-1, None]
    e = b - a
    bulge = 0.16 * np.linalg.norm(e) * t * (1 - t) * np.array([-e[1], e[0]]) / np.linalg.norm(e)
    back_xy = a + t * e + bulge  # bows slightly posteriorly
    back = first + np.arange(len(back_xy))
    border = _ccw(np.concatenate([xy, back_xy]), np.concatenate([inner, back]))
    bxy = np.concatenate([xy, back_xy])[border]
    tb = loop_param(bxy)
    ring_ids, ring_xy, tris, prev_t = [border], [back_xy], [], tb
    nxt = first + len(back_xy)
    k = len(shape.rings)
    for i, n in enumerate(shape.rings[1:], start=1):
        tr = np.arange(n) / n
        p = np.stack([np.interp(tr, tb, bxy[:, j], period=1.0) for j in (0, 1)], 1)
        ring_xy.append(centre + (1 - i / k) * (p - centre))
        ids = nxt + np.arange(n)
        nxt += n
        tris.append(zip_loops(ring_ids[-1], prev_t, ids, tr)[:, ::-1])
        ring_ids.append(ids)
        prev_t = tr
    last = ring_ids[-1]
    tris.append(np.stack([last, np.roll(last, -1), np.full(len(last), nxt)], 1))
    ring_xy.append(centre[None])
    return np.concatenate(ring_xy), np.concatenate(tris), back
