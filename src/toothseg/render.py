"""Pictures of labelled meshes (headless matplotlib, Agg canvas; no display needed).

Each view is an orthographic camera on the canonical frame (z occlusal, y anterior, see
:func:`toothseg.fdi.left_sign`): back faces are culled, the rest drawn far to near (painter's
algorithm), Lambert-shaded by a light fixed to the camera, in their FDI colour
(:func:`toothseg.fdi.colors`), with each visible tooth's number on it.
"""

from __future__ import annotations

import io

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import patheffects
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from .fdi import Jaw, colors, jaw_of, left_sign
from .io import atomic_path
from .mesh import Mesh

__all__ = ["LOW_CONFIDENCE", "View", "anatomical_views", "render_occlusal", "render_views", "views_figure", "views_png",
           "save_png"]

LOW_CONFIDENCE = 0.5
"""Faces whose label confidence is below this are drawn darkened and hatched."""

_LIGHT = np.array([-0.35, 0.15, 1.0]) / np.linalg.norm([-0.35, 0.15, 1.0])  # (right, up, toward viewer)


@dataclass(frozen=True)
class View:
    """An orthographic camera: ``toward`` points from the mesh to the viewer, ``up`` is the
    screen's up (both unit vectors in mesh coordinates, orthogonal)."""

    name: str
    toward: tuple[float, float, float]
    up: tuple[float, float, float]

    @property
    def basis(self) -> np.ndarray:
        """3×3 rows: screen right, screen up, toward the viewer (right-handed)."""
        t, u = np.asarray(self.toward, float), np.asarray(self.up, float)
        return np.stack([np.cross(u, t), u, t])


OCCLUSAL = View("occlusal", (0.0, 0.0, 1.0), (0.0, 1.0, 0.0))


def anatomical_views(jaw: Jaw) -> list[View]:
    """Occlusal, frontal, patient's right and patient's left views of a canonical-frame jaw.

    The frontal and side views have the patient's superior direction up (crowns point down on an
    upper jaw, up on a lower jaw), as if facing the patient; the side views look from the side
    given by :func:`toothseg.fdi.left_sign`.
    """
    s = float(left_sign(jaw))
    sup = (0.0, 0.0, -s)  # superior: z is inferior on an upper jaw
    return [
        OCCLUSAL,
        View("frontal", (0.0, 1.0, 0.0), sup),
        View("patient's right", (-s, 0.0, 0.0), sup),
        View("patient's left", (s, 0.0, 0.0), sup),
    ]


def _visible(xy: np.ndarray, depth: np.ndarray, cell: float) -> np.ndarray:
    """Faces not hidden behind others, from a coarse z-buffer of face centroids on a ``cell`` grid:
    a face is visible if it is within ``cell`` of the nearest centroid in its grid cell."""
    if len(xy) == 0:
        return np.zeros(0, bool)
    ij = np.floor((xy - xy.min(0)) / cell).astype(np.int64)
    key = ij[:, 0] * (ij[:, 1].max() + 1) + ij[:, 1]
    _, inv = np.unique(key, return_inverse=True)
    near = np.full(inv.max() + 1, -np.inf)
    np.maximum.at(near, inv, depth)
    return depth >= near[inv] - cell


def _draw_view(ax: Axes, mesh: Mesh, labels: np.ndarray, confidence: np.ndarray | None, view: View) -> None:
    """Draw one view of the labelled mesh into ``ax`` (see the module docstring); faces with
    ``confidence < LOW_CONFIDENCE`` darkened and, where visible, hatched."""
    b = view.basis
    front = mesh.face_normals @ b[2] > 0.0  # back-face culling
    idx = np.flatnonzero(front)
    cen = mesh.face_centroids[idx] @ b.T
    order = np.argsort(cen[:, 2], kind="stable")  # painter's algorithm: far to near
    idx, cen = idx[order], cen[order]
    lab = labels[idx]
    shade = 0.35 + 0.65 * np.clip(mesh.face_normals[idx] @ b.T @ _LIGHT, 0.0, 1.0)
    rgb = colors(lab).astype(np.float64) / 255.0 * shade[:, None]
    low = np.zeros(len(idx), bool) if confidence is None else confidence[idx] < LOW_CONFIDENCE
    rgb[low] *= 0.4
    tri = mesh.triangles[idx] @ b[:2].T
    ax.add_collection(PolyCollection(tri, facecolors=rgb, edgecolors=rgb, linewidths=0.15))
    cell = 2.0 * float(np.sqrt(np.median(mesh.face_areas)))
    vis = _visible(cen[:, :2], cen[:, 2], cell)
    if low.any():
        ax.add_collection(PolyCollection(tri[low & vis], facecolors="none", edgecolors="none", hatch="////"))
    area = mesh.face_areas[idx]
    for t in np.unique(lab[lab > 0]):
        sel = (lab == t) & vis
        if area[sel].sum() <= 0.15 * area[lab == t].sum():
            continue
        c = (cen[sel, :2] * area[sel, None]).sum(0) / area[sel].sum()
        ax.text(c[0], c[1], str(int(t)), ha="center", va="center", fontsize=8, weight="bold", color="black",
                path_effects=[patheffects.withStroke(linewidth=2.5, foreground="white")])
    pts = mesh.vertices @ b[:2].T
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.03 * float((hi - lo).max())
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.axis("off")


