"""The package as users get it: ``toothseg --version``, ``python -m toothseg``, the one-line
``toothseg.segment``, a cheap ``import toothseg``, and the wheel installed into a fresh venv that
sees the dependencies but not the source tree."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

import toothseg
from toothseg.errors import InputError
from toothseg.io import write_ply
from toothseg.pipeline import Segmentation, Segmenter
from toothseg.synth import make_arch

REPO = Path(__file__).resolve().parents[1]
VERSION = next(line.split('"')[1] for line in (REPO / "pyproject.toml").read_text().splitlines()
               if line.startswith("version = "))


def _run(*cmd: str | Path, cwd: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=600, cwd=cwd, env=env)


def test_version_and_python_dash_m() -> None:
    for cmd in ([Path(sys.executable).with_name("toothseg")], [sys.executable, "-m", "toothseg"]):
        r = _run(*cmd, "--version")
        assert (r.returncode, r.stdout, r.stderr) == (0, f"toothseg {VERSION}\n", "")
    r = _run(sys.executable, "-m", "toothseg", "--help")
    assert r.returncode == 0 and r.stdout.startswith("usage: toothseg") and "segment" in r.stdout
    r = _run(sys.executable, "-m", "toothseg", "segment", "nope.ply", "-o", "out")
    assert r.returncode == 2 and r.stderr.strip().splitlines() == ["toothseg: error: nope.ply: no such file"]
    assert toothseg.__version__ == VERSION


def test_import_toothseg_loads_neither_torch_nor_the_pipeline() -> None:
    code = "import sys, toothseg; print(sorted(m for m in ('torch', 'scipy', 'toothseg.pipeline') if m in sys.modules))"
    assert _run(sys.executable, "-c", code).stdout.strip() == "[]"


def test_segment_a_path_or_a_mesh_in_one_line(tmp_path: Path) -> None:
    arch = make_arch("lower", n_faces=3000, seed=5)
    path = write_ply(tmp_path / "scan.ply", arch.mesh)
    seg = toothseg.segment(path, refine=False)
    assert isinstance(seg, Segmentation) and seg.jaw == "lower" and seg.labels.shape == (arch.mesh.n_faces,)
    np.testing.assert_array_equal(seg.labels, Segmenter(refine=False).segment(arch.mesh).labels)
    np.testing.assert_array_equal(toothseg.segment(arch.mesh, jaw="lower", refine=False).labels, seg.labels)
    with pytest.raises(InputError, match="nope.stl: no such file"):
        toothseg.segment(tmp_path / "nope.stl")
    flat = make_arch("lower", n_faces=3000, seed=5).mesh.transformed(np.diag([1e-3, 1e-3, 1e-3, 1.0]))
    with pytest.raises(InputError, match=r"^.*flat\.ply: .*metres"):
        toothseg.segment(write_ply(tmp_path / "flat.ply", flat))


_RECORD_MODELS = """
import atexit, json, os, sys
_opened = []
sys.addaudithook(lambda event, args: event == "open" and isinstance(args[0], str) and "toothseg/models" in args[0]
                 and _opened.append(os.path.realpath(args[0])))
atexit.register(lambda: open(os.environ["OPENED_LOG"], "w").write(json.dumps(_opened)))
"""
"""sitecustomize.py of the fresh venv: every file of a ``toothseg/models`` folder opened, written at exit."""


@pytest.mark.slow
def test_the_wheel_in_a_fresh_venv_segments_a_scan_with_its_own_models(tmp_path: Path) -> None:
    src = tmp_path / "src"  # a copy of what the wheel is built from: the build leaves the working tree alone
    shutil.copytree(REPO / "src", src / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    r = _run(sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-q", "-w", tmp_path,
             cwd=src)
    assert r.returncode == 0, r.stderr
    wheel = next(tmp_path.glob("toothseg-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for model in ("default", "two-level"):
        assert {f"toothseg/models/{model}/{f}" for f in ("arch.json", "meta.json", "teeth.pt", "type.pt")} <= set(names)

    venv = tmp_path / "venv"
    assert _run(sys.executable, "-m", "venv", "--without-pip", venv).returncode == 0
    site = Path(_run(venv / "bin/python", "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").stdout.strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}  # this venv's: path lines only, so
    (site / "deps.pth").write_text("".join(f"{d}\n" for d in sorted(deps)))  # its .pth (the editable finder) stay off
    (site / "sitecustomize.py").write_text(_RECORD_MODELS)
    r = _run(sys.executable, "-m", "pip", "--python", venv / "bin/python", "install", "--no-deps", "--no-compile",
             "-q", wheel)
    assert r.returncode == 0, r.stderr
    # numba keys its cache by the source's content: the working tree's compiled kernels (the same sources)
    # spare the fresh install ~90 s of compiling; a missing or stale one is compiled as usual
    for cached in (REPO / "src/toothseg").glob("**/__pycache__/*.nb[ic]"):
        target = site / "toothseg" / cached.relative_to(REPO / "src/toothseg")
        target.parent.mkdir(exist_ok=True)
        shutil.copy(cached, target)

    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["OPENED_LOG"] = str(tmp_path / "opened.json")
    where = _run(venv / "bin/python", "-c", "import sys, toothseg; print(toothseg.__file__); print(sys.path)",
                 cwd=work, env=env)
    file, path = where.stdout.splitlines()
    assert Path(file).is_relative_to(site) and str(REPO / "src") not in path, where.stdout
    tool = venv / "bin/toothseg"
    assert _run(tool, "--version", cwd=work, env=env).stdout == f"toothseg {VERSION}\n"
    r = _run(tool, "synth", "scan.ply", "--jaw", "upper", "--faces", "3000", "--seed", "2", cwd=work, env=env)
    assert r.returncode == 0, r.stderr
    r = _run(tool, "segment", "scan.ply", "-o", "out", cwd=work, env=env)
    assert r.returncode == 0 and "upper jaw" in r.stdout, r.stderr
    assert (work / "out/scan.ply").stat().st_size > 0 and json.loads((work / "out/scan.json").read_text())["labels"]
    opened = {Path(p) for p in json.loads((tmp_path / "opened.json").read_text())}
    models = site / "toothseg/models/default"
    assert {models / f for f in ("teeth.pt", "type.pt", "normalizer.npz", "arch.json")} <= opened, opened
    assert not any(p.is_relative_to(REPO) for p in opened), opened
