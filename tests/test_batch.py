"""Folders of scans: outputs and summary, resume, bad files, Dask and a process pool give the same labels."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from toothseg.batch import BOLTON_CSV, SUMMARY, TEETH_CSV, find_scans, run_batch
from toothseg.cli import main
from toothseg.io import read_scan, write_ply
from toothseg.synth import make_arch

SCANS = {"s0_upper.ply": ("upper", 0), "s1_lower.stl": ("lower", 1), "s2_lower.ply": ("lower", 2)}


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("scans")
    for name, (jaw, seed) in SCANS.items():
        mesh = make_arch(jaw, n_faces=4000, seed=seed).mesh
        if name.endswith(".stl"):
            trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(d / name)
        else:
            write_ply(d / name, mesh)
    (d / "notes.txt").write_text("not a scan")
    (d / ".hidden.ply").write_text("ply\n")
    return d


@pytest.fixture(scope="module")
def first(folder, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    rows = run_batch([folder], out, summary=out / SUMMARY, progress=False)
    return out, rows


def _summary(out: Path) -> dict[str, dict[str, str]]:
    with open(out / SUMMARY, newline="") as fh:
        return {Path(r["file"]).name: r for r in csv.DictReader(fh)}


def _labels(out: Path) -> dict[str, np.ndarray]:
    return {p.stem: read_scan(p).face_labels for p in sorted(out.glob("*.ply"))}


def _copy(out: Path, dst: Path) -> Path:
    shutil.copytree(out, dst)  # copy2: modification times kept
    return dst


def test_find_scans(folder, tmp_path) -> None:
    assert [p.name for p in find_scans(folder)] == sorted(SCANS)
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "b" / "x.OBJ").write_text("")
    (tmp_path / "a" / "y.off").write_text("")
    assert [p.name for p in find_scans(tmp_path)] == []
    assert [p.relative_to(tmp_path).as_posix() for p in find_scans(tmp_path, recursive=True)] == ["a/b/x.OBJ", "a/y.off"]


def test_folder_run_writes_outputs_and_summary(folder, first) -> None:
    out, rows = first
    assert [r.path.name for r in rows] == sorted(SCANS)
    assert all(r.status == "ok" for r in rows)
    summary = _summary(out)
    assert set(summary) == set(SCANS)
    labels = _labels(out)
    for name, (jaw, _) in SCANS.items():
        stem = Path(name).stem
        row = summary[name]
        assert row["status"] == "ok" and row["jaw"] == jaw and row["error"] == ""
        assert row["outputs"] == f"{stem}.ply; {stem}.json" and (out / f"{stem}.json").is_file()
        teeth = sorted(int(t) for t in np.unique(labels[stem]) if t > 0)
        assert row["teeth"] == " ".join(map(str, teeth)) and int(row["n_teeth"]) == len(teeth)
        assert Path(row["file"]) == (folder / name).resolve() and float(row["seconds"]) > 0
    assert sum(int(r["n_teeth"]) for r in summary.values()) > 0  # the model finds teeth on these arches


def test_resume_skips_finished_and_redoes_the_rest(folder, first, tmp_path, capsys) -> None:
    out = _copy(first[0], tmp_path / "out")
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    assert main(["segment", str(folder), "-o", str(out)]) == 0
    assert "3 scans: 0 segmented, 3 done before, 0 failed" in capsys.readouterr().out
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name != SUMMARY} == {
        k: v for k, v in mtimes.items() if k != SUMMARY}
    assert {r["status"] for r in _summary(out).values()} == {"skipped"}

    (out / "s1_lower.json").unlink()  # an output gone: redone
    assert main(["segment", str(folder), "-o", str(out)]) == 0
    assert "3 scans: 1 segmented, 2 done before, 0 failed" in capsys.readouterr().out
    assert (out / "s0_upper.ply").stat().st_mtime_ns == mtimes["s0_upper.ply"]
    assert (out / "s1_lower.ply").stat().st_mtime_ns != mtimes["s1_lower.ply"]
    status = {k: r["status"] for k, r in _summary(out).items()}
    assert status == {"s0_upper.ply": "skipped", "s1_lower.stl": "ok", "s2_lower.ply": "skipped"}
    for stem, lab in _labels(out).items():  # redone the same way
        np.testing.assert_array_equal(lab, _labels(first[0])[stem])


def test_other_settings_redo_and_other_rows_stay(folder, first, tmp_path) -> None:
    out = _copy(first[0], tmp_path / "out")
    s0 = folder / "s0_upper.ply"
    rows = run_batch([s0, s0], out, summary=out / SUMMARY, jaw="upper", progress=False)
    assert [r.status for r in rows] == ["ok"]  # listed twice, done once; segmented with jaw=auto before: redone
    summary = _summary(out)
    assert summary["s0_upper.ply"]["settings"].startswith("jaw=upper ")
    assert {k: r["status"] for k, r in summary.items()} == {"s0_upper.ply": "ok", "s1_lower.stl": "ok",
                                                            "s2_lower.ply": "ok"}
    assert [r.status for r in run_batch([s0], out, summary=out / SUMMARY, jaw="upper", progress=False)] == ["skipped"]


def test_reviewed_scans_are_never_redone(folder, first, tmp_path) -> None:
    """A row marked reviewed keeps its outputs even when the settings or the input change."""
    out = _copy(first[0], tmp_path / "out")
    summary = _summary(out)
    summary["s0_upper.ply"]["reviewed"] = "yes"
    with open(out / SUMMARY, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(next(iter(summary.values()))))
        w.writeheader()
        w.writerows(summary.values())
    before = (out / "s0_upper.ply").read_bytes()
    rows = run_batch([folder], out, summary=out / SUMMARY, jaw="upper", progress=False)
    assert {r.path.name: r.status for r in rows} == {"s0_upper.ply": "skipped", "s1_lower.stl": "ok",
                                                      "s2_lower.ply": "ok"}
    assert (out / "s0_upper.ply").read_bytes() == before and _summary(out)["s0_upper.ply"]["reviewed"] == "yes"
    (out / "s0_upper.json").unlink()  # its outputs gone: segmented again
    assert run_batch([folder / "s0_upper.ply"], out, summary=out / SUMMARY, jaw="upper", progress=False)[0].status == "ok"


def test_bad_files_error_rows_others_go_on(folder, first, tmp_path, capsys) -> None:
    src = tmp_path / "scans"
    src.mkdir()
    (src / "a_junk.stl").write_bytes(b"solid junk\nthis is not an STL\n")
    (src / "b_junk.ply").write_bytes(b"\x00\x01garbage")
    shutil.copy(folder / "s0_upper.ply", src)
    shutil.copy(folder / "s0_upper.ply", src / "s0_upper.stl")  # s0's output name again
    out = tmp_path / "out"
    assert main(["segment", str(src), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err
    assert len(lines) == 3 and all(ln.startswith("toothseg: error: ") for ln in lines)
    assert any("a_junk.stl" in ln for ln in lines) and any("b_junk.ply" in ln for ln in lines)
    assert any("s0_upper.stl: same output name as" in ln for ln in lines)
    status = {k: r["status"] for k, r in _summary(out).items()}
    assert status == {"a_junk.stl": "error", "b_junk.ply": "error", "s0_upper.stl": "error", "s0_upper.ply": "ok"}
    assert sorted(p.name for p in out.iterdir()) == sorted([BOLTON_CSV, "s0_upper.json", "s0_upper.ply", SUMMARY,
                                                            TEETH_CSV])
    np.testing.assert_array_equal(_labels(out)["s0_upper"], _labels(first[0])["s0_upper"])


def test_output_folder_must_not_be_the_input_folder(folder, capsys) -> None:
    assert main(["segment", str(folder), "-o", str(folder)]) == 2
    assert "output folder" in capsys.readouterr().err


def test_dask_cluster_gives_the_same_labels(folder, first, tmp_path) -> None:
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "out"
    files = [folder / "s1_lower.stl"]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster:
        rows = run_batch(files, out, executor="dask", scheduler=cluster.scheduler_address, progress=False)
    assert [r.status for r in rows] == ["ok"] and rows[0].path == files[0]
    assert not (out / SUMMARY).exists()  # explicit files: no summary
    ref = _labels(first[0])
    np.testing.assert_array_equal(_labels(out)["s1_lower"], ref["s1_lower"])


def test_process_pool_gives_the_same_labels(folder, first, tmp_path, capsys) -> None:
    out = tmp_path / "out"
    files = [folder / "s0_upper.ply", folder / "s2_lower.ply"]
    assert main(["segment", *map(str, files), "-o", str(out), "--workers", "2"]) == 0
    printed = capsys.readouterr().out.splitlines()  # explicit files: one line each as before, no summary
    assert len(printed) == 2 and all(ln.startswith(f"{f}: ") for ln, f in zip(sorted(printed), files))
    assert not (out / SUMMARY).exists()
    ref = _labels(first[0])
    assert set(_labels(out)) == {"s0_upper", "s2_lower"}
    for stem, lab in _labels(out).items():
        np.testing.assert_array_equal(lab, ref[stem])


def test_dask_needs_a_scheduler(folder, capsys) -> None:
    assert main(["segment", str(folder), "-o", "unused", "--executor", "dask"]) == 2
    assert "--scheduler" in capsys.readouterr().err


def test_a_batch_writes_a_row_per_tooth(first) -> None:
    out, rows = first
    with open(out / TEETH_CSV, newline="") as fh:
        teeth = list(csv.DictReader(fh))
    for row in rows:
        stem = row.path.stem
        doc = json.loads((out / f"{stem}.json").read_text())
        assert sorted(r["fdi"] for r in teeth if r["scan"] == stem) == sorted(doc["measurements"]["teeth"])
        assert all(float(r["mesiodistal_mm"]) == doc["measurements"]["teeth"][r["fdi"]]["mesiodistal_mm"]
                   for r in teeth if r["scan"] == stem)
    assert (out / BOLTON_CSV).read_text().splitlines()[1:] == []  # no patient has both jaws here
