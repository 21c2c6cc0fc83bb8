"""The review web app (``toothseg review OUT/``): a local Flask server for checking and correcting
the results of ``toothseg segment DIR -o OUT`` in the browser.

Pages: ``/`` lists the scans (server-rendered, flagged ones first, a thumbnail each: the batch's
``STEM.png`` when there is one, else an occlusal picture rendered on first request into
``OUT/.review/``); ``/scan/STEM`` is the 3D editor (``static/viewer.js``, ``static/review.js``:
WebGL2, faces in FDI colours, low-confidence faces hatched, picking by an ID buffer).

API (JSON; arrays as base64 of little-endian typed arrays; errors ``{"error": message}``):

- ``GET /api/scans``: the rows of :meth:`ReviewFolder.scans`.
- ``GET /api/scan/STEM``: ``vertices`` float32 (V×3), ``faces`` int32 (F×3), ``labels`` uint8,
  ``confidence`` uint8 (×255), ``jaw``, ``revision``, the review keys, ``view`` (3×3 rows: screen
  right, up, toward the viewer: an occlusal view, :func:`view_basis`), the palette and label names.
- ``POST /api/scan/STEM/edit`` ``{labels, jaw, edit}``: :func:`~toothseg.review.edits.apply_edit`
  on the client's current labels; answers ``{faces: int32, labels: uint8, jaw, seconds}``, the
  faces that changed and their new labels (the client keeps the undo stack).
- ``POST /api/scan/STEM/save`` ``{labels, jaw, revision, edits, who}``:
  :meth:`ReviewFolder.save`; answers ``{revision}``.

400 for a malformed body or edit, 404 for an unknown scan or file, 409 for a save based on a
revision that is no longer the newest (another tab saved first). Everything read or written lies
inside OUT; the server binds 127.0.0.1 only. Against DNS rebinding and cross-site requests, a
request whose ``Host`` is not the server's own (``127.0.0.1:PORT``, ``localhost:PORT``) gets 403,
and so does a state-changing one (any method but GET, HEAD, OPTIONS) whose ``Origin`` (absent
that, ``Referer``) is not the server itself; a refused request changes nothing.
"""

from __future__ import annotations

import base64
import binascii
import socket
import threading
import time
from collections import OrderedDict
from pathlib import Path
from typing import NoReturn
from urllib.parse import urlsplit

import numpy as np
from flask import Flask, abort, jsonify, render_template, request, send_file
from werkzeug.exceptions import HTTPException
from werkzeug.serving import BaseWSGIServer
from werkzeug.serving import make_server as _wsgi_server

from ..errors import InputError
from ..fdi import JAWS, all_labels, is_valid, palette, tooth_type
from ..mesh import Mesh
from ..viewer import _hover_name
from .edits import EditError, apply_edit, changed_faces
from .store import ReviewFolder, ReviewScan, ScanNotFound, StaleError

__all__ = ["HOST", "CACHE", "create_app", "make_server", "own_hosts", "view_basis"]

HOST = "127.0.0.1"
"""The only address the server listens on."""

CACHE = ".review"
"""Folder inside OUT for the thumbnails the app renders itself."""

_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
"""Methods that change nothing: they need no ``Origin`` of the server's own."""

_MESHES = 4
"""Meshes kept in memory for edits (the most recently used scans)."""


