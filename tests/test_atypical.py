"""Atypical dentitions made on the mesh (toothseg.synth.atypical): a missing tooth with its space kept,
an extraction case with its spaces closed; faces kept, labels exact, the other crowns moved rigidly."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg.io import read_scan
from toothseg.measure import measure
from toothseg.mesh import Mesh
from toothseg.orient import Frame, canonical_frame
from toothseg.synth import make_arch
from toothseg.synth.atypical import close_spaces, harmonic, new_folds, remove_crown

IDENTITY = Frame(np.eye(4), "intraoral")


@pytest.fixture(scope="module")
def arch():
    return make_arch("upper", n_faces=12000, seed=2)


def test_harmonic_keeps_the_fixed_and_averages_the_rest() -> None:
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0], [5, 5, 5]], dtype=float)
    f = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    mesh = Mesh(v, f)
    fixed = np.array([True, True, True, True, False])
    out = harmonic(mesh, np.ones(4, dtype=bool), fixed, v)
    np.testing.assert_array_equal(out[:4], v[:4])
    np.testing.assert_allclose(out[4], [1.0, 1.0, 0.0], atol=1e-6)  # the mean of its four neighbours


def test_a_missing_tooth_is_gingiva_at_its_margin_height(arch) -> None:
    mesh, labels = remove_crown(arch.mesh, arch.labels, 16)
    assert mesh.n_faces == arch.mesh.n_faces and 16 not in labels
    np.testing.assert_array_equal(labels[arch.labels != 16], arch.labels[arch.labels != 16])
    gone = np.unique(arch.mesh.faces[arch.labels == 16])
    assert mesh.vertices[gone, 2].max() < arch.mesh.vertices[gone, 2].max() - 3.0  # the crown is down
    kept = np.setdiff1d(np.arange(mesh.n_vertices), gone)
    np.testing.assert_array_equal(mesh.vertices[kept], arch.mesh.vertices[kept])
    assert new_folds(arch.mesh, mesh) == 0 and (mesh.face_areas > 0).all()


def test_an_extraction_case_closes_its_spaces(arch) -> None:
    mesh, labels = close_spaces(arch.mesh, arch.labels, (14, 24))
    assert mesh.n_faces == arch.mesh.n_faces and not np.isin(labels, [14, 24]).any()
    assert (mesh.face_areas > 0).all()
    before, after = measure(arch.mesh, arch.labels, "upper", IDENTITY), measure(mesh, labels, "upper", IDENTITY)
    for t in (11, 13, 23, 16, 26):  # every other crown moved as one piece: its widths unchanged
        assert after.teeth[t].mesiodistal_mm == pytest.approx(before.teeth[t].mesiodistal_mm, abs=0.05)
    for t in (16, 26, 17):  # behind the spaces: in place
        np.testing.assert_allclose(after.teeth[t].centroid, before.teeth[t].centroid, atol=1e-6)
    for t in (11, 13, 23):  # in front: moved back by about a premolar's length
        dy = before.teeth[t].centroid[1] - after.teeth[t].centroid[1]
        assert 5.0 < dy < 10.0, t
    kept = measure(*remove_crown(*remove_crown(arch.mesh, arch.labels, 14), 24), "upper", IDENTITY)
    opened = kept.arch.discrepancy_mm - before.arch.discrepancy_mm  # the two spaces, were they kept
    assert opened > 10.0
    # closed in y: what is left is the step between the canine and the wider premolar behind it
    assert after.arch.discrepancy_mm - before.arch.discrepancy_mm < 0.3 * opened


def test_closing_needs_a_posterior_tooth_on_each_side(arch) -> None:
    with pytest.raises(ValueError):
        close_spaces(arch.mesh, arch.labels, (12, 22))
    with pytest.raises(ValueError):
        close_spaces(arch.mesh, arch.labels, (14, 15))


def test_real_scans_keep_their_surface_unfolded(shared_data) -> None:
    """On a real scan a missing tooth's membrane has no fold, and closing two spaces folds under
    1 % of the faces (the squeezed seams)."""
    scan = read_scan(shared_data / "ios3d/001_upper.ply")
    mesh = canonical_frame(scan.mesh).apply(scan.mesh)
    for t in (16, 12, 13):
        assert new_folds(mesh, remove_crown(mesh, scan.face_labels, t)[0]) == 0, t
    assert new_folds(mesh, close_spaces(mesh, scan.face_labels, (14, 24))[0]) < 0.01 * mesh.n_faces
