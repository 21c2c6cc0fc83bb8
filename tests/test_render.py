"""Pictures: the four anatomical views, FDI colours, legend, low confidence, `segment --render`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from toothseg.cli import main
from toothseg.fdi import colors, left_sign
from toothseg.io import write_ply
from toothseg.render import LOW_CONFIDENCE, anatomical_views, render_occlusal, render_views
from toothseg.synth import make_arch

PANELS = 0.84  # the four views lie left of this fraction of the width; the legend right of it


@pytest.fixture(scope="module")
def arch():
    return make_arch("upper", n_faces=5000, seed=1)


def _rgb(path: Path) -> np.ndarray:
    img = imread(path)
    return img[..., :3].astype(np.float64)


def _matches(pixels: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    """Pixels that are a shaded (scaled) version of ``rgb``."""
    c = rgb / 255.0
    k = pixels @ c / (c @ c)
    return (np.linalg.norm(pixels - k[:, None] * c, axis=1) < 0.015) & (k > 0.3) & (k < 1.02)


def test_four_panels_tooth_colours_and_legend(arch, tmp_path) -> None:
    path = render_views(arch.mesh, arch.labels, np.ones(arch.mesh.n_faces), tmp_path / "a.png", "t", jaw="upper")
    img = _rgb(path)
    h, w, _ = img.shape
    panels = img[:, : int(PANELS * w)]
    ink = (panels < 0.97).any(axis=2)
    for quadrant in (ink[: h // 2, : ink.shape[1] // 2], ink[: h // 2, ink.shape[1] // 2:],
                     ink[h // 2:, : ink.shape[1] // 2], ink[h // 2:, ink.shape[1] // 2:]):
        assert quadrant.mean() > 0.03
    pix = panels.reshape(-1, 3)
    legend = img[:, int(PANELS * w):].reshape(-1, 3)
    for t in np.unique(arch.labels):
        assert _matches(pix, colors([t])[0]).sum() > 1500, t  # colours absent from the arch: < 600
        assert (np.abs(legend - colors([t])[0] / 255.0).max(axis=1) < 0.01).sum() > 20, t


def test_low_confidence_faces_are_darkened(arch, tmp_path) -> None:
    sure = np.ones(arch.mesh.n_faces)
    unsure = np.where(arch.labels == 11, LOW_CONFIDENCE / 2, 1.0)
    a = _rgb(render_views(arch.mesh, arch.labels, sure, tmp_path / "a.png", jaw="upper"))
    b = _rgb(render_views(arch.mesh, arch.labels, unsure, tmp_path / "b.png", jaw="upper"))
    w = int(PANELS * a.shape[1])
    tooth11 = colors([11])[0]
    assert _matches(b[:, :w].reshape(-1, 3), tooth11).sum() < 0.5 * _matches(a[:, :w].reshape(-1, 3), tooth11).sum()
    assert b[:, :w].mean() < a[:, :w].mean()


@pytest.mark.parametrize("jaw", ["upper", "lower"])
def test_views_look_from_the_named_side(jaw) -> None:
    views = {v.name: v for v in anatomical_views(jaw)}
    assert list(views) == ["occlusal", "frontal", "patient's right", "patient's left"]
    assert views["patient's left"].toward == (left_sign(jaw), 0.0, 0.0)
    assert views["frontal"].toward == (0.0, 1.0, 0.0)
    for v in views.values():
        b = v.basis
        np.testing.assert_allclose(b @ b.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(b) > 0
    # facing the patient, the patient's left is on the viewer's right in the frontal view
    assert views["frontal"].basis[0] @ np.array([left_sign(jaw), 0.0, 0.0]) > 0


def test_occlusal_picture_still_written(arch, tmp_path) -> None:
    path = render_occlusal(arch.mesh, arch.labels, tmp_path / "o.png", "occlusal")
    assert (_rgb(path) < 0.97).any(axis=2).mean() > 0.1


def test_segment_render_writes_png(arch, tmp_path) -> None:
    scan = write_ply(tmp_path / "scan_upper.ply", arch.mesh)
    assert main(["segment", str(scan), "-o", str(tmp_path / "out"), "--jaw", "upper", "--render"]) == 0
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["scan_upper.json", "scan_upper.ply", "scan_upper.png"]
    assert (_rgb(tmp_path / "out" / "scan_upper.png") < 0.97).any(axis=2).mean() > 0.05
