"""The review web app (``toothseg review``): its API through Flask's test client, and the page
in headless Chromium on a batch folder of 20 segmented scans, one of them with a planted
numbering error that the test corrects through the page (click, renumber, brush, undo, save).

The batch: three synthetic arches (3,000 faces, fixed seeds) segmented by ``toothseg segment``,
copied under 20 names with their summary rows (segmenting 20 would take minutes here); in
``scan00`` the most distal tooth of quadrant 1 is renumbered one position up, and the scan flagged.
"""

from __future__ import annotations

import base64
import json
import shutil
import socket
import threading
import urllib.error
import urllib.request
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from toothseg.batch import SUMMARY, read_summary, write_summary
from toothseg.cli import main
from toothseg.errors import InputError
from toothseg.io import read_scan, write_ply, write_teeth3ds_json
from toothseg.review.app import HOST, create_app, make_server
from toothseg.review.edits import apply_edit
from toothseg.review.store import ReviewFolder
from toothseg.synth import make_arch

from browser import Page

N_SCANS = 20
SOURCES = [("upper", 1), ("lower", 2), ("upper", 3)]  # (jaw, seed) of the arches segmented
PLANTED = "scan00"
_TEETH3DS_KEYS = ("id_patient", "jaw", "labels", "instances", "face_labels")


@dataclass(frozen=True)
class Batch:
    out: Path  # the batch folder (never changed by a test: tests copy it)
    truth: dict[str, np.ndarray]  # stem -> the synthetic arch's exact labels
    auto: np.ndarray  # PLANTED's labels as segmented
    wrong: int  # the number planted on PLANTED ...
    right: int  # ... in place of this one