def save_png(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as a PNG, atomically (temp file + rename); returns the path."""
    out = Path(path)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png")
    return out


def render_occlusal(mesh: Mesh, face_labels: np.ndarray, path: str | Path, title: str | None = None) -> Path:
    """Write a PNG of the mesh seen from +z (the occlusal view in the canonical frame).
    Written atomically; returns the path."""
    fig = Figure(figsize=(7.0, 6.0), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.9 if title else 0.96))
    _draw_view(ax, mesh, np.asarray(face_labels, dtype=np.int64), None, OCCLUSAL)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_png(fig, path)


def render_views(
    mesh: Mesh, labels: np.ndarray, confidence: np.ndarray | None, path: str | Path,
    title: str | None = None, jaw: Jaw | None = None,
) -> Path:
    """Write a PNG with the occlusal, frontal, patient's right and patient's left views
    (:func:`anatomical_views`) of a canonical-frame ``mesh`` labelled per face with FDI numbers,
    a legend of the teeth present, and faces with ``confidence < LOW_CONFIDENCE`` darkened and
    hatched. ``jaw`` names the side views (default: from the labels, else upper). Written
    atomically; returns the path."""
    return save_png(views_figure(mesh, labels, confidence, title, jaw), path)


def views_png(mesh: Mesh, labels: np.ndarray, confidence: np.ndarray | None, title: str | None = None,
              jaw: Jaw | None = None) -> bytes:
    """The picture of :func:`render_views` as PNG bytes (to embed in a page)."""
    buf = io.BytesIO()
    views_figure(mesh, labels, confidence, title, jaw).savefig(buf, format="png")
    return buf.getvalue()


def views_figure(mesh: Mesh, labels: np.ndarray, confidence: np.ndarray | None, title: str | None = None,
                 jaw: Jaw | None = None) -> Figure:
    """The figure of :func:`render_views`."""
    labels = np.asarray(labels, dtype=np.int64)
    conf = None if confidence is None else np.asarray(confidence, dtype=np.float64)
    jaw_ = jaw or jaw_of(labels) or "upper"
    fig = Figure(figsize=(13.0, 8.0), dpi=110)
    FigureCanvasAgg(fig)
    top = 0.93 if title else 0.98
    split = 0.02 + 0.36 * (top - 0.02)  # the side views are low: the top row gets more height
    for k, view in enumerate(anatomical_views(jaw_)):
        r, c = divmod(k, 2)
        y0, y1 = (split, top) if r == 0 else (0.02, split)
        ax = fig.add_axes((0.01 + 0.42 * c, y0, 0.41, y1 - y0 - 0.04))
        _draw_view(ax, mesh, labels, conf, view)
        ax.set_title(view.name, fontsize=10)
    teeth = np.unique(labels)
    handles = [Patch(facecolor=colors([t])[0] / 255.0, edgecolor="0.3", label="gingiva" if t == 0 else str(int(t)))
               for t in teeth]
    if conf is not None:
        n_low = float(mesh.face_areas[conf < LOW_CONFIDENCE].sum() / mesh.area)
        handles.append(Patch(facecolor="0.35", edgecolor="0.1", hatch="////",
                             label=f"confidence < {LOW_CONFIDENCE:g}\n({100 * n_low:.1f}% of area)"))
    fig.legend(handles=handles, loc="center left", bbox_to_anchor=(0.855, 0.5), fontsize=9, title="FDI",
               frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig
