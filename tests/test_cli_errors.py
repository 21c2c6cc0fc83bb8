"""Every subcommand against a table of bad invocations: exit 2, one ``toothseg: error:`` line on
stderr that names the file (or argument), no traceback. All cases fail before any real work
(no scan is segmented, no network trained)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from toothseg import cli
from toothseg.errors import DEBUG_HINT
from toothseg.io import read_scan, write_ply
from toothseg.nets.predict import default_model_dir
from toothseg.synth import make_arch

MANIFEST_HEADER = "file,source,jaw,vertices,faces,teeth,split\n"


@pytest.fixture(scope="module")
def f(tmp_path_factory) -> dict[str, Path]:
    """The bad (and a few good) files the table refers to, by name."""
    d = tmp_path_factory.mktemp("cli_errors")
    arch = make_arch("upper", n_faces=2000, seed=1)
    files = {"arch": write_ply(d / "arch.ply", arch.mesh, arch.labels), "scans": d / "scans", "file": d / "file.txt"}
    write_ply(d / "scans" / "a.ply", arch.mesh)
    other = make_arch("upper", n_faces=2500, seed=2)
    files["other"] = write_ply(d / "other.ply", other.mesh, other.labels)
    files["file"].write_text("not a folder")
    files["tiny"] = d / "tiny.stl"  # 20 faces: a QhullError in orient before it checked its input
    trimesh.creation.icosphere(subdivisions=0, radius=20.0).export(files["tiny"])
    files["sphere"] = d / "sphere.stl"  # 5,120 faces, 40 mm across: passes the checks, no dental arch
    trimesh.creation.icosphere(subdivisions=4, radius=20.0).export(files["sphere"])
    files["stl"] = d / "plain.stl"
    arch.mesh.to_trimesh().export(files["stl"])
    files["two_jaws"] = write_ply(d / "two_jaws.ply", arch.mesh, np.where(arch.labels == 11, 41, arch.labels))

    def model(name: str, edit: Callable[[Path], None]) -> None:
        files[name] = d / name
        shutil.copytree(default_model_dir(), files[name])
        edit(files[name])

    model("corrupt_meta", lambda m: (m / "meta.json").write_text('{"variant": "nn", '))
    model("no_tasks", lambda m: (m / "meta.json").write_text(json.dumps(
        {k: v for k, v in json.loads((m / "meta.json").read_text()).items() if k != "tasks"})))
    model("no_weights", lambda m: (m / "teeth.pt").unlink())
    model("bad_weights", lambda m: (m / "type.pt").write_bytes(b"not torch"))

    def manifest(name: str, text: str) -> None:
        files[name] = d / name
        files[name].mkdir()
        (files[name] / "manifest.csv").write_text(text)

    manifest("few_columns", "file,split\narch.ply,train\n")
    manifest("no_train", MANIFEST_HEADER + "arch.ply,synth,upper,1000,2000,11 12,val\n")
    manifest("bad_row", MANIFEST_HEADER + "arch.ply,synth,upper,many,2000,11 12,train\n")
    files["no_data"] = d / "no_data"
    files["no_data"].mkdir()
    files["resume"] = d / "resume"  # a checkpoint written with other parameters
    files["resume"].mkdir()
    torch.save({"config": {"task": "teeth", "seed": 7}}, files["resume"] / "checkpoint_teeth.pt")
    files["bad_checkpoint"] = d / "bad_checkpoint"
    files["bad_checkpoint"].mkdir()
    (files["bad_checkpoint"] / "checkpoint_teeth.pt").write_bytes(b"garbage")
    files["missing"] = d / "missing.ply"
    files["out"] = d / "out"
    return files


# (case, argv with {name} for a file of the fixture, text the error line must contain)
CASES = [
    ("no command", [], "required: command"),
    ("unknown command", ["bogus"], "invalid choice: 'bogus'"),
    ("debug, unknown option", ["--debug", "segment", "{arch}", "-o", "{out}", "--bogus"], "--bogus"),
    # demo
    ("demo: --out is a file", ["demo", "--out", "{file}"], "{file}"),
    # synth
    ("synth: unknown format", ["synth", "{out}/arch.xyz", "--faces", "2000"], "{out}/arch.xyz: unsupported output format"),
    ("synth: --faces 0", ["synth", "{out}/a.ply", "--faces", "0"], "n_faces must be between"),
    ("synth: --missing not FDI", ["synth", "{out}/a.ply", "--missing", "99"], "[99]"),
    ("synth: --missing not numbers", ["synth", "{out}/a.ply", "--missing", "a,b"], "--missing"),
    ("synth: --crowding 2", ["synth", "{out}/a.ply", "--crowding", "2"], "crowding must be between 0 and 1"),
    ("synth: --out is a file", ["synth", "{file}/a.ply", "--faces", "2000"], "{file}"),
    # evaluate
    ("evaluate: no such file", ["evaluate", "{missing}", "{arch}"], "{missing}: no such file"),
    ("evaluate: no labels", ["evaluate", "{arch}", "{stl}"], "{stl}: carries no face labels"),
    ("evaluate: other mesh", ["evaluate", "{arch}", "{other}"], "not the same mesh"),
    # train
    ("train: no manifest", ["train", "--data", "{no_data}", "--out", "{out}/m"], "{no_data}: no manifest.csv"),
    ("train: manifest columns", ["train", "--data", "{few_columns}", "--out", "{out}/m"],
     "{few_columns}/manifest.csv: no column source"),
    ("train: manifest value", ["train", "--data", "{bad_row}", "--out", "{out}/m"], "{bad_row}/manifest.csv: line 2"),
    ("train: empty train split", ["train", "--data", "{no_train}", "--out", "{out}/m"],
     "{no_train}/manifest.csv: no scans in the train split"),
    ("train: resume, other parameters", ["train", "--data", "{no_train}", "--out", "{resume}", "--resume"],
     "{resume}/checkpoint_teeth.pt: written with other parameters"),
    ("train: resume, damaged checkpoint", ["train", "--data", "{no_train}", "--out", "{bad_checkpoint}", "--resume"],
     "{bad_checkpoint}/checkpoint_teeth.pt: cannot be read"),
    ("train: --epochs 0", ["train", "--data", "{no_train}", "--out", "{out}/m", "--epochs", "0"],
     "--epochs: must be at least 1"),
    ("train: --faces-per-scan 0", ["train", "--data", "{no_train}", "--out", "{out}/m", "--faces-per-scan", "0"],
     "--faces-per-scan: must be at least 1"),
    ("train: unknown source", ["train", "--data", "{no_train}", "--out", "{out}/m", "--sources", "lab9"],
     "{no_train}/manifest.csv: no scans of source lab9 in the train split"),
    ("train: unknown variant", ["train", "--data", "{no_train}", "--out", "{out}/m", "--variant", "x"], "'x'"),
    ("train: --data missing", ["train", "--out", "{out}/m"], "--data"),
    ("train: --out is a file", ["train", "--data", "{no_train}", "--out", "{file}"], "{file}"),
    # features
    ("features: no such file", ["features", "{missing}", "--out", "{out}/fc"], "{missing}: no such file"),
    ("features: no dental arch", ["features", "{sphere}", "--out", "{out}/fc"], "{sphere}: no dental arch"),
    ("features: --workers 0", ["features", "{arch}", "--out", "{out}/fc", "--workers", "0"],
     "--workers: must be at least 1"),
    ("features: --out is a file", ["features", "{arch}", "--out", "{file}"], "{file}"),
    # orient
    ("orient: tiny mesh", ["orient", "{tiny}"], "{tiny}: only 20 faces"),
    ("orient: sphere", ["orient", "{sphere}"], "{sphere}: no dental arch"),
    ("measure: no labels", ["measure", "{stl}", "-o", "{out}/m"], "{stl}: no tooth labels"),
    ("measure: no such file", ["measure", "{missing}", "-o", "{out}/m"], "{missing}: no such file"),
    ("measure: two jaws in the labels", ["measure", "{two_jaws}", "-o", "{out}/m"], "{two_jaws}: its labels mix"),
    ("orient: no such file", ["orient", "{missing}"], "{missing}: no such file"),
    ("orient: bad --jaw", ["orient", "{arch}", "--jaw", "middle"], "'middle'"),
    # segment
    ("segment: corrupt meta.json", ["segment", "{arch}", "-o", "{out}/s", "--model", "{corrupt_meta}"],
     "{corrupt_meta}/meta.json: cannot be read (JSONDecodeError"),
    ("segment: meta.json without tasks", ["segment", "{arch}", "-o", "{out}/s", "--model", "{no_tasks}"],
     "{no_tasks}/meta.json: cannot be read (KeyError: 'tasks')"),
    ("segment: weights missing", ["segment", "{arch}", "-o", "{out}/s", "--model", "{no_weights}"],
     "{no_weights}/teeth.pt: cannot be read"),
    ("segment: weights damaged", ["segment", "{arch}", "-o", "{out}/s", "--model", "{bad_weights}"],
     "{bad_weights}/type.pt: cannot be read"),
    ("segment: no model there", ["segment", "{arch}", "-o", "{out}/s", "--model", "{no_data}"],
     "no trained model in {no_data}"),
    ("segment: folder -o existing file", ["segment", "{scans}", "-o", "{file}"], "{file}: not a folder"),
    ("segment: file -o existing file", ["segment", "{arch}", "-o", "{file}"], "{file}: not a folder"),
    ("segment: output is the input folder", ["segment", "{scans}", "-o", "{scans}"], "{scans}"),
    ("segment: no such file", ["segment", "{missing}", "-o", "{out}/s"], "{missing}: no such file"),
    ("segment: tiny mesh", ["segment", "{tiny}", "-o", "{out}/s"], "{tiny}: only 20 faces"),
    ("segment: --workers 0", ["segment", "{arch}", "-o", "{out}/s", "--workers", "0"], "--workers: must be at least 1"),
    ("segment: dask without scheduler", ["segment", "{arch}", "-o", "{out}/s", "--executor", "dask"], "--scheduler"),
    ("segment: -o missing", ["segment", "{arch}"], "-o/--out"),
    # review
    ("review: no such folder", ["review", "{missing}", "--no-browser"], "{missing}: no such folder"),
    ("review: a file", ["review", "{file}", "--no-browser"], "{file}: not a folder"),
    ("review: no segmented scans", ["review", "{no_data}", "--no-browser"], "{no_data}: no segmented scans"),
    ("review: --port out of range", ["review", "{no_data}", "--port", "70000"], "--port must be between 0 and 65535"),
    ("review: --port not a number", ["review", "{no_data}", "--port", "http"], "--port"),
    ("review: OUT missing", ["review"], "OUT"),
]

SUBCOMMANDS = ("demo", "synth", "evaluate", "train", "features", "orient", "segment", "measure", "review")


def test_table_covers_every_subcommand() -> None:
    assert set(cli._parser()._subparsers._group_actions[0].choices) == set(SUBCOMMANDS)
    assert {argv[0] for _, argv, _ in CASES if argv and argv[0] in SUBCOMMANDS} == set(SUBCOMMANDS)


@pytest.mark.parametrize("argv,expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_invocation_is_one_error_line(f, capsys, argv: list[str], expected: str) -> None:
    paths = {k: str(v) for k, v in f.items()}
    rc = cli.main([a.format(**paths) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("toothseg: error: "), err
    assert expected.format(**paths) in lines[0]


def test_unexpected_error_is_one_line_with_a_hint(f, capsys, monkeypatch) -> None:
    import toothseg.orient

    def boom(*args, **kwargs):
        raise RuntimeError("deep\ninside")

    monkeypatch.setattr(toothseg.orient, "canonical_frame", boom)
    assert cli.main(["orient", str(f["arch"])]) == 1
    assert capsys.readouterr().err.splitlines() == [f"toothseg: error: unexpected RuntimeError: deep inside; {DEBUG_HINT}"]
    with pytest.raises(RuntimeError, match="deep"):  # --debug, before or after the subcommand: the traceback
        cli.main(["--debug", "orient", str(f["arch"])])
    with pytest.raises(RuntimeError, match="deep"):
        cli.main(["orient", str(f["arch"]), "--debug"])


def test_unexpected_error_in_a_scan_shows_its_traceback_with_debug(f, capsys, monkeypatch) -> None:
    from toothseg.pipeline import Segmenter

    def boom(*args, **kwargs):
        raise RuntimeError("deep inside")

    monkeypatch.setattr(Segmenter, "_segment", boom)
    out = f["out"] / "debug"
    assert cli.main(["segment", str(f["arch"]), "-o", str(out)]) == 2
    line = f"toothseg: error: {f['arch']}: could not segment (RuntimeError: deep inside)"
    assert capsys.readouterr().err.splitlines() == [f"{line}; {DEBUG_HINT}"]
    assert cli.main(["segment", str(f["arch"]), "-o", str(out), "--debug"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(line + "\nTraceback") and "in boom" in err


def test_orient_goes_on_after_a_bad_scan(f, capsys) -> None:
    assert cli.main(["orient", str(f["tiny"]), str(f["arch"]), "--jaw", "upper"]) == 2
    cap = capsys.readouterr()
    assert cap.err.splitlines() == [f"toothseg: error: {f['tiny']}: only 20 faces; a jaw scan has at least 1000"]
    assert cap.out.startswith(f"{f['arch']}\tintraoral\tupper (given")


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".obj", ".off"])
def test_synth_writes_the_format_its_name_asks_for(f, suffix: str) -> None:
    out = f["out"] / "synth" / f"arch{suffix}"
    assert cli.main(["synth", str(out), "--faces", "2000", "--seed", "1"]) == 0
    scan = read_scan(out)  # toothseg reads back what it wrote under that name
    truth = read_scan(f["arch"])  # the same arch (upper, 2000 faces, seed 1), as PLY
    np.testing.assert_allclose(scan.mesh.face_centroids, truth.mesh.face_centroids, atol=1e-4)
    if suffix in (".ply", ".obj"):  # labels: a PLY face property, a Teeth3DS JSON beside the OBJ
        np.testing.assert_array_equal(scan.face_labels, truth.face_labels)
    else:
        assert scan.face_labels is None
