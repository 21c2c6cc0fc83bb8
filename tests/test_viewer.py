"""Interactive HTML viewer: one trace per label, hover text, self-contained, drawn by headless
Chromium (driven over the DevTools protocol on a pipe, stdlib only), `segment --viewer`."""

from __future__ import annotations

import base64
import json
import re
import time

import numpy as np
import pytest

from toothseg.cli import main
from toothseg.fdi import colors
from toothseg.io import read_scan, write_ply
from toothseg.pipeline import segment_file
from toothseg.synth import make_arch
from toothseg.viewer import label_name, viewer_html, write_viewer

from browser import Page

_DTYPES = {"f4": np.float32, "f8": np.float64, "i1": np.int8, "u1": np.uint8, "i2": np.int16,
           "u2": np.uint16, "i4": np.int32, "u4": np.uint32}


@pytest.fixture(scope="module")
def arch():
    return make_arch("upper", n_faces=5000, seed=2)


@pytest.fixture(scope="module")
def confidence(arch) -> np.ndarray:
    return np.random.default_rng(0).uniform(0.2, 1.0, arch.mesh.n_faces)


def _traces(page: str) -> list[dict]:
    """The traces that the page hands to ``Plotly.newPlot``, typed arrays decoded."""
    start = page.index("Plotly.newPlot(")
    start = page.index("[", start)
    data, _ = json.JSONDecoder().raw_decode(page, start)

    def decode(v):
        if isinstance(v, dict) and set(v) == {"dtype", "bdata"}:
            return np.frombuffer(base64.b64decode(v["bdata"]), dtype=_DTYPES[v["dtype"]])
        return v

    return [{k: decode(v) for k, v in t.items()} for t in data]


def test_one_trace_per_label_with_its_colour_and_faces(arch, confidence) -> None:
    traces = _traces(viewer_html(arch.mesh, arch.labels, confidence, "t"))
    present = np.unique(arch.labels)
    assert [t["name"] for t in traces] == [label_name(l) for l in present]
    assert traces[0]["name"] == "gingiva" and "11" in [t["name"] for t in traces]
    for label, t in zip(present, traces):
        assert t["type"] == "mesh3d" and t["showlegend"] is True
        r, g, b = colors([label])[0]
        assert t["color"] == f"rgb({r},{g},{b})"
        assert len(t["i"]) == (arch.labels == label).sum()  # every face, none decimated
        xyz = np.stack([t["x"], t["y"], t["z"]], axis=1)
        mine = arch.mesh.faces[arch.labels == label]
        np.testing.assert_allclose(np.sort(xyz, axis=0), np.sort(arch.mesh.vertices[np.unique(mine)], axis=0),
                                   atol=1e-4)
        assert ((t["customdata"] >= 0.2 - 1e-6) & (t["customdata"] <= 1.0 + 1e-6)).all()


def test_hover_text_names_the_label_and_confidence(arch) -> None:
    sure = np.full(arch.mesh.n_faces, 0.75)
    traces = {t["name"]: t for t in _traces(viewer_html(arch.mesh, arch.labels, sure))}
    expected = "FDI 11: upper right central incisor<br>confidence %{customdata:.2f}<extra></extra>"
    assert traces["11"]["hovertemplate"] == expected
    assert traces["gingiva"]["hovertemplate"].startswith("gingiva<br>confidence ")
    np.testing.assert_allclose(traces["26"]["customdata"], 0.75, atol=1e-6)  # mean of equal faces


def test_page_is_self_contained(arch, confidence, tmp_path) -> None:
    path = write_viewer(tmp_path / "v.html", arch.mesh, arch.labels, confidence, "scan <1> & co")
    page = path.read_text(encoding="utf-8")
    assert path.name == "v.html" and not list(tmp_path.glob(".*.part"))
    assert "<title>scan &lt;1&gt; &amp; co</title>" in page
    assert not re.search(r"<script[^>]+src=", page)  # plotly.js is inline, nothing to fetch
    assert not re.search(r"<link[^>]+href=[\"']?https?:", page)
    assert len(re.findall(r"<script", page)) >= 2 and "Plotly.newPlot(" in page
    assert path.stat().st_size < 6_000_000


def test_large_mesh_is_decimated_for_display_and_says_so(arch, confidence) -> None:
    page = viewer_html(arch.mesh, arch.labels, confidence, "big", max_faces=2000)
    traces = _traces(page)
    shown = sum(len(t["i"]) for t in traces)
    assert shown < arch.mesh.n_faces * 0.6
    assert [t["name"] for t in traces] == [label_name(l) for l in np.unique(arch.labels)]  # every tooth kept
    assert f"display decimated: {shown:,} of {arch.mesh.n_faces:,} faces" in page
    assert "<title>big (display decimated" in page


def test_wrong_lengths_are_refused(arch) -> None:
    with pytest.raises(ValueError, match="one label and one confidence per face"):
        viewer_html(arch.mesh, arch.labels[:-1], np.ones(arch.mesh.n_faces))


# --- headless Chromium ---------------------------------------------------------------------------

