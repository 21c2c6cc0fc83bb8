"""Pictures of labelled meshes (headless matplotlib, Agg canvas; no display needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib import patheffects

from .fdi import colors
from .io import atomic_path
from .mesh import Mesh

__all__ = ["render_occlusal"]

_LIGHT = np.array([-0.35, 0.45, 1.0]) / np.linalg.norm([-0.35, 0.45, 1.0])


def render_occlusal(mesh: Mesh, face_labels: np.ndarray, path: str | Path, title: str | None = None) -> Path:
    """Write a PNG of the mesh seen from +z (the occlusal view in the canonical frame): faces in
    their label's colour (:func:`toothseg.fdi.colors`) with Lambert shading, drawn far to near,
    and each tooth's FDI number at its centroid. Written atomically; returns the path."""
    labels = np.asarray(face_labels, dtype=np.int64)
    order = np.argsort(mesh.face_centroids[:, 2], kind="stable")
    shade = 0.35 + 0.65 * np.clip(mesh.face_normals @ _LIGHT, 0.0, 1.0)
    rgb = colors(labels).astype(np.float64) / 255.0 * shade[:, None]
    fig = Figure(figsize=(7.0, 6.0), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.9 if title else 0.96))
    tri = mesh.triangles[order][:, :, :2]
    ax.add_collection(PolyCollection(tri, facecolors=rgb[order], edgecolors=rgb[order], linewidths=0.15))
    area = mesh.face_areas
    for t in np.unique(labels[labels > 0]):
        sel = labels == t
        c = (mesh.face_centroids[sel, :2] * area[sel, None]).sum(0) / max(area[sel].sum(), 1e-12)
        ax.text(c[0], c[1], str(int(t)), ha="center", va="center", fontsize=8, weight="bold", color="black",
                path_effects=[patheffects.withStroke(linewidth=2.5, foreground="white")])
    lo, hi = mesh.vertices[:, :2].min(0), mesh.vertices[:, :2].max(0)
    pad = 0.03 * float((hi - lo).max())
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    out = Path(path)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png")
    return out