def view_basis(mesh: Mesh, labels: np.ndarray) -> np.ndarray:
    """3×3 rows (screen right, screen up, toward the viewer) of an occlusal view, for display only.

    The view direction is the least principal axis of the face centroids, turned to the side the
    teeth stand out of the gingiva (else the vector area's side); up is from the teeth's centroid
    to the incisors' (else the middle principal axis)."""
    c, w = mesh.face_centroids, mesh.face_areas
    centred = c - np.average(c, axis=0, weights=w)
    _, _, axes = np.linalg.svd(centred[:: max(1, len(c) // 20000)], full_matrices=False)
    toward = axes[2]
    teeth = np.asarray(labels) > 0
    lift = (c[teeth].mean(0) - c[~teeth].mean(0)) @ toward if teeth.any() and not teeth.all() else 0.0
    toward = toward * (np.sign(lift or mesh.vector_area @ toward) or 1.0)
    front = teeth & (tooth_type(labels) <= 2)
    up = c[front].mean(0) - c[teeth].mean(0) if front.any() else axes[1]
    up = up - (up @ toward) * toward
    up = up / np.linalg.norm(up) if np.linalg.norm(up) > 1e-9 else axes[1]
    return np.stack([np.cross(up, toward), up, toward])


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _bad(message: str) -> NoReturn:
    abort(400, description=message)


def _body() -> dict:
    """The request's JSON object (400 when it is not one)."""
    body = request.get_json(silent=True)
    if not isinstance(body, dict):
        _bad("the request body must be a JSON object")
    return body


def _labels(body: dict, n_faces: int) -> np.ndarray:
    """``body["labels"]``: base64 of one uint8 label per face, each 0 or an FDI number."""
    raw = body.get("labels")
    if not isinstance(raw, str):
        _bad("labels: expected base64 text (one uint8 label per face)")
    try:
        data = base64.b64decode(raw, validate=True)
    except (binascii.Error, ValueError):
        _bad("labels: not base64 text")
    if len(data) != n_faces:
        _bad(f"labels: {len(data)} labels for {n_faces} faces")
    labels = np.frombuffer(data, dtype=np.uint8).astype(np.int64)
    if not is_valid(labels).all():
        _bad("labels: values that are neither 0 (gingiva) nor an FDI tooth number")
    return labels


def _jaw(body: dict) -> str:
    jaw = body.get("jaw")
    if jaw not in JAWS:
        _bad(f"jaw: expected one of {', '.join(JAWS)}, not {jaw!r}")
    return jaw


def _stem(stem: str) -> str:
    """A scan name as the URL gives it; a name that could leave OUT is not a scan (404)."""
    if not stem or stem.startswith(".") or any(c in stem for c in "/\\\0"):
        abort(404, description=f"no scan {stem!r}")
    return stem


class _Meshes:
    """Mesh and segmentation confidence of the most recently used scans (neither changes when the
    labels do; the labels come from the client)."""

    def __init__(self, folder: ReviewFolder) -> None:
        self._folder = folder
        self._scans: OrderedDict[str, tuple[Mesh, np.ndarray | None]] = OrderedDict()
        self._lock = threading.Lock()

    def put(self, scan: ReviewScan) -> None:
        with self._lock:
            self._scans[scan.stem] = (scan.mesh, scan.confidence)
            self._scans.move_to_end(scan.stem)
            while len(self._scans) > _MESHES:
                self._scans.popitem(last=False)

    def get(self, stem: str) -> tuple[Mesh, np.ndarray | None]:
        with self._lock:
            cached = self._scans.get(stem)
        if cached is None:
            scan = self._folder.load(stem)
            self.put(scan)
            cached = scan.mesh, scan.confidence
        return cached


def own_hosts(port: int) -> frozenset[str]:
    """The ``Host`` headers that name a server on ``port`` of 127.0.0.1: ``127.0.0.1:PORT`` and
    ``localhost:PORT`` (for port 80 also without the port, as browsers and Flask's test client send it)."""
    names = (HOST, "localhost")
    return frozenset({f"{n}:{port}" for n in names} | (set(names) if port == 80 else set()))


def _request_origin() -> str | None:
    """The request's ``Origin``, else the scheme and host of its ``Referer`` (None: neither)."""
    origin = request.headers.get("Origin")
    if origin is not None:
        return origin
    referrer = urlsplit(request.referrer or "")
    return f"{referrer.scheme}://{referrer.netloc}" if referrer.netloc else None


def _open_folder(root: Path) -> ReviewFolder:
    """The review folder at ``root``; :class:`InputError` when it holds no segmented scans."""
    if not root.exists():
        raise InputError(f"{root}: no such folder")
    if not root.is_dir():
        raise InputError(f"{root}: not a folder")
    folder = ReviewFolder(root)
    if not folder.scans():
        raise InputError(f"{root}: no segmented scans (expected the output folder of toothseg segment)")
    return folder


def create_app(root: str | Path, port: int = 80) -> Flask:
    """The review app for the batch output folder ``root``, served on ``port`` of 127.0.0.1: a
    request that names another host gets 403, and so does a state-changing one from another origin."""
    root = Path(root).resolve()
    hosts = own_hosts(port)
    origins = frozenset(f"http://{h}" for h in hosts)
    folder = _open_folder(root)
    meshes = _Meshes(folder)
    save_lock = threading.Lock()  # the store's stale check and its write, one save at a time
    render_lock = threading.Lock()  # thumbnails one at a time (CPU; matplotlib)
    app = Flask(__name__)
    app.config["MAX_CONTENT_LENGTH"] = 256 << 20
    app.json.sort_keys = False

    @app.errorhandler(HTTPException)
    def http_error(e: HTTPException):
        if request.path.startswith("/api/"):
            return jsonify(error=e.description), e.code
        return e

    @app.before_request
    def same_origin_only() -> None:
        if request.host.lower() not in hosts:  # DNS rebinding: a foreign name resolved to 127.0.0.1
            abort(403, description=f"this server answers requests for http://{HOST}:{port}/ only, "
                                   f"not for host {request.host!r}")
        if request.method not in _SAFE_METHODS and _request_origin() not in origins:
            abort(403, description="a change must come from this server's own pages (Origin or Referer)")

    @app.errorhandler(EditError)
    def edit_error(e: EditError):
        return jsonify(error=str(e)), 400

    @app.errorhandler(ScanNotFound)
    def not_found(e: ScanNotFound):
        return jsonify(error=str(e.args[0]) if e.args else "no such scan"), 404

    @app.errorhandler(StaleError)
    def stale(e: StaleError):
        return jsonify(error=str(e)), 409

    def rows() -> list[dict]:
        return folder.scans()

    def row(stem: str) -> dict:
        for r in rows():
            if r["stem"] == stem:
                return r
        abort(404, description=f"no scan {stem!r}")

    @app.get("/")
    def index():
        scans = rows()
        return render_template("index.html", root=root, scans=scans,
                               n_flagged=sum(bool(s["needs_review"]) for s in scans),
                               n_reviewed=sum(bool(s["reviewed"]) for s in scans))

    @app.get("/scan/<stem>")
    def scan_page(stem: str):
        return render_template("scan.html", scan=row(_stem(stem)))

    @app.get("/thumb/<stem>.png")
    def thumbnail(stem: str):
        r = row(_stem(stem))
        if r.get("thumbnail"):
            path = (root / r["thumbnail"]).resolve()
            if not path.is_relative_to(root) or not path.is_file():
                abort(404)
            return send_file(path, mimetype="image/png")
        cached = root / CACHE / f"{stem}.png"
        source = root / f"{stem}.ply"
        with render_lock:
            if not cached.is_file() or (source.is_file() and cached.stat().st_mtime < source.stat().st_mtime):
                from ..render import render_occlusal

                scan = folder.load(stem)
                basis = np.eye(4)
                basis[:3, :3] = view_basis(scan.mesh, scan.labels)
                render_occlusal(scan.mesh.transformed(basis), scan.labels, cached)
        return send_file(cached, mimetype="image/png", max_age=0)

    @app.get("/api/scans")
    def api_scans():
        return jsonify(rows())

    @app.get("/api/scan/<stem>")
    def api_scan(stem: str):
        scan = folder.load(_stem(stem))
        meshes.put(scan)
        labels = np.asarray(scan.labels)
        conf = np.ones(len(labels)) if scan.confidence is None else np.asarray(scan.confidence)
        return jsonify(
            stem=scan.stem, jaw=scan.jaw, revision=scan.revision, needs_review=bool(scan.needs_review),
            scan_confidence=scan.scan_confidence, reviewed=scan.reviewed,
            n_vertices=scan.mesh.n_vertices, n_faces=scan.mesh.n_faces,
            vertices=_b64(scan.mesh.vertices.astype("<f4")), faces=_b64(scan.mesh.faces.astype("<i4")),
            labels=_b64(labels.astype(np.uint8)), confidence=_b64(np.round(np.clip(conf, 0, 1) * 255).astype(np.uint8)),
            view=view_basis(scan.mesh, labels).tolist(),
            palette=palette[: max(all_labels()) + 1].tolist(), names={str(l): _hover_name(l) for l in all_labels()},
        )

    @app.post("/api/scan/<stem>/edit")
    def api_edit(stem: str):
        body = _body()
        mesh, confidence = meshes.get(_stem(stem))
        labels, jaw = _labels(body, mesh.n_faces), _jaw(body)
        edit = body.get("edit")
        if not isinstance(edit, dict):
            _bad("edit: expected a JSON object such as {\"op\": \"renumber\", \"tooth\": 36, \"to\": 37}")
        start = time.perf_counter()
        new, new_jaw = apply_edit(mesh, labels, jaw, edit, confidence)
        faces = changed_faces(labels, new)
        return jsonify(faces=_b64(faces.astype("<i4")), labels=_b64(np.asarray(new)[faces].astype(np.uint8)),
                       jaw=new_jaw, seconds=round(time.perf_counter() - start, 4))

    @app.post("/api/scan/<stem>/save")
    def api_save(stem: str):
        body = _body()
        mesh, _ = meshes.get(_stem(stem))
        labels, jaw = _labels(body, mesh.n_faces), _jaw(body)
        revision, edits, who = body.get("revision"), body.get("edits", []), body.get("who", "")
        if not isinstance(revision, str):
            _bad("revision: expected the revision the edits started from (text)")
        if not isinstance(edits, list) or not all(isinstance(e, dict) for e in edits):
            _bad("edits: expected a list of edit objects")
        if not isinstance(who, str) or len(who) > 200:
            _bad("who: expected a name (text, at most 200 characters)")
        with save_lock:
            new_revision = folder.save(stem, labels, jaw, revision, edits, who=who)
        return jsonify(revision=new_revision)

    return app


def make_server(root: str | Path, port: int = 8765) -> BaseWSGIServer:
    """A threaded WSGI server of :func:`create_app` on 127.0.0.1 (``port`` 0: any free port)."""
    if not 0 <= port <= 65535:
        raise InputError(f"--port must be between 0 and 65535, not {port}")
    try:  # bound here: werkzeug would print its own message and exit
        sock = socket.create_server((HOST, port))
    except OSError as e:
        raise InputError(f"port {port}: {e.strerror or e} (give another with --port)") from None
    with sock:  # the server listens on a duplicate of it; the app knows the port it was given
        app = create_app(root, sock.getsockname()[1])
        return _wsgi_server(HOST, port, app, threaded=True, fd=sock.fileno())
