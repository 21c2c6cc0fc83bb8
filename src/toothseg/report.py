"""The report of a segmented or labelled jaw: one self-contained HTML page an orthodontist reads.

:func:`report_html` lays out the picture (:func:`toothseg.render.views_png`, embedded), an odontogram
(each position present, absent or uncertain), the per-tooth measurements beside their norms, the arch
figures and the space analysis (:mod:`toothseg.measure`), Bolton's ratios where the other jaw is known,
and the numbering's confidence. :func:`index_html` is a batch's page of every report. Nothing is
fetched: no script, font or style from the network.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

import numpy as np

from .fdi import Jaw, colors
from .io.atomic import write_text_atomic
from .measure import ARCH_CURVE, BOLTON_NORMS, WIDTH_NORMS
from .mesh import Mesh
from .render import views_png

__all__ = ["UNCERTAIN", "REPORT_SUFFIX", "INDEX", "report_html", "write_report", "index_html"]

#: a tooth whose number's posterior is below this is drawn as uncertain in the odontogram
UNCERTAIN = 0.8
REPORT_SUFFIX = "_report.html"
INDEX = "index.html"

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.1em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: .5em 0; } td, th { border: 1px solid #ccc; padding: .25em .6em; }
th { background: #f3f3f3; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
.flag { color: #b00; font-weight: bold; } .ok { color: #070; } img { max-width: 100%; }
.odonto td { width: 2.6em; height: 2.2em; text-align: center; font-weight: bold; }
.odonto td.absent { background: #eee; color: #999; font-weight: normal; }
.odonto td.uncertain { outline: 3px dashed #b00; outline-offset: -4px; }
.legend span { display: inline-block; margin-right: 1.2em; } small { color: #666; }
"""


def _positions(jaw: Jaw) -> list[int]:
    """The jaw's 16 positions as drawn from the front, the patient's right on the viewer's left."""
    right, left = (1, 2) if jaw == "upper" else (4, 3)
    return [10 * right + k for k in range(8, 0, -1)] + [10 * left + k for k in range(1, 9)]


def _odontogram(jaw: Jaw, present: set[int], confidence: dict[str, float]) -> str:
    cells = []
    for t in _positions(jaw):
        if t not in present:
            cells.append(f'<td class="absent" title="{t}: not in the scan">{t}</td>')
            continue
        r, g, b = colors([t])[0]
        p = confidence.get(str(t))
        unsure = p is not None and p < UNCERTAIN
        tip = f"{t}: present" + ("" if p is None else f", number's probability {p:.2f}")
        cells.append(f'<td class="{"uncertain" if unsure else ""}" style="background: rgb({r},{g},{b})" '
                     f'title="{tip}">{t}</td>')
    legend = ('<p class="legend"><span>coloured: present</span><span>grey: not in the scan</span>'
              f'<span>dashed red: uncertain number (probability &lt; {UNCERTAIN:g}), needs review</span></p>')
    return f'<table class="odonto"><tr>{"".join(cells)}</tr></table>{legend}'


def _fmt(x: float | None, digits: int = 2) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def _teeth_table(jaw: Jaw, teeth: dict[str, dict], confidence: dict[str, float]) -> str:
    rows = []
    for fdi, m in teeth.items():
        norm = WIDTH_NORMS[jaw][int(fdi) % 10]
        p = confidence.get(fdi)
        rows.append(f"<tr><td>{fdi}</td><td class=num>{m['mesiodistal_mm']:.2f}</td><td class=num>{norm:.1f}</td>"
                    f"<td class=num>{m['mesiodistal_mm'] - norm:+.2f}</td><td class=num>{m['buccolingual_mm']:.2f}</td>"
                    f"<td class=num>{m['crown_height_mm']:.2f}</td><td class=num>{m['crown_area_mm2']:.1f}</td>"
                    f"<td class=num>{_fmt(p)}</td></tr>")
    head = ("<tr><th>FDI</th><th>mesiodistal mm</th><th>norm mm</th><th>difference mm</th><th>buccolingual mm</th>"
            "<th>crown height mm</th><th>crown area mm²</th><th>number's probability</th></tr>")
    return (f"<table>{head}{''.join(rows)}</table><small>Norms: mean mesiodistal crown widths of the permanent "
            "dentition, Ash &amp; Nelson, <i>Wheeler's Dental Anatomy, Physiology and Occlusion</i>, 8th ed. "
            "(2003).</small>")


def _arch_table(arch: dict) -> str:
    d = arch["discrepancy_mm"]
    reading = "" if d is None else (f' <span class="flag">crowding {-d:.1f} mm</span>' if d < 0
                                    else f' <span class="ok">spacing {d:.1f} mm</span>')
    rows = [("arch perimeter (space available), mm", _fmt(arch["perimeter_mm"])),
            ("sum of the widths between the first molars (space required), mm", _fmt(arch["space_required_mm"])),
            ("tooth-size–arch-length discrepancy, mm (negative = crowding)", _fmt(d) + reading),
            ("intercanine width (cusp tips), mm", _fmt(arch["intercanine_mm"])),
            ("intermolar width (first molars' mesiobuccal cusps), mm", _fmt(arch["intermolar_mm"])),
            ("sum of every crown's width, mm", _fmt(arch["tooth_width_sum_mm"])),
            ("teeth absent (third molars not counted)", " ".join(map(str, arch["missing"])) or "none")]
    body = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th><td class=num>{v}</td></tr>" for k, v in rows)
    return f"<table>{body}</table><small>Arch perimeter: {html.escape(ARCH_CURVE)}.</small>"


