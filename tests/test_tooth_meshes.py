"""``toothseg segment --tooth-meshes``: one mesh per tooth, listed in the outputs and the summary."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from toothseg.cli import main
from toothseg.io import read_scan, write_ply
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
    assert [p.name for p in files] == sorted(f"P1_upper_{t}.ply" for t in teeth)
    for t in teeth:  # each file: exactly the faces of that tooth, in input coordinates
        part = read_scan(out / "P1_upper_teeth" / f"P1_upper_{t}.ply").mesh
        mine = labelled.face_labels == t
        assert part.n_faces == mine.sum()
        np.testing.assert_allclose(part.face_centroids, labelled.mesh.face_centroids[mine], atol=1e-5)

    with open(out / "summary.csv", newline="") as fh:
        (row,) = csv.DictReader(fh)
    assert set(row["outputs"].split("; ")) == {"P1_upper.ply", "P1_upper.json",
                                               *(f"P1_upper_teeth/P1_upper_{t}.ply" for t in teeth)}
    assert "tooth_meshes=True" in row["settings"]
    capsys.readouterr()

    assert main(["segment", str(tmp_path / "in"), "-o", str(out), "--tooth-meshes"]) == 0  # resume knows them
    assert "1 done before" in capsys.readouterr().out