def _tooth_pixels(img: np.ndarray, label: int) -> np.ndarray:
    """(N, 2) x, y of pixels that are a shade of ``label``'s colour (plotly lights the mesh)."""
    c = colors([label])[0].astype(np.float64)
    px = img.reshape(-1, 3).astype(np.float64)
    k = px @ c / (c @ c)
    near = (np.linalg.norm(px - k[:, None] * c, axis=1) < 12) & (k > 0.5) & (k < 1.3)
    ys, xs = np.divmod(np.flatnonzero(near), img.shape[1])
    return np.stack([xs, ys], axis=1)


def test_chromium_draws_hovers_and_toggles(browser, arch, confidence, tmp_path) -> None:
    path = write_viewer(tmp_path / "scan.html", arch.mesh, arch.labels, confidence, "synthetic upper")
    page = Page(browser)
    page.call("Page.navigate", url=path.as_uri())
    assert page.until("document.readyState === 'complete' && !!document.querySelector('.gl-container canvas')")
    gd = "document.querySelector('.js-plotly-plot')"
    assert page.js(f"{gd}._fullData.map(t => t.name).join(' ')") == " ".join(
        label_name(l) for l in np.unique(arch.labels))

    deadline = time.monotonic() + 30
    while len(_tooth_pixels(img := page.screenshot(), 11)) < 200 and time.monotonic() < deadline:
        time.sleep(0.5)  # WebGL draws in a later animation frame
    plot = img[60:, :1000]  # left of the legend, below the title
    assert (plot.min(axis=2) < 235).mean() > 0.15  # a good part of the plot area is drawn
    assert len(np.unique(plot.reshape(-1, 3) // 8, axis=0)) > 200  # shaded, many colours
    for label in (0, 11, 16, 21, 26):
        assert len(_tooth_pixels(plot, label)) > 100, f"{label_name(label)} not drawn"

    x, y = np.median(_tooth_pixels(img, 11), axis=0)
    page.mouse("mouseMoved", float(x), float(y))
    hover = page.until("(document.querySelector('.hovertext') || {}).textContent", seconds=15)
    assert hover and hover.startswith("FDI 11: upper right central incisor") and re.search(r"confidence 0\.\d\d", hover)
    page.mouse("mouseMoved", 5.0, 890.0)

    box = page.js(f"(() => {{ const t = [...{gd}.querySelectorAll('.legend .traces')]"
                  ".find(e => e.textContent === '11').querySelector('.legendtoggle').getBoundingClientRect();"
                  " return [t.x + t.width / 2, t.y + t.height / 2]; })()")
    page.mouse("mousePressed", *box)
    page.mouse("mouseReleased", *box)
    assert page.until(f"{gd}._fullData.find(t => t.name === '11').visible === 'legendonly'", seconds=10)
    deadline = time.monotonic() + 10
    while len(_tooth_pixels(img := page.screenshot(), 11)[:, 0] < 1000) > 20 and time.monotonic() < deadline:
        time.sleep(0.3)
    assert (_tooth_pixels(img, 11)[:, 0] < 1000).sum() < 20  # hidden in the plot (its legend swatch stays)
    assert len(_tooth_pixels(img[60:, :1000], 21)) > 100  # the others still drawn

    assert page.errors() == []
    assert [u for u in page.requested() if not u.startswith(("file:", "data:", "blob:", "about:"))] == []


# --- segment --viewer ----------------------------------------------------------------------------

def test_segment_viewer_writes_html(arch, tmp_path) -> None:
    scan = write_ply(tmp_path / "scan_upper.ply", arch.mesh)
    assert main(["segment", str(scan), "-o", str(tmp_path / "out"), "--jaw", "upper", "--viewer"]) == 0
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["scan_upper.html", "scan_upper.json", "scan_upper.ply"]
    page = (tmp_path / "out" / "scan_upper.html").read_text(encoding="utf-8")
    assert "<title>scan_upper: upper jaw, " in page
    labels = read_scan(tmp_path / "out" / "scan_upper.ply").face_labels
    assert [t["name"] for t in _traces(page)] == [label_name(l) for l in np.unique(labels)]


def test_segment_file_leaves_nothing_when_the_viewer_fails(arch, tmp_path, monkeypatch) -> None:
    from toothseg import viewer
    from toothseg.orient import canonical_frame
    from toothseg.pipeline import Segmentation

    class Known:  # the synthetic labels as the result, so no model needs to run
        def segment(self, mesh, jaw, progress):
            return Segmentation(arch.labels, np.ones(mesh.n_faces), "upper", canonical_frame(mesh), mesh.n_faces)

    def broken(*args, **kwargs):
        raise OSError("disk full")

    scan = write_ply(tmp_path / "scan_upper.ply", arch.mesh)
    seg, written = segment_file(scan, tmp_path / "ok", Known(), viewer=True)
    assert [p.name for p in written] == ["scan_upper.ply", "scan_upper.json", "scan_upper.html"]
    monkeypatch.setattr(viewer, "write_viewer", broken)
    with pytest.raises(OSError, match="disk full"):
        segment_file(scan, tmp_path / "out", Known(), viewer=True)
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []
