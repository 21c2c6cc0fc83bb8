"""``toothseg demo``: segment a synthetic arch end to end and show the result.

A procedural upper arch is written as a plain scan (``demo_out/demo_upper_scan.ply``, no labels),
segmented by the bundled model like any user's file (``demo_upper_scan.ply`` + ``.json`` and the
report page with its measurements, ``demo_upper_scan_report.html``, in ``demo_out/segmented/``), pictured (``demo_upper_segmented.png``, beside the ground truth's
``demo_upper_truth.png``) and scored against the generator's exact labels.
"""

from __future__ import annotations

from pathlib import Path

from .io import write_ply
from .metrics import evaluate
from .pipeline import Segmenter, segment_file
from .render import render_occlusal
from .synth import make_arch

__all__ = ["run_demo"]


def run_demo(out_dir: Path, n_faces: int = 30000, seed: int = 0) -> tuple[list[Path], dict]:
    """Write, segment, picture and score a synthetic upper arch; returns the files and the scores."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)  # an --out that cannot be a folder fails before the work
    arch = make_arch("upper", n_faces=n_faces, seed=seed)
    scan = write_ply(out / "demo_upper_scan.ply", arch.mesh)
    seg, written = segment_file(scan, out / "segmented", Segmenter(), report=True)
    scores = evaluate(arch.mesh, seg.labels, arch.labels)
    title = f"toothseg on a synthetic upper arch ({arch.mesh.n_faces} faces): {scores['accuracy']:.1%} area accuracy"
    pictures = [
        render_occlusal(arch.mesh, seg.labels, out / "demo_upper_segmented.png", title=title),
        render_occlusal(arch.mesh, arch.labels, out / "demo_upper_truth.png", title="ground truth"),
    ]
    return [scan, *written, *pictures], scores
