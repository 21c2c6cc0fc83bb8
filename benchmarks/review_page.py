"""The review page (``toothseg review``) in headless Chromium on one synthetic arch: load and edit
times, and the screenshot in docs/REVIEW.md (docs/review_page.png).

The arch is segmented by ``toothseg segment`` (or, with ``--truth``, given its exact labels and a
random confidence, to time scans too large to segment quickly here). The page is loaded, a tooth
clicked (its panel shows), a renumber and a brush stroke are sent through the page and undone;
the times are the page's own (fetch + decode + first frame; an edit's round trip, and the
server's share of it).

Run: ``nice .venv/bin/python benchmarks/review_page.py --out DIR [--faces 16000] [--truth]
[--screenshot docs/review_page.png]``. Needs /usr/bin/chromium. Software WebGL (SwiftShader)
draws every frame on the CPU, so the page's times here are an upper bound of a machine with a GPU.
"""

from __future__ import annotations

import argparse
import base64
import logging
import sys
import threading
import time
from pathlib import Path

import numpy as np

from toothseg.batch import SUMMARY, Row, write_summary
from toothseg.cli import main
from toothseg.io import write_ply, write_teeth3ds_json
from toothseg.review.app import make_server
from toothseg.synth import make_arch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from browser import CHROMIUM, DevTools, Page  # noqa: E402  (the tests' Chromium harness)

TOOTH = 16  # the tooth clicked, renumbered and brushed


def batch_folder(out: Path, faces: int, truth: bool) -> str:
    """``OUT/batch``, a batch output folder with one upper arch in it (kept from an earlier run
    unless the folder lacks it); returns its stem."""
    stem = f"synthetic_upper_{faces // 1000}k"
    if (out / "batch" / f"{stem}.json").is_file():
        return stem
    arch = make_arch("upper", n_faces=faces, seed=7)
    if not truth:
        scans = write_ply(out / "scans" / f"{stem}.ply", arch.mesh).parent
        assert main(["segment", str(scans), "-o", str(out / "batch")]) == 0
        return stem
    batch = out / "batch"
    confidence = np.random.default_rng(0).uniform(0.3, 1.0, arch.mesh.n_faces)
    write_ply(batch / f"{stem}.ply", arch.mesh, arch.labels, confidence)
    write_teeth3ds_json(batch / f"{stem}.json", arch.mesh, arch.labels, "upper", stem,
                        {"needs_review": False, "confidence": 1.0})
    teeth = tuple(int(t) for t in np.unique(arch.labels) if t)
    write_summary(batch / SUMMARY, {stem: Row(out / f"{stem}.ply", "ok", "upper", teeth, 1.0, False,
                                              outputs=(f"{stem}.ply", f"{stem}.json"))})
    return stem


def run(out: Path, faces: int, truth: bool, screenshot: Path | None) -> None:
    stem = batch_folder(out, faces, truth)
    logging.getLogger("werkzeug").setLevel(logging.WARNING)
    server = make_server(out / "batch", 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    browser = DevTools(CHROMIUM, out / "chromium-profile")
    try:
        page = Page(browser)
        start = time.perf_counter()
        page.call("Page.navigate", url=f"http://127.0.0.1:{server.port}/scan/{stem}")
        assert page.until("window.review && window.review.ready", seconds=300), "the page did not load"
        load = page.js("review.state.timings.load")
        print(f"{faces:,} faces: page ready in {time.perf_counter() - start:.2f} s (fetch {load['fetch']:.2f} s, "
              f"decode + upload + first frame {load['build']:.2f} s)")
        x, y = page.js(f"review.locate({TOOTH})")
        page.mouse("mousePressed", x, y)
        page.mouse("mouseReleased", x, y)
        assert page.until(f"review.state.selected === {TOOTH}", seconds=30)
        if screenshot is not None:
            time.sleep(1.0)
            png = page.call("Page.captureScreenshot", format="png")["data"]
            screenshot.write_bytes(base64.b64decode(png))
            print(f"{screenshot}: {screenshot.stat().st_size / 1000:.0f} KB")
        brushed = f"Array.from(review.view.facesInCircle({x}, {y}, 15))"
        for name, edit in [("renumber", f"{{op: 'renumber', tooth: {TOOTH}, to: 18}}"),
                           ("brush", f"{{op: 'brush', to: 0, faces: {brushed}}}")]:
            page.js(f"review.edit({edit}).then(() => review.undo())")
            t = page.js("review.state.timings.lastEdit")
            print(f"  {name}: {t['total']:.2f} s round trip, {t['server']:.3f} s of it in apply_edit")
        assert page.errors() == [], page.errors()
    finally:
        browser.close()
        server.shutdown()
        server.server_close()


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="scratch folder (the batch, Chromium's profile)")
    ap.add_argument("--faces", type=int, default=16000)
    ap.add_argument("--truth", action="store_true", help="the arch's exact labels instead of segmenting it")
    ap.add_argument("--screenshot", type=Path, default=None, help="write the page with a tooth selected here (PNG)")
    args = ap.parse_args()
    run(args.out, args.faces, args.truth, args.screenshot)
