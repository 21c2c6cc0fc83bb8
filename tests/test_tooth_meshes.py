"""``toothseg segment --tooth-meshes``: one mesh per tooth and one of the gingiva, listed in the outputs and
the summary; PLY by default, STL with ``--mesh-format stl``."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from toothseg.cli import main
from toothseg.io import read_scan, write_ply
from toothseg.mesh import Mesh
from toothseg.synth import make_arch


def test_tooth_meshes_written_listed_and_resumed(tmp_path: Path, capsys) -> None:
    arch = make_arch("upper", n_faces=6000, seed=8)
    write_ply(tmp_path / "in" / "P1_upper.ply", arch.mesh)
    out = tmp_path / "out"
    stale = write_ply(out / "P1_upper_teeth" / "P1_upper_48.ply", arch.mesh)  # a tooth an earlier run found
    assert main(["segment", str(tmp_path / "in"), "-o", str(out), "--tooth-meshes"]) == 0

    labelled = read_scan(out / "P1_upper.ply")
    teeth = sorted(int(t) for t in np.unique(labelled.face_labels) if t > 0)
    assert len(teeth) >= 8
    files = sorted((out / "P1_upper_teeth").iterdir())
    assert not stale.exists()
    assert [p.name for p in files] == sorted([*(f"P1_upper_{t}.ply" for t in teeth), "P1_upper_gingiva.ply"])
    for t in teeth:  # each file: exactly the faces of that tooth, in input coordinates
        part = read_scan(out / "P1_upper_teeth" / f"P1_upper_{t}.ply").mesh
        mine = labelled.face_labels == t
        assert part.n_faces == mine.sum()
        np.testing.assert_allclose(part.face_centroids, labelled.mesh.face_centroids[mine], atol=1e-5)

    with open(out / "summary.csv", newline="") as fh:
        (row,) = csv.DictReader(fh)
    assert set(row["outputs"].split("; ")) == {"P1_upper.ply", "P1_upper.json",
                                               *(f"P1_upper_teeth/P1_upper_{t}.ply" for t in teeth),
                                               "P1_upper_teeth/P1_upper_gingiva.ply"}
    assert "tooth_meshes=True" in row["settings"]
    capsys.readouterr()

    assert main(["segment", str(tmp_path / "in"), "-o", str(out), "--tooth-meshes"]) == 0  # resume knows them
    assert "1 done before" in capsys.readouterr().out


def test_tooth_meshes_in_stl_in_the_inputs_coordinates(tmp_path: Path) -> None:
    arch = make_arch("lower", n_faces=6000, seed=9)
    turned = Mesh(arch.mesh.vertices @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).T + 40.0,
                  arch.mesh.faces)
    scan = write_ply(tmp_path / "P2_lower.ply", turned)
    out = tmp_path / "out"
    assert main(["segment", str(scan), "-o", str(out), "--tooth-meshes", "--mesh-format", "stl"]) == 0
    labelled = read_scan(out / "P2_lower.ply")
    files = sorted(p.name for p in (out / "P2_lower_teeth").iterdir())
    teeth = sorted(int(t) for t in np.unique(labelled.face_labels) if t > 0)
    assert files == sorted([*(f"P2_lower_{t}.stl" for t in teeth), "P2_lower_gingiva.stl"])
    for name, mine in [("gingiva", labelled.face_labels == 0), (str(teeth[0]), labelled.face_labels == teeth[0])]:
        part = read_scan(out / "P2_lower_teeth" / f"P2_lower_{name}.stl").mesh
        assert part.n_faces == mine.sum()
        assert np.isclose(part.area, labelled.mesh.face_areas[mine].sum(), rtol=1e-4)
        used = np.unique(labelled.mesh.faces[mine])  # the same points: the input's coordinates
        np.testing.assert_allclose(part.vertices.mean(0), labelled.mesh.vertices[used].mean(0), atol=1e-3)
