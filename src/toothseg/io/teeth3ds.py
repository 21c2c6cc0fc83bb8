"""Teeth3DS labels: ``ID_jaw.json`` beside ``ID_jaw.obj`` with ``id_patient``, ``jaw``,
per-vertex FDI ``labels`` and per-vertex ``instances`` (0 = gingiva, 1..n one per tooth).

toothseg adds one key of its own, ``face_labels`` (per-face FDI), so that its own files round-trip
exactly (the per-vertex labels cannot carry every face labelling); other tools ignore it, and a
file without it is read through :func:`toothseg.labels.vertex_to_face`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fdi import Jaw
from ..labels import face_to_vertex, vertex_to_face
from ..mesh import Mesh
from .atomic import write_text_atomic

__all__ = ["read_teeth3ds_json", "write_teeth3ds_json", "instances_from_labels"]


def instances_from_labels(labels: np.ndarray) -> np.ndarray:
    """Instance ids: 0 for gingiva, then 1..n for the teeth in ascending FDI order."""
    lab = np.asarray(labels)
    teeth = np.unique(lab[lab > 0])
    return np.where(lab > 0, np.searchsorted(teeth, lab) + 1, 0)


def read_teeth3ds_json(path: Path, mesh: Mesh) -> tuple[np.ndarray, Jaw | None, str | None]:
    """Per-face labels, jaw and patient id from a Teeth3DS JSON file."""
    try:
        doc = json.loads(Path(path).read_text())
        labels = np.asarray(doc["labels"], dtype=np.int64).reshape(-1)
        faces = np.asarray(doc["face_labels"], dtype=np.int64).reshape(-1) if "face_labels" in doc else None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"{path}: not a Teeth3DS label file ({type(e).__name__}: {e})") from None
    if len(labels) != mesh.n_vertices:
        raise InputError(f"{path}: {len(labels)} labels for a mesh of {mesh.n_vertices} vertices")
    if faces is None or len(faces) != mesh.n_faces:
        faces = vertex_to_face(mesh, labels)
    jaw = doc.get("jaw")
    return faces, (jaw if jaw in ("upper", "lower") else None), doc.get("id_patient")


def write_teeth3ds_json(
    path: str | Path, mesh: Mesh, face_labels: np.ndarray, jaw: Jaw, id_patient: str = "",
    review: dict | None = None,
) -> Path:
    """Write per-vertex labels (face → vertex rule of :mod:`toothseg.labels`) and instances;
    ``review`` (e.g. ``needs_review``, ``confidence``, ``jaw_probability``, ``tooth_confidence``)
    adds its keys to the document."""
    vl = face_to_vertex(mesh, face_labels)
    doc = {
        "id_patient": id_patient,
        "jaw": jaw,
        "labels": vl.astype(int).tolist(),
        "instances": instances_from_labels(vl).astype(int).tolist(),
        "face_labels": np.asarray(face_labels).astype(int).tolist(),
    } | (review or {})
    write_text_atomic(path, json.dumps(doc))
    return Path(path)
