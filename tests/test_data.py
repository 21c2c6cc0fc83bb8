"""The shared real scans load exactly as the manifest says; splits keep patients together."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

from toothseg.data import SharedDataset, read_manifest
from toothseg.io import write_mesh, read_scan


def test_every_shared_scan_matches_manifest(shared_data: Path) -> None:
    ds = SharedDataset(shared_data)
    with open(shared_data / "manifest.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))  # the count comes from the manifest: the shared data grows
    assert len(ds) == len(rows) > 0
    assert [e.file for e in ds.entries] == [r["file"] for r in rows]
    on_disk = {p.relative_to(shared_data).as_posix() for p in shared_data.rglob("*.ply")}
    assert on_disk == {r["file"] for r in rows}  # no scan left out of the manifest, none missing
    for e, item in zip(ds.entries, ds):
        assert item.mesh.n_vertices == e.vertices, e.file
        assert item.mesh.n_faces == e.faces, e.file
        teeth = tuple(int(t) for t in np.unique(item.labels[item.labels > 0]))
        assert teeth == e.teeth, e.file
        assert item.jaw == e.jaw


def test_splits_never_separate_a_patient(shared_data: Path) -> None:
    splits: dict[str, set[str]] = defaultdict(set)
    for e in read_manifest(shared_data):
        splits[e.patient].add(e.split)
    assert all(len(s) == 1 for s in splits.values())
    assert {s for ss in splits.values() for s in ss} == {"train", "val", "test"}


def test_filters(shared_data: Path) -> None:
    ds = SharedDataset(shared_data, split="val", source="msn", jaw="upper")
    want = [e.file for e in read_manifest(shared_data) if (e.split, e.source, e.jaw) == ("val", "msn", "upper")]
    assert want and [e.file for e in ds.entries] == want


def test_shared_scan_round_trips_every_format(shared_data: Path, tmp_path: Path) -> None:
    item = SharedDataset(shared_data, source="teeth3ds16k")[0]
    for ext in (".ply", ".obj", ".off", ".stl"):
        back = read_scan(write_mesh(tmp_path / f"s{ext}", item.mesh, item.labels, jaw=item.jaw)[0])
        np.testing.assert_allclose(back.mesh.triangles, item.mesh.triangles, atol=1e-4)
        if ext != ".stl":
            np.testing.assert_array_equal(back.mesh.faces, item.mesh.faces)
        if ext in (".ply", ".obj"):
            np.testing.assert_array_equal(back.face_labels, item.labels)
