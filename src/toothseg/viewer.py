"""Interactive 3D view of a labelled mesh: one self-contained HTML page (plotly, works offline).

One plotly ``Mesh3d`` trace per label (gingiva first, then ascending FDI), each in its FDI colour
(:func:`toothseg.fdi.colors`, as in :mod:`toothseg.render`), so the legend ("gingiva", "11", …)
hides and shows each tooth. Hovering shows the label and the confidence: plotly's hover data is
per vertex, so a vertex carries the mean confidence of its faces of that label. plotly.js is
embedded in the page; nothing is fetched. Coordinates and confidences are stored as base64
float32.

Meshes above :data:`MAX_DISPLAY_FACES` faces are decimated for display only: each label's part on
its own (quadric collapse, its border kept, so tooth outlines stay where they are), each part to
its share of the budget; the page's title says so. The camera starts above the occlusal surface of
a canonical-frame mesh (z occlusal, y anterior, see :mod:`toothseg.orient`).
"""

from __future__ import annotations

import html
import os
from pathlib import Path

import numpy as np

from .fdi import GINGIVA, TOOTH_NAMES, colors, quadrant, tooth_type
from .io import write_text_atomic
from .mesh import Mesh

__all__ = ["MAX_DISPLAY_FACES", "label_name", "viewer_html", "write_viewer"]

MAX_DISPLAY_FACES = 200_000
"""Meshes with more faces are decimated (for display only) to about this many."""

_SIDES = {1: "upper right", 2: "upper left", 3: "lower left", 4: "lower right"}


def label_name(label: int) -> str:
    """Legend name of a label: ``"gingiva"`` or the FDI number (``"11"``)."""
    return "gingiva" if label == GINGIVA else str(int(label))


def _hover_name(label: int) -> str:
    """Hover title of a label, e.g. ``"FDI 11: upper right central incisor"``."""
    if label == GINGIVA:
        return "gingiva"
    side, name = _SIDES.get(int(quadrant(label))), TOOTH_NAMES.get(int(tooth_type(label)))
    return f"FDI {int(label)}: {side} {name}" if side and name else f"FDI {int(label)}"


def _vertex_mean(mesh: Mesh, face_values: np.ndarray) -> np.ndarray:
    """(V,) mean of the values of each vertex's faces."""
    f = mesh.faces.ravel()
    total = np.bincount(f, weights=np.repeat(face_values, 3), minlength=mesh.n_vertices)
    count = np.bincount(f, minlength=mesh.n_vertices)
    return total / np.maximum(count, 1)


def _parts(mesh: Mesh, labels: np.ndarray, confidence: np.ndarray,
           max_faces: int) -> list[tuple[int, Mesh, np.ndarray]]:
    """(label, part mesh, per-vertex confidence) per label present, decimated to ``max_faces`` in all."""
    from .simplify import Simplifier, backproject

    parts = []
    for label in np.unique(labels):
        part, idx = mesh.submesh(labels == label)
        conf = confidence[idx]
        if mesh.n_faces > max_faces:
            share = max(4, part.n_faces * max_faces // mesh.n_faces)
            small = Simplifier(mode="uniform", target_faces=share).simplify(part)
            conf = backproject(part, small, conf)
            part = small
        parts.append((int(label), part, _vertex_mean(part, conf)))
    return parts


def viewer_html(mesh: Mesh, labels: np.ndarray, confidence: np.ndarray, title: str = "",
                max_faces: int = MAX_DISPLAY_FACES) -> str:
    """The page: ``mesh`` with its faces coloured by FDI ``labels`` (F,), hover label and
    ``confidence`` (F,), one legend entry per label; decimated for display above ``max_faces``."""
    import plotly.graph_objects as go

    labels = np.asarray(labels, dtype=np.int64)
    confidence = np.asarray(confidence, dtype=np.float64)
    if labels.shape != (mesh.n_faces,) or confidence.shape != (mesh.n_faces,):
        raise ValueError("one label and one confidence per face are needed")
    parts = _parts(mesh, labels, confidence, max_faces)
    shown = sum(p.n_faces for _, p, _ in parts)
    if shown < mesh.n_faces:
        title = f"{title} (display decimated: {shown:,} of {mesh.n_faces:,} faces)".strip()
    traces = []
    for label, part, conf in parts:
        v = part.vertices.astype(np.float32)
        r, g, b = colors([label])[0]
        traces.append(go.Mesh3d(
            x=v[:, 0], y=v[:, 1], z=v[:, 2], i=part.faces[:, 0], j=part.faces[:, 1], k=part.faces[:, 2],
            color=f"rgb({r},{g},{b})", flatshading=False, name=label_name(label), showlegend=True,
            customdata=conf.astype(np.float32),
            hovertemplate=f"{_hover_name(label)}<br>confidence %{{customdata:.2f}}<extra></extra>",
            lighting=dict(ambient=0.45, diffuse=0.7, specular=0.15, roughness=0.6),
            lightposition=dict(x=0, y=1e5, z=1e5),
        ))
    hidden = dict(visible=False)
    fig = go.Figure(traces, layout=dict(
        template="none", title=dict(text=html.escape(title)), margin=dict(l=0, r=0, t=40, b=0),
        legend=dict(title=dict(text="click to hide / show"), itemsizing="constant"),
        scene=dict(xaxis=hidden, yaxis=hidden, zaxis=hidden, aspectmode="data", dragmode="turntable",
                   camera=dict(up=dict(x=0, y=0, z=1), eye=dict(x=0, y=0.9, z=1.6))),
    ))
    body = fig.to_html(full_html=False, include_plotlyjs=True, default_width="100%", default_height="100%",
                       config=dict(displaylogo=False, responsive=True))
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f"<title>{html.escape(title or 'toothseg')}</title>\n"
            "<style>html, body { margin: 0; height: 100%; font-family: sans-serif; }"
            " body > div { height: 100vh; }</style>\n</head>\n<body>\n"
            f"{body}\n</body>\n</html>\n")


def write_viewer(path: str | os.PathLike, mesh: Mesh, labels: np.ndarray, confidence: np.ndarray,
                 title: str = "", max_faces: int = MAX_DISPLAY_FACES) -> Path:
    """Write :func:`viewer_html` to ``path`` atomically; returns the path."""
    page = viewer_html(mesh, labels, confidence, title, max_faces)
    target = Path(path)
    write_text_atomic(target, page)
    return target
