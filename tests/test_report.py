"""The per-scan report (toothseg.report, ``toothseg segment --report``, ``toothseg measure --report``):
one self-contained page with the picture, the odontogram, the measurement tables and the confidence;
a batch's index; drawn in headless Chromium."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from browser import Page

from toothseg.cli import main
from toothseg.io import write_ply
from toothseg.synth import make_arch


@pytest.fixture(scope="module")
def segmented(tmp_path_factory) -> Path:
    """A folder of two synthetic scans of one patient segmented with ``--report``."""
    root = tmp_path_factory.mktemp("report")
    for jaw, seed, missing in (("upper", 3, (24,)), ("lower", 4, ())):
        write_ply(root / "in" / f"P5_{jaw}.ply", make_arch(jaw, n_faces=6000, seed=seed, missing=missing).mesh)
    assert main(["segment", str(root / "in"), "-o", str(root / "out"), "--report"]) == 0
    return root / "out"


def test_segment_report_is_one_page_with_everything(segmented: Path) -> None:
    page = (segmented / "P5_upper_report.html").read_text()
    doc = json.loads((segmented / "P5_upper.json").read_text())
    teeth = doc["measurements"]["teeth"]
    assert len(teeth) >= 10 and {"mesiodistal_mm", "buccolingual_mm", "crown_height_mm"} <= set(teeth["11"])
    assert re.search(r'src="data:image/png;base64,[A-Za-z0-9+/]{1000,}', page)
    assert not re.search(r'(src|href)="(https?:)?//', page) and "<script" not in page  # nothing from the network
    assert page.count('class="absent"') == 16 - len(teeth)  # the odontogram: every position, present or not
    for fdi, m in teeth.items():
        assert f"<td>{fdi}</td><td class=num>{m['mesiodistal_mm']:.2f}</td>" in page
    assert "Numbering confidence" in page and "discrepancy" in page
    index = (segmented / "index.html").read_text()
    assert 'href="P5_upper_report.html"' in index and 'href="P5_lower_report.html"' in index
    assert "Bolton analysis: P5" in index
    bolton = (segmented / "bolton.csv").read_text().splitlines()
    assert [r.split(",")[:2] for r in bolton[1:]] == [["P5", "anterior"], ["P5", "overall"]]
    rows = (segmented / "teeth.csv").read_text().splitlines()
    assert len(rows) == 1 + sum(len(json.loads((segmented / f"P5_{j}.json").read_text())["measurements"]["teeth"])
                                for j in ("upper", "lower"))


def test_measure_report_from_labels(tmp_path: Path) -> None:
    a = make_arch("lower", n_faces=6000, seed=6, missing=(46,))
    scan = write_ply(tmp_path / "Q1_lower.ply", a.mesh, a.labels)
    assert main(["measure", str(scan), "-o", str(tmp_path / "out"), "--report"]) == 0
    page = (tmp_path / "out" / "Q1_lower_report.html").read_text()
    assert "Labels given" in page and 'title="46: not in the scan"' in page
    assert "<th style='text-align:left'>teeth absent (third molars not counted)</th><td class=num>46</td>" in page


def test_the_report_draws_in_chromium(browser, segmented: Path) -> None:
    page = Page(browser)
    page.call("Page.navigate", url=(segmented / "P5_upper_report.html").as_uri())
    assert page.until("document.readyState === 'complete' && document.querySelector('img').complete")
    assert page.js("document.querySelector('img').naturalWidth") > 800
    assert page.js("document.querySelectorAll('table.odonto td').length") == 16
    assert page.js("document.querySelector('img').getBoundingClientRect().width") > 500
    img = page.screenshot()
    assert len(np.unique(img.reshape(-1, 3) // 16, axis=0)) > 20  # the picture and the coloured odontogram drawn
    page.call("Page.navigate", url=(segmented / "index.html").as_uri())
    assert page.until("document.readyState === 'complete'")
    assert page.js("[...document.querySelectorAll('a')].map(a => a.getAttribute('href')).sort().join(' ')") == \
        "P5_lower_report.html P5_upper_report.html"
    assert page.errors() == []
    assert [u for u in page.requested() if not u.startswith(("file:", "data:", "about:"))] == []
