"""Procedural arches: geometry valid as a scan, labels exact and in the canonical frame."""

from __future__ import annotations

import numpy as np
import pytest

from toothseg.cli import main
from toothseg.errors import InputError
from toothseg.fdi import is_left, jaw_labels, left_sign, tooth_type
from toothseg.io import read_scan
from toothseg.render import render_occlusal
from toothseg.synth import make_arch


@pytest.fixture(scope="module", params=["upper", "lower"])
def arch(request):
    return make_arch(request.param, n_faces=12000, seed=1)


@pytest.fixture(scope="module", params=["upper", "lower"])
def cast(request):
    return make_arch(request.param, n_faces=12000, seed=2, base=True)


def _check_surface(a, closed: bool) -> None:
    m = a.mesh
    assert m.face_components.max() == 0, "one connected component"
    assert m.face_areas.min() > 1e-6, "no degenerate faces"
    efc = m.edge_face_count
    assert efc.max() <= 2, "manifold edges"
    assert (efc == 1).any() != closed
    assert len(a.labels) == m.n_faces and a.labels.dtype == np.int64


def test_open_scan_is_a_valid_height_field(arch):
    _check_surface(arch, closed=False)
    # every face seen from +z: the xy projection is injective, so the surface cannot self-intersect
    assert (arch.mesh.face_normals[:, 2] > 0).all()


def test_cast_is_closed_with_flat_bottom(cast):
    _check_surface(cast, closed=True)
    m = cast.mesh
    assert np.allclose(m.vector_area, 0.0, atol=1e-6 * m.area)
    volume = np.einsum("ij,ij->i", m.triangles[:, 0], m._cross).sum() / 6.0
    assert volume > 0, "outward-facing"
    zmin = m.vertices[:, 2].min()
    bottom = m.face_centroids[:, 2] < zmin + 1e-9
    assert np.allclose(m.face_normals[bottom], [0, 0, -1])
    assert m.face_areas[bottom].sum() > 0.3 * m.face_areas[m.face_normals[:, 2] > 0].sum()
    assert (cast.labels[bottom] == 0).all()


@pytest.mark.parametrize("n", [5000, 50000])
@pytest.mark.parametrize("jaw", ["upper", "lower"])
@pytest.mark.parametrize("base", [False, True])
def test_face_count_honoured(jaw, n, base):
    assert abs(make_arch(jaw, n_faces=n, seed=3, base=base).mesh.n_faces - n) <= 0.1 * n


def test_deterministic_per_seed():
    a, b, c = (make_arch("lower", n_faces=6000, seed=s, crowding=0.5, noise=0.02, bubbles=3) for s in (4, 4, 5))
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.faces, b.mesh.faces)
    assert np.array_equal(a.labels, b.labels)
    assert not np.array_equal(a.mesh.vertices, c.mesh.vertices)


def test_labels_valid_and_teeth_present(arch):
    present = set(np.unique(arch.labels).tolist())
    expected = {t for t in jaw_labels(arch.jaw) if t % 10 <= 7}
    assert present == {0} | expected
    assert arch.teeth == tuple(sorted(expected))


def test_missing_teeth_and_third_molars():
    jaw = "upper"
    a = make_arch(jaw, n_faces=8000, seed=6, missing=(16, 25, 11))
    got = set(np.unique(a.labels).tolist()) - {0}
    assert got == {t for t in jaw_labels(jaw) if t % 10 <= 7} - {16, 25, 11}
    b = make_arch("lower", n_faces=8000, seed=6, third_molars=True, missing=(48,))
    got = set(np.unique(b.labels).tolist()) - {0}
    assert got == set(jaw_labels("lower")) - {48}
    # the options leave the rest of the arch where it was
    ref = make_arch(jaw, n_faces=8000, seed=6)
    for t in (13, 22, 27):  # teeth whose neighbours are all there
        ca, cr = (np.average(x.mesh.face_centroids[x.labels == t], axis=0, weights=x.mesh.face_areas[x.labels == t])
                  for x in (a, ref))
        assert np.linalg.norm(ca - cr) < 0.3


