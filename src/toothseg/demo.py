"""``toothseg demo``: a synthetic upper arch written as a labelled PLY plus an occlusal picture."""

from __future__ import annotations

from pathlib import Path

from .io import write_ply
from .render import render_occlusal
from .synth import make_arch

__all__ = ["run_demo"]


def run_demo(out_dir: Path) -> list[Path]:
    """Generate a synthetic upper arch (~30k faces, seed 0); write ``demo_upper.ply`` (face
    labels) and ``demo_upper.png`` into ``out_dir``, both atomically. Returns the written paths."""
    out = Path(out_dir)
    arch = make_arch("upper", n_faces=30000, seed=0)
    ply = write_ply(out / "demo_upper.ply", arch.mesh, arch.labels)
    png = render_occlusal(arch.mesh, arch.labels, out / "demo_upper.png",
                          title=f"synthetic upper arch, seed 0, {arch.mesh.n_faces} faces")
    return [ply, png]