def _bolton_table(bolton: dict) -> str:
    rows = []
    for name, b in bolton.items():
        norm = f"{b['norm_percent']:.1f} ± {b['norm_sd']:.2f}"
        if "ratio_percent" not in b:
            rows.append(f"<tr><td>{name}</td><td colspan=2>— (absent: {' '.join(map(str, b['missing']))})</td>"
                        f"<td class=num>{norm}</td><td></td></tr>")
            continue
        off = abs(b["ratio_percent"] - b["norm_percent"]) > b["norm_sd"]
        rows.append(f"<tr><td>{name}</td><td class=num>{b['ratio_percent']:.1f}</td>"
                    f"<td class=num>{b['lower_sum_mm']:.1f} / {b['upper_sum_mm']:.1f}</td><td class=num>{norm}</td>"
                    f"<td class='{'flag' if off else ''}'>{b['excess_mm']:.1f} mm in the {b['excess_in']} jaw</td></tr>")
    head = "<tr><th>ratio</th><th>%</th><th>lower / upper sum mm</th><th>norm %</th><th>excess</th></tr>"
    return (f"<table>{head}{''.join(rows)}</table><small>Bolton (1958): anterior = lower 3–3 over upper 3–3, "
            f"overall = lower 6–6 over upper 6–6; norms {BOLTON_NORMS['anterior'][0]} ± "
            f"{BOLTON_NORMS['anterior'][1]} % and {BOLTON_NORMS['overall'][0]} ± {BOLTON_NORMS['overall'][1]} %; "
            "red: more than one standard deviation off.</small>")


def _confidence(review: dict | None) -> str:
    if not review:
        return "<p>Labels given (not segmented here): no numbering confidence.</p>"
    flag = ('<p class="flag">NEEDS REVIEW: a tooth may be misnumbered.</p>' if review.get("needs_review")
            else '<p class="ok">Not flagged for review.</p>')
    rows = [("probability that some tooth is misnumbered (doubt)", review.get("doubt")),
            ("probability of the whole numbering", review.get("confidence")),
            ("probability of the jaw", review.get("jaw_probability"))]
    body = "".join(f"<tr><th style='text-align:left'>{k}</th><td class=num>{_fmt(v, 3)}</td></tr>"
                   for k, v in rows if v is not None)
    return f"{flag}<table>{body}</table>"


def report_html(title: str, mesh: Mesh, labels: np.ndarray, jaw: Jaw, measurements: dict,
                confidence: np.ndarray | None = None, review: dict | None = None, bolton: dict | None = None) -> str:
    """The page of one jaw: ``mesh`` in its canonical frame with FDI ``labels`` (F,) and per-face
    ``confidence`` (or None), ``measurements`` as :meth:`toothseg.measure.Measurements.to_json` gives
    them, the numbering's ``review`` keys (:attr:`toothseg.pipeline.Segmentation.review`; None: labels
    given) and the patient's :func:`toothseg.measure.bolton` (None: the other jaw not known)."""
    png = base64.b64encode(views_png(mesh, labels, confidence, jaw=jaw)).decode("ascii")
    teeth = measurements["teeth"]
    per_tooth = (review or {}).get("tooth_confidence", {})
    parts = [f"<h1>{html.escape(title)}</h1>",
             f"<p>{jaw} jaw, {len(teeth)} teeth: {' '.join(teeth)}</p>",
             f'<img alt="the segmented scan: occlusal, frontal and side views" src="data:image/png;base64,{png}">',
             "<h2>Odontogram</h2>", _odontogram(jaw, {int(t) for t in teeth}, per_tooth),
             "<h2>Numbering confidence</h2>", _confidence(review),
             "<h2>Teeth</h2>", _teeth_table(jaw, teeth, per_tooth),
             "<h2>Arch and space analysis</h2>", _arch_table(measurements["arch"])]
    if bolton:
        parts += ["<h2>Bolton analysis</h2>", _bolton_table(bolton)]
    return _page(title, "\n".join(parts))


def _page(title: str, body: str) -> str:
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n<title>{html.escape(title)}</title>\n'
            f"<style>{_STYLE}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n")


def write_report(path: str | Path, *args, **kwargs) -> Path:
    """:func:`report_html` written atomically to ``path``; returns the path."""
    write_text_atomic(path, report_html(*args, **kwargs))
    return Path(path)


def index_html(entries: list[dict], bolton: dict[str, dict] | None = None) -> str:
    """A batch's page: one row per scan (``stem``, ``report`` (its file name), ``jaw``, ``teeth``,
    ``needs_review``, ``discrepancy_mm``), then the Bolton ratios per patient (``bolton``: patient →
    :func:`toothseg.measure.bolton`)."""
    rows = []
    for e in sorted(entries, key=lambda e: (not e.get("needs_review"), e["stem"])):
        review = '<span class="flag">needs review</span>' if e.get("needs_review") else ""
        rows.append(f"<tr><td><a href=\"{html.escape(e['report'])}\">{html.escape(e['stem'])}</a></td>"
                    f"<td>{e['jaw']}</td><td class=num>{len(e['teeth'])}</td>"
                    f"<td class=num>{_fmt(e.get('discrepancy_mm'), 1)}</td><td>{review}</td></tr>")
    head = "<tr><th>scan</th><th>jaw</th><th>teeth</th><th>discrepancy mm</th><th></th></tr>"
    body = [f"<h1>toothseg reports ({len(entries)} scans)</h1>", f"<table>{head}{''.join(rows)}</table>"]
    for patient, b in sorted((bolton or {}).items()):
        body += [f"<h2>Bolton analysis: {html.escape(patient)}</h2>", _bolton_table(b)]
    return _page("toothseg reports", "\n".join(body))