@pytest.fixture(scope="module")
def batch(tmp_path_factory) -> Batch:
    d = tmp_path_factory.mktemp("review")
    scans, seg = d / "scans", d / "seg"
    truth = {}
    for k, (jaw, seed) in enumerate(SOURCES):
        arch = make_arch(jaw, n_faces=3000, seed=seed)
        write_ply(scans / f"src{k}.ply", arch.mesh)  # a plain scan: no labels
        truth[f"src{k}"] = arch.labels
    assert main(["segment", str(scans), "-o", str(seg)]) == 0
    rows = {Path(f).stem: row for f, row in read_summary(seg / SUMMARY).items()}

    out = d / "out"
    out.mkdir()
    summary, truths = {}, {}
    for i in range(N_SCANS):
        src, stem = f"src{i % len(SOURCES)}", f"scan{i:02d}"
        for ext in (".ply", ".json"):
            shutil.copy(seg / f"{src}{ext}", out / f"{stem}{ext}")
        summary[stem] = replace(rows[src], path=scans / f"{stem}.ply", outputs=(f"{stem}.ply", f"{stem}.json"),
                                needs_review=False)  # only PLANTED is flagged (below), whatever the segmenter said
        truths[stem] = truth[src]

    scan = ReviewFolder(out).load(PLANTED)
    auto = np.asarray(scan.labels)
    right = int(max(t for t in np.unique(auto) if t // 10 == 1))
    wrong = right + 1
    planted = np.where(auto == right, wrong, auto)
    doc = json.loads((out / f"{PLANTED}.json").read_text())
    write_ply(out / f"{PLANTED}.ply", scan.mesh, planted, scan.confidence)
    write_teeth3ds_json(out / f"{PLANTED}.json", scan.mesh, planted, scan.jaw, doc["id_patient"],
                        {k: v for k, v in doc.items() if k not in _TEETH3DS_KEYS} | {"needs_review": True})
    summary[PLANTED] = replace(summary[PLANTED], needs_review=True,
                               teeth=tuple(sorted(int(t) for t in np.unique(planted) if t)))
    write_summary(out / SUMMARY, summary)
    return Batch(out, truths, auto, wrong, right)


@pytest.fixture
def folder(batch, tmp_path) -> Path:
    """A fresh copy of the batch folder for one test."""
    return Path(shutil.copytree(batch.out, tmp_path / "out"))


@pytest.fixture
def client(folder):
    """The app's test client; its requests come from the app's own page (Host ``localhost``, Origin)."""
    c = create_app(folder).test_client()
    c.environ_base["HTTP_ORIGIN"] = "http://localhost"
    return c


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.asarray(a).astype(dtype).tobytes()).decode()


def _array(text: str, dtype: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype=dtype)


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _evaluate(pred: Path, gt: Path, capsys) -> dict:
    capsys.readouterr()
    assert main(["evaluate", str(pred), str(gt), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


# --- the API ---------------------------------------------------------------------------------------

def test_start_page_lists_every_scan_flagged_first_without_javascript(client) -> None:
    r = client.get("/")
    assert r.status_code == 200 and r.mimetype == "text/html"
    page = r.get_data(as_text=True)
    assert "<script" not in page  # the list is all in the HTML
    stems = [s.split('"')[0] for s in page.split('<td class="stem"><a href="/scan/')[1:]]
    assert stems[0] == PLANTED and sorted(stems) == [f"scan{i:02d}" for i in range(N_SCANS)]
    assert '<tr class="flagged">' in page and "1 flagged for review" in page
    rows = client.get("/api/scans").get_json()
    assert len(rows) == N_SCANS and rows[0]["stem"] == PLANTED and rows[0]["needs_review"]


def test_a_folder_of_one_result_without_a_summary(batch, tmp_path) -> None:
    for ext in (".ply", ".json"):
        shutil.copy(batch.out / f"scan01{ext}", tmp_path / f"one{ext}")
    client = create_app(tmp_path).test_client()
    assert [s["stem"] for s in client.get("/api/scans").get_json()] == ["one"]
    assert '<a href="/scan/one">one</a>' in client.get("/").get_data(as_text=True)
    assert client.get("/api/scan/one").status_code == 200


def test_thumbnail_is_rendered_once_into_the_cache(client, folder) -> None:
    r = client.get("/thumb/scan01.png")
    assert r.status_code == 200 and r.data[:8] == b"\x89PNG\r\n\x1a\n"
    cached = folder / ".review" / "scan01.png"
    stamp = cached.stat().st_mtime_ns
    assert client.get("/thumb/scan01.png").data == r.data and cached.stat().st_mtime_ns == stamp


def test_scan_api_gives_the_mesh_labels_and_revision(client, folder, batch) -> None:
    d = client.get(f"/api/scan/{PLANTED}").get_json()
    scan = read_scan(folder / f"{PLANTED}.ply")
    np.testing.assert_allclose(_array(d["vertices"], "<f4").reshape(-1, 3), scan.mesh.vertices, atol=1e-4)
    np.testing.assert_array_equal(_array(d["faces"], "<i4").reshape(-1, 3), scan.mesh.faces)
    np.testing.assert_array_equal(_array(d["labels"], "u1"), scan.face_labels)
    assert (scan.face_labels == batch.wrong).any() and not (scan.face_labels == batch.right).any()
    assert len(_array(d["confidence"], "u1")) == d["n_faces"] == scan.mesh.n_faces
    assert d["jaw"] == "upper" and isinstance(d["revision"], str) and d["needs_review"] is True
    view = np.asarray(d["view"])
    np.testing.assert_allclose(view @ view.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(view) > 0  # a rotation: the page never shows a mirror image
    assert d["names"]["16"] == "FDI 16: upper right first molar" and d["palette"][0] == [230, 160, 160]


def test_edit_answers_the_changed_faces_and_changes_no_file(client, folder, batch) -> None:
    before = _files(folder)
    labels = read_scan(folder / f"{PLANTED}.ply").face_labels
    edit = {"op": "renumber", "tooth": batch.wrong, "to": batch.right}
    r = client.post(f"/api/scan/{PLANTED}/edit", json={"labels": _b64(labels, "u1"), "jaw": "upper", "edit": edit})
    assert r.status_code == 200, r.get_json()
    d = r.get_json()
    np.testing.assert_array_equal(_array(d["faces"], "<i4"), np.flatnonzero(labels == batch.wrong))
    assert (_array(d["labels"], "u1") == batch.right).all() and d["jaw"] == "upper"
    jaw = client.post(f"/api/scan/{PLANTED}/edit", json={"labels": _b64(labels, "u1"), "jaw": "upper",
                                                        "edit": {"op": "jaw", "to": "lower"}}).get_json()
    assert jaw["jaw"] == "lower" and len(_array(jaw["faces"], "<i4")) == (labels > 0).sum()
    assert _files(folder) == before


def _edit_body(n_faces: int, **change) -> dict:
    """A valid edit body with ``change``: None drops a key, a callable is given the face count."""
    body = {"labels": _b64(np.zeros(n_faces), "u1"), "jaw": "upper", "edit": {"op": "jaw", "to": "lower"}}
    body |= {k: v(n_faces) if callable(v) else v for k, v in change.items()}
    return {k: v for k, v in body.items() if v is not None}


N = 1 << 40  # a face id far out of range


@pytest.mark.parametrize("change,message", [
    ({"labels": None}, "labels"),
    ({"labels": "not base64!"}, "labels: not base64"),
    ({"labels": _b64(np.zeros(7), "u1")}, "labels: 7 labels for"),
    ({"labels": lambda n: _b64(np.full(n, 88), "u1")}, "labels: values"),
    ({"jaw": "middle"}, "jaw"),
    ({"edit": None}, "edit: expected a JSON object"),
    ({"edit": [1, 2]}, "edit: expected a JSON object"),
    ({"edit": {"op": "paint"}}, "unknown edit op"),
    ({"edit": {"op": "renumber", "tooth": 11}}, "'to'"),
    ({"edit": {"op": "brush", "faces": [N], "to": 0}}, "out of range"),
    ({"edit": {"op": "brush", "faces": [10 ** 30], "to": 0}}, "out of range"),
    ({"edit": {"op": "brush", "faces": [-1], "to": 0}}, "out of range"),
    ({"edit": lambda n: {"op": "brush", "faces": [n], "to": 0}}, "out of range"),
    ({"edit": {"op": "brush", "faces": ["1"], "to": 0}}, "integer"),
    ({"edit": {"op": "brush", "faces": [0], "to": 99}}, "99"),
], ids=["no labels", "labels not base64", "labels too few", "labels not FDI", "bad jaw", "no edit",
        "edit a list", "unknown op", "missing key", "huge face id", "giant face id", "negative face id",
        "face id = faces", "face id text", "brush to 99"])
def test_malformed_edit_is_400_with_its_reason(client, folder, change: dict, message: str) -> None:
    before = _files(folder)
    body = _edit_body(read_scan(folder / f"{PLANTED}.ply").mesh.n_faces, **change)
    r = client.post(f"/api/scan/{PLANTED}/edit", json=body)
    assert r.status_code == 400 and message in r.get_json()["error"], r.get_json()
    assert _files(folder) == before


@pytest.mark.parametrize("data", ["{", "[1, 2]", "null", ""], ids=["truncated", "a list", "null", "empty"])
def test_body_that_is_not_a_json_object_is_400(client, data: str) -> None:
    for action in ("edit", "save"):
        r = client.post(f"/api/scan/{PLANTED}/{action}", data=data, content_type="application/json")
        assert r.status_code == 400 and "JSON object" in r.get_json()["error"]


@pytest.mark.parametrize("url", [
    "/scan/nope", "/api/scan/nope", "/thumb/nope.png", "/scan/..%2F..%2Fetc%2Fpasswd",
    "/api/scan/..%2F..%2Fetc%2Fpasswd", "/api/scan/%2Fetc%2Fpasswd", "/thumb/..%2Fsummary.png",
    "/api/scan/.review", "/static/..%2Fapp.py", "/static/../app.py", "/static/%2e%2e/store.py",
    "/../../etc/passwd", "/scan/scan01.ply",
])
def test_unknown_scan_or_path_outside_is_404(client, url: str) -> None:
    r = client.get(url)
    assert r.status_code == 404, url
    if url.startswith("/api/"):
        assert "error" in r.get_json()


def test_edit_and_save_of_an_unknown_scan_are_404(client) -> None:
    for action in ("edit", "save"):
        r = client.post(f"/api/scan/..%2Fscan01/{action}", json={})
        assert r.status_code == 404
        r = client.post(f"/api/scan/nope/{action}", json=_edit_body(10))
        assert r.status_code == 404 and "error" in r.get_json()


def test_save_writes_the_labels_and_refuses_a_stale_revision(client, folder, batch) -> None:
    d = client.get(f"/api/scan/{PLANTED}").get_json()
    labels = _array(d["labels"], "u1")
    fixed = np.where(labels == batch.wrong, batch.right, labels)
    edits = [{"op": "renumber", "tooth": batch.wrong, "to": batch.right}]
    body = {"labels": _b64(fixed, "u1"), "jaw": "upper", "revision": d["revision"], "edits": edits, "who": "test"}
    r = client.post(f"/api/scan/{PLANTED}/save", json=body)
    assert r.status_code == 200, r.get_json()
    revision = r.get_json()["revision"]
    assert revision != d["revision"] and client.get(f"/api/scan/{PLANTED}").get_json()["revision"] == revision
    np.testing.assert_array_equal(read_scan(folder / f"{PLANTED}.ply").face_labels, fixed)
    assert next(s for s in client.get("/api/scans").get_json() if s["stem"] == PLANTED)["reviewed"]
    measured = json.loads((folder / f"{PLANTED}.json").read_text())["measurements"]  # measured again
    assert sorted(map(int, measured["teeth"])) == sorted(int(t) for t in np.unique(fixed) if t)

    after = _files(folder)  # a second tab, opened before that save, saves: refused, nothing written
    r = client.post(f"/api/scan/{PLANTED}/save", json=body | {"labels": _b64(labels, "u1")})
    assert r.status_code == 409 and r.get_json()["error"]
    assert _files(folder) == after


@pytest.mark.parametrize("change,message", [
    ({"revision": None}, "revision"), ({"revision": 3}, "revision"), ({"edits": {"op": "x"}}, "edits"),
    ({"edits": [1]}, "edits"), ({"who": ["me"]}, "who"), ({"who": "x" * 201}, "who"), ({"jaw": "upper "}, "jaw"),
])
def test_malformed_save_is_400_and_writes_nothing(client, folder, change: dict, message: str) -> None:
    d = client.get(f"/api/scan/{PLANTED}").get_json()
    before = _files(folder)
    body = {"labels": d["labels"], "jaw": "upper", "revision": d["revision"], "edits": [], "who": ""} | change
    r = client.post(f"/api/scan/{PLANTED}/save", json={k: v for k, v in body.items() if v is not None})
    assert r.status_code == 400 and message in r.get_json()["error"]
    assert _files(folder) == before


@pytest.mark.parametrize("headers", [
    {"Origin": "http://attacker.example"}, {"Origin": "null"}, {"Origin": "http://localhost:8765"},
    {"Origin": "https://localhost"}, {"Origin": None}, {"Origin": None, "Referer": "http://attacker.example/x"},
    {"Origin": None, "Referer": "http://localhost.attacker.example/scan/scan00"},
], ids=["foreign", "null", "other port", "https", "none", "foreign referer", "look-alike referer"])
def test_a_save_or_edit_from_another_origin_is_403_and_changes_nothing(client, folder, headers: dict) -> None:
    d = client.get(f"/api/scan/{PLANTED}").get_json()
    before = _files(folder)
    body = {"labels": d["labels"], "jaw": "upper", "revision": d["revision"], "edits": [], "who": "x"}  # a valid save
    environ = {"HTTP_" + k.upper(): v for k, v in headers.items() if v is not None}
    for k in [k for k, v in headers.items() if v is None]:  # no such header at all
        client.environ_base.pop("HTTP_" + k.upper(), None)
    for action, payload in (("save", body), ("edit", _edit_body(d["n_faces"]))):
        r = client.post(f"/api/scan/{PLANTED}/{action}", json=payload, environ_overrides=environ)
        assert r.status_code == 403 and "own pages" in r.get_json()["error"], action
    assert _files(folder) == before and client.get(f"/api/scan/{PLANTED}").get_json()["revision"] == d["revision"]


def test_a_save_with_the_servers_own_referer_and_no_origin_is_accepted(client, folder) -> None:
    d = client.get(f"/api/scan/{PLANTED}").get_json()
    del client.environ_base["HTTP_ORIGIN"]
    body = {"labels": d["labels"], "jaw": "upper", "revision": d["revision"], "edits": [], "who": "x"}
    r = client.post(f"/api/scan/{PLANTED}/save", json=body, headers={"Referer": f"http://localhost/scan/{PLANTED}"})
    assert r.status_code == 200 and r.get_json()["revision"] != d["revision"]
    assert ReviewFolder(folder).load(PLANTED).reviewed


def test_a_request_for_another_host_is_403(folder) -> None:
    server = make_server(folder, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    port = server.port

    def status(host: str, path: str = "/api/scans") -> int:
        req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", headers={"Host": host})
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                return r.status
        except urllib.error.HTTPError as e:
            return e.code

    try:  # DNS rebinding: a foreign name that resolves to 127.0.0.1 is still a foreign Host
        for host in ("attacker.example", f"attacker.example:{port}", f"127.0.0.1:{port + 1}", "127.0.0.1", "localhost"):
            assert status(host) == 403 and status(host, f"/scan/{PLANTED}") == 403, host
        assert status(f"127.0.0.1:{port}") == 200 and status(f"localhost:{port}") == 200
        assert status(f"LocalHost:{port}", f"/scan/{PLANTED}") == 200
    finally:
        server.shutdown()
        server.server_close()


def test_server_listens_on_localhost_only(folder) -> None:
    server = make_server(folder, 0)
    try:
        assert server.host == HOST == "127.0.0.1" and server.server_address[0] == "127.0.0.1"
        threading.Thread(target=server.serve_forever, daemon=True).start()
        with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/api/scans", timeout=30) as r:
            assert len(json.load(r)) == N_SCANS
    finally:
        server.shutdown()
        server.server_close()


def test_a_port_in_use_is_one_input_error(folder) -> None:
    with socket.socket() as taken:
        taken.bind((HOST, 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(InputError, match=f"port {port}: .*give another with --port"):
            make_server(folder, port)


@pytest.mark.parametrize("browser_flag", [True, False])
def test_cli_prints_the_address_and_opens_the_browser_unless_told(folder, capsys, monkeypatch, browser_flag) -> None:
    import webbrowser

    from werkzeug.serving import BaseWSGIServer

    opened = []
    monkeypatch.setattr(webbrowser, "open", opened.append)
    monkeypatch.setattr(BaseWSGIServer, "serve_forever", lambda self: None)
    assert main(["review", str(folder), "--port", "0"] + ([] if browser_flag else ["--no-browser"])) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"reviewing {folder} at http://127.0.0.1:") and line.endswith("/ (Ctrl-C to stop)")
    assert opened == ([line.split(" at ")[1].split()[0]] if browser_flag else [])


# --- the page in headless Chromium ---------------------------------------------------------------

@pytest.fixture(scope="module")
def served(batch, tmp_path_factory):
    """(URL, folder): the app on a copy of the batch, on a free port, in a thread."""
    folder = Path(shutil.copytree(batch.out, tmp_path_factory.mktemp("served") / "out"))
    server = make_server(folder, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.port}", folder
    server.shutdown()
    server.server_close()


def _text(page: Page, element_id: str) -> str:
    return page.js(f"document.getElementById('{element_id}').textContent")


def _key(page: Page, key: str, modifiers: int) -> None:
    """A key press with modifiers (2 = Ctrl, 8 = Shift)."""
    code = f"Key{key.upper()}"
    for kind in ("keyDown", "keyUp"):
        page.call("Input.dispatchKeyEvent", type=kind, key=key, code=code, modifiers=modifiers,
                  windowsVirtualKeyCode=ord(key.upper()))


def test_review_in_the_browser_renumber_brush_undo_save_stale(browser, served, batch, tmp_path, capsys) -> None:
    url, folder = served
    page = Page(browser)
    page.call("Page.navigate", url=url + "/")
    assert page.until("document.readyState === 'complete'")
    stems = page.js("[...document.querySelectorAll('td.stem a')].map(a => a.textContent)")
    assert stems[0] == PLANTED and sorted(stems) == [f"scan{i:02d}" for i in range(N_SCANS)]
    page.js("document.querySelector('td.stem a').click()")  # the flagged scan, first in the list
    assert page.until("window.review && window.review.ready", seconds=60), _text(page, "status")
    assert page.js("location.pathname") == f"/scan/{PLANTED}"

    img = page.screenshot()[:, :850]  # the canvas, left of the side panel
    assert img.std() > 20 and len(np.unique(img.reshape(-1, 3) // 8, axis=0)) > 100  # drawn and shaded

    x, y = page.js(f"review.locate({batch.wrong})")  # a real click on the wrongly numbered tooth
    page.mouse("mousePressed", x, y)
    page.mouse("mouseReleased", x, y)
    assert page.until(f"review.state.selected === {batch.wrong}", seconds=10)
    assert _text(page, "tooth-name").startswith(f"FDI {batch.wrong}: upper right")
    page.js(f"document.getElementById('renumber-to').value = '{batch.right}';"
            "document.getElementById('renumber').click()")
    assert page.until("review.state.undo.length === 1", seconds=30), _text(page, "status")

    page.js("document.querySelector('[data-mode=brush]').click(); document.getElementById('brush-gingiva').click()")
    before_brush = page.js("review.labelsBase64()")
    x, y = page.js("review.locate(21)")  # paint across the tooth's border: gingiva
    page.mouse("mousePressed", x, y)
    for k in range(1, 9):
        page.mouse("mouseMoved", x + 4 * k, y + 2 * k)
    page.mouse("mouseReleased", x + 32, y + 16)
    assert page.until("review.state.undo.length === 2", seconds=30), _text(page, "status")
    after_brush = page.js("review.labelsBase64()")
    assert after_brush != before_brush

    _key(page, "z", 2)  # Ctrl-Z, then Ctrl-Shift-Z
    assert page.until("review.state.undo.length === 1", seconds=10)
    assert page.js("review.labelsBase64()") == before_brush
    _key(page, "z", 2 | 8)
    assert page.until("review.state.undo.length === 2", seconds=10)
    assert page.js("review.labelsBase64()") == after_brush

    edits = page.js("JSON.stringify(review.state.undo.map(c => c.edit))")
    loaded = page.js("review.state.revision")
    page.js("document.getElementById('who').value = 'tester'; document.getElementById('save').click()")
    assert page.until("document.getElementById('status').textContent === 'saved'", seconds=30), _text(page, "status")
    assert [u for u in page.requested() if not u.startswith((url, "data:"))] == []
    saved_bytes = _files(folder)  # as a second tab opened before that save would: an edit, a save
    page.js(f"review.state.revision = '{loaded}'; review.edit({{op: 'jaw', to: 'lower'}})"
            ".then(() => review.save('other tab')).catch(() => {{}})")
    assert page.until("!document.getElementById('stale').hidden", seconds=30)
    assert "saved by someone else" in _text(page, "stale") and "not saved" in _text(page, "stale")
    assert _files(folder) == saved_bytes  # the stale save changed nothing
    page.js("review.undo()")  # back to what was saved (no unsaved changes to warn about)
    assert page.errors() == ["Failed to load resource: the server responded with a status of 409 (CONFLICT)"]

    # the saved files are the planted labels with the page's two edits, as the library applies them
    edits = json.loads(edits)
    assert edits[0] == {"op": "renumber", "tooth": batch.wrong, "to": batch.right}
    assert edits[1]["op"] == "brush" and edits[1]["to"] == 0 and len(edits[1]["faces"]) > 10
    original = ReviewFolder(batch.out).load(PLANTED)  # the planted scan as the batch holds it
    expected, jaw = original.labels, original.jaw
    for e in edits:
        expected, jaw = apply_edit(original.mesh, expected, jaw, e, original.confidence)
    saved = folder / f"{PLANTED}.ply"
    np.testing.assert_array_equal(read_scan(saved).face_labels, expected)
    doc = json.loads((folder / f"{PLANTED}.json").read_text())
    np.testing.assert_array_equal(doc["face_labels"], expected)
    want = write_ply(tmp_path / "expected.ply", original.mesh, expected)
    score = _evaluate(saved, want, capsys)
    assert score["accuracy"] == 1.0 and score["identification_rate"] == 1.0

    truth = write_ply(tmp_path / "truth.ply", original.mesh, batch.truth[PLANTED])
    planted = _evaluate(batch.out / f"{PLANTED}.ply", truth, capsys)
    fixed = _evaluate(saved, truth, capsys)
    assert not planted["per_tooth"][str(batch.right)]["identified"]
    assert fixed["per_tooth"][str(batch.right)]["identified"]

    page.call("Page.navigate", url=url + "/")
    assert page.until("document.readyState === 'complete'")
    row = f"[...document.querySelectorAll('tbody tr')].find(r => r.textContent.includes('{PLANTED}'))"
    assert "reviewed" in page.js(f"{row}.className")


def test_the_page_writes_each_tooths_number_on_it_and_the_button_hides_them(browser, served) -> None:
    url, folder = served
    stem = "scan01"  # a scan no other test changes
    teeth = sorted(int(t) for t in np.unique(ReviewFolder(folder).load(stem).labels) if t)
    page = Page(browser)
    page.call("Page.navigate", url=f"{url}/scan/{stem}")
    assert page.until("window.review && window.review.ready", seconds=60), _text(page, "status")
    shown = "[...document.querySelectorAll('#numbers .fdi')].filter(s => !s.hidden)"
    numbers = page.js(f"{shown}.map(s => Number(s.textContent))")
    assert numbers == teeth  # the occlusal view: every tooth's number, once
    # each number lies on its own tooth: the face under the label's centre carries it
    under = page.js(f"""(() => {{ const v = document.getElementById('gl').getBoundingClientRect();
        return {shown}.map(s => {{ const r = s.getBoundingClientRect();
            const f = review.view.faceAt(r.left + r.width / 2 - v.left, r.top + r.height / 2 - v.top);
            return f >= 0 ? review.state.labels[f] : -1; }}); }})()""")
    assert sum(u == t for u, t in zip(under, teeth)) >= len(teeth) - 1, (under, teeth)
    assert page.js("document.getElementById('show-numbers').classList.contains('on')")

    page.js("document.getElementById('show-numbers').click()")  # the toggle: off, then on again
    assert page.js("document.querySelectorAll('#numbers .fdi').length") == 0
    assert not page.js("document.getElementById('show-numbers').classList.contains('on')")
    page.js("document.getElementById('show-numbers').click()")
    assert page.js(f"{shown}.length") == len(teeth)

    last = max(t for t in teeth if t // 10 == teeth[0] // 10)  # an edit renumbers the label on the page too
    page.js(f"review.edit({{op: 'renumber', tooth: {last}, to: {last + 1}}})")
    assert page.until(f"{shown}.some(s => s.textContent === '{last + 1}')", seconds=30), _text(page, "status")
    assert sorted(page.js(f"{shown}.map(s => Number(s.textContent))")) == sorted({*teeth, last + 1} - {last})
    page.js("review.view.rotate(0, 400)")  # turned over, looking at the teeth from behind: no numbers
    assert page.until(f"{shown}.length === 0", seconds=10)
    assert page.errors() == []