def test_canonical_frame(arch):
    c = arch.mesh.face_centroids
    lab = arch.labels
    teeth = np.unique(lab[lab > 0])
    cent = {int(t): c[lab == t].mean(0) for t in teeth}
    for t, p in cent.items():
        assert (p[0] * left_sign(arch.jaw) > 0) == bool(is_left(t)), f"tooth {t} on the wrong side"
    incisor_y = min(p[1] for t, p in cent.items() if t % 10 == 1)
    assert all(p[1] < incisor_y for t, p in cent.items() if t % 10 >= 3), "incisors at +y"
    g = lab == 0
    assert abs(0.5 * (arch.mesh.vertices[:, 0].min() + arch.mesh.vertices[:, 0].max())) < 1e-9
    for t in teeth:  # crown tips above the gingiva
        assert c[lab == t, 2].max() > np.percentile(c[g, 2], 90)
    width = abs(cent[10 * (2 if arch.jaw == "upper" else 3) + 6][0] - cent[10 * (1 if arch.jaw == "upper" else 4) + 6][0])
    assert 35.0 < width < 60.0, "first-molar width in mm"


def test_tooth_boundaries_are_concave(arch):
    m, lab = arch.mesh, arch.labels
    fa = m.face_adjacency
    la, lb = lab[fa[:, 0]], lab[fa[:, 1]]
    margin = (la != lb) & ((la == 0) | (lb == 0))
    assert margin.sum() > 100
    assert (~m.face_adjacency_convex[margin]).mean() > 0.8


def test_contact_makes_teeth_touch():
    def tooth_tooth_edges(a) -> int:
        fa = a.mesh.face_adjacency
        la, lb = a.labels[fa[:, 0]], a.labels[fa[:, 1]]
        return int(((la != lb) & (la > 0) & (lb > 0)).sum())

    loose = make_arch("lower", n_faces=20000, seed=7)
    tight = make_arch("lower", n_faces=20000, seed=7, contact=1.0)
    assert tooth_tooth_edges(tight) > 2 * max(tooth_tooth_edges(loose), 10)


def test_variations_stay_valid():
    plain = make_arch("upper", n_faces=10000, seed=8)
    a = make_arch("upper", n_faces=10000, seed=8, crowding=1.0, noise=0.03, bubbles=20, attachments=6,
                  third_molars=True, third_molar_eruption=0.3)
    _check_surface(a, closed=False)
    assert (a.mesh.face_normals[:, 2] > 0).all()
    teeth_area = a.mesh.face_areas[a.labels > 0].sum()
    assert teeth_area > plain.mesh.face_areas[plain.labels > 0].sum()
    erupted = make_arch("upper", n_faces=10000, seed=8, third_molars=True)
    zmax = lambda arch, t: arch.mesh.face_centroids[arch.labels == t, 2].max()  # noqa: E731
    assert zmax(a, 18) < zmax(erupted, 18) - 2.0, "partially erupted third molar sits lower"


@pytest.mark.parametrize("kw", [dict(jaw="middle"), dict(missing=(31,)), dict(crowding=2.0), dict(n_faces=10)])
def test_bad_parameters(kw):
    with pytest.raises(InputError):
        make_arch(**kw)


def test_cli_and_render(tmp_path):
    out = tmp_path / "a.ply"
    assert main(["synth", str(out), "--jaw", "lower", "--faces", "6000", "--seed", "9", "--missing", "36,41",
                 "--png", str(tmp_path / "a.png")]) == 0
    scan = read_scan(out)
    ref = make_arch("lower", n_faces=6000, seed=9, missing=(36, 41))
    assert np.array_equal(scan.face_labels, ref.labels)
    assert np.allclose(scan.mesh.vertices, ref.mesh.vertices, atol=1e-4)
    assert (tmp_path / "a.png").stat().st_size > 10000
    assert main(["synth", str(out), "--missing", "x"]) == 2
    p = render_occlusal(ref.mesh, ref.labels, tmp_path / "b.png", title="t")
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(tooth_type(np.unique(scan.face_labels)).tolist()) == set(range(0, 8))


def test_full_resolution_scan():
    a = make_arch("upper", n_faces=250000, seed=10, third_molars=True)
    assert abs(a.mesh.n_faces - 250000) <= 25000
    assert a.mesh.edge_face_count.max() <= 2
    assert (a.mesh.face_normals[:, 2] > 0).all()
    assert set(np.unique(a.labels).tolist()) == {0} | set(jaw_labels("upper"))
