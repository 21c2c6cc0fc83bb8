"""Orthodontic measurements of a labelled jaw (toothseg.measure, toothseg measure): widths on crowns of
known size, the space analysis on synthetic arches, Bolton's ratios, pose and stray labels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toothseg.cli import main
from toothseg.io import write_ply
from toothseg.measure import BOLTON_NORMS, WIDTH_NORMS, bolton, chain_order, measure
from toothseg.mesh import Mesh
from toothseg.orient import Frame
from toothseg.synth import make_arch
from toothseg.synth.teeth import SIZES


def _box(centre: np.ndarray, size: tuple[float, float, float], turn: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed box (vertices, faces) of ``size`` (along the turned x, y and z), its base at z = 0."""
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (0.0, 1.0)]) * size
    c, s = np.cos(turn), np.sin(turn)
    v = corners @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T + centre
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return v, np.array([t for a, b, c_, d in quads for t in ((a, b, c_), (a, c_, d))])


def _boxes(teeth: dict[int, tuple[float, float, float]], gap: float = 0.0, radius: float = 25.0) -> tuple[Mesh, np.ndarray]:
    """Box crowns of the given sizes in arch order along a circle of ``radius`` (mm), each turned to the
    circle's tangent, ``gap`` mm apart along it, with a flat floor of gingiva below them."""
    verts, faces, labels = [], [], []
    order = chain_order(list(teeth))
    lengths = np.array([teeth[t][0] for t in order])
    s = np.concatenate([[0.0], np.cumsum(lengths[:-1] / 2 + lengths[1:] / 2 + gap)])
    s -= s[len(s) // 2] if len(s) % 2 else 0.5 * (s[len(s) // 2 - 1] + s[len(s) // 2])
    for t, arc in zip(order, s):
        a = arc / radius
        v, f = _box(np.array([radius * np.sin(a), radius * np.cos(a), 0.0]), teeth[t], -a)
        faces.append(f + sum(len(x) for x in verts))
        verts.append(v)
        labels += [t] * len(f)
    floor = np.array([[-40, -40, -0.5], [40, -40, -0.5], [40, 40, -0.5], [-40, 40, -0.5]], float)
    faces.append(np.array([[0, 1, 2], [0, 2, 3]]) + sum(len(x) for x in verts))
    verts.append(floor)
    return Mesh(np.concatenate(verts), np.concatenate(faces)), np.array(labels + [0, 0])


IDENTITY = Frame(np.eye(4), "intraoral")


def test_widths_height_and_area_of_box_crowns() -> None:
    sizes = {16: (10.0, 11.0, 7.0), 15: (6.5, 9.0, 7.5), 14: (7.0, 9.0, 8.0), 13: (7.5, 8.0, 10.0), 12: (6.5, 6.0, 9.0),
             11: (8.5, 7.0, 10.5), 21: (8.6, 7.1, 10.4), 22: (6.4, 6.0, 9.0), 23: (7.6, 8.0, 10.0), 24: (7.1, 9.0, 8.0),
             25: (6.6, 9.0, 7.5), 26: (10.2, 11.0, 7.0)}
    mesh, labels = _boxes(sizes, radius=30.0)
    m = measure(mesh, labels, "upper", IDENTITY)
    assert sorted(m.teeth) == sorted(sizes)
    for t, (md, bl, h) in sizes.items():
        got = m.teeth[t]
        assert got.mesiodistal_mm == pytest.approx(md, abs=0.02), t
        assert got.buccolingual_mm == pytest.approx(bl, abs=0.02) and got.crown_height_mm == pytest.approx(h)
        assert got.crown_area_mm2 == pytest.approx(2 * (md * bl + bl * h + md * h))
        angle = [abs(np.arctan2(p[0], p[1])) for p in (got.mesial_contact, got.distal_contact)]
        assert angle[0] < angle[1]  # the mesial contact is the one toward the midline
    arch = m.arch
    assert arch.missing == [17, 27] and arch.space_required_mm == pytest.approx(sum(
        sizes[t][0] for t in sizes if t % 10 < 6), abs=0.1)
    # straight crowns touching on a 30 mm circle: the curve through their contacts is what they need,
    # within the chords' sagitta
    assert arch.discrepancy_mm == pytest.approx(0.0, abs=1.0)


@pytest.mark.parametrize("gap", [0.5, 1.0])
def test_spaces_between_the_crowns_are_spacing(gap: float) -> None:
    sizes = {k: (7.0, 7.0, 8.0) for k in (16, 15, 14, 13, 12, 11, 21, 22, 23, 24, 25, 26)}
    touching, spaced = (measure(*_boxes(sizes, gap=g), "upper", IDENTITY).arch.discrepancy_mm for g in (0.0, gap))
    assert spaced - touching == pytest.approx(11 * gap, rel=0.15)  # 11 spaces between 6 and 6


def test_synthetic_arches_contact_and_a_space_kept() -> None:
    for jaw, gone in (("upper", (14, 24)), ("lower", (35,))):
        whole = measure(*(lambda a: (a.mesh, a.labels))(make_arch(jaw, n_faces=12000, seed=4)), jaw)
        assert abs(whole.arch.discrepancy_mm) < 2.5  # teeth in contact (or up to 0.2 mm apart)
        for t, w in whole.widths().items():  # near the generator's sizes (randomised by a few per cent)
            assert 0.85 * SIZES[jaw][t % 10][0] < w < 1.2 * SIZES[jaw][t % 10][0], t
        a = make_arch(jaw, n_faces=12000, seed=4, missing=gone)
        spaced = measure(a.mesh, a.labels, jaw)
        assert spaced.arch.missing == sorted(gone)
        need = sum(SIZES[jaw][t % 10][0] for t in gone)
        assert 0.8 * need < spaced.arch.discrepancy_mm < 1.25 * need  # the missing teeth's space
        assert spaced.arch.intercanine_mm == pytest.approx(whole.arch.intercanine_mm, abs=1.0)


def test_any_pose_and_a_stray_face_give_the_same_widths() -> None:
    a = make_arch("lower", n_faces=12000, seed=5)
    ref = measure(a.mesh, a.labels, "lower")
    rot = Rotation.from_euler("xyz", [30, -50, 120], degrees=True).as_matrix()
    moved = Mesh(a.mesh.vertices @ rot.T + [5.0, -80.0, 12.0], a.mesh.faces)
    labels = a.labels.copy()
    labels[np.flatnonzero(a.labels == 0)[0]] = 36  # one gingiva face far from the tooth labelled 36
    got = measure(moved, labels)
    assert got.arch.jaw == "lower"
    for t, w in ref.widths().items():
        assert got.teeth[t].mesiodistal_mm == pytest.approx(w, abs=0.05), t
    np.testing.assert_allclose(got.teeth[31].centroid, ref.teeth[31].centroid @ rot.T + [5.0, -80.0, 12.0], atol=0.05)
    assert got.arch.intermolar_mm == pytest.approx(ref.arch.intermolar_mm, abs=0.05)


def test_bolton_ratios_excess_and_absent_teeth() -> None:
    up = {10 * q + k: WIDTH_NORMS["upper"][k] for q in (1, 2) for k in range(1, 8)}
    lo = {10 * q + k: WIDTH_NORMS["lower"][k] for q in (3, 4) for k in range(1, 8)}
    b = bolton(up, lo)
    su, sl = 2 * sum(WIDTH_NORMS["upper"][k] for k in (1, 2, 3)), 2 * sum(WIDTH_NORMS["lower"][k] for k in (1, 2, 3))
    assert b["anterior"]["ratio_percent"] == pytest.approx(100 * sl / su, abs=0.01)
    norm = BOLTON_NORMS["anterior"][0]
    if 100 * sl / su > norm:
        assert b["anterior"]["excess_in"] == "lower"
        assert b["anterior"]["excess_mm"] == pytest.approx(sl - norm * su / 100, abs=0.01)
    big = bolton(up, {t: w * 1.1 for t, w in lo.items()})
    assert big["overall"]["excess_in"] == "lower" and big["overall"]["ratio_percent"] > b["overall"]["ratio_percent"]
    small = bolton(up, {t: w * 0.85 for t, w in lo.items()})
    assert small["overall"]["excess_in"] == "upper" and small["overall"]["excess_mm"] > 0
    gone = bolton({t: w for t, w in up.items() if t != 12}, lo)
    assert gone["anterior"]["missing"] == [12] and "ratio_percent" not in gone["anterior"]


def test_cli_measure_pairs_the_jaws(tmp_path: Path, capsys) -> None:
    for jaw, seed in (("upper", 1), ("lower", 2)):
        a = make_arch(jaw, n_faces=6000, seed=seed)
        write_ply(tmp_path / f"P7_{jaw}.ply", a.mesh, a.labels)
    out = tmp_path / "out"
    assert main(["measure", str(tmp_path / "P7_upper.ply"), str(tmp_path / "P7_lower.ply"), "-o", str(out)]) == 0
    doc = json.loads((out / "P7_upper_measurements.json").read_text())
    assert doc["jaw"] == "upper" and set(doc["measurements"]["teeth"]) >= {"11", "16", "21", "26"}
    assert 60 < doc["bolton"]["overall"]["ratio_percent"] < 120
    rows = (out / "teeth.csv").read_text().splitlines()
    assert rows[0].startswith("scan,jaw,fdi,mesiodistal_mm") and len(rows) == 1 + 28
    assert (out / "bolton.csv").read_text().count("P7,") == 2


def test_cli_measure_refuses_a_mesh_without_labels(tmp_path: Path, capsys) -> None:
    a = make_arch("upper", n_faces=4000, seed=1)
    scan = write_ply(tmp_path / "bare.ply", a.mesh)
    assert main(["measure", str(scan), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no tooth labels" in err[0]


def test_natural_spline_is_scipys() -> None:
    from scipy.interpolate import CubicSpline

    from toothseg.measure import natural_spline

    rng = np.random.default_rng(4)
    s = np.cumsum(rng.uniform(2, 9, size=13))
    pts = rng.normal(size=(13, 2)) * 10
    at = np.linspace(s[0], s[-1], 400)
    np.testing.assert_allclose(natural_spline(s, pts, at), CubicSpline(s, pts, bc_type="natural")(at), atol=1e-9)
