"""Speed per stage and peak memory of ``toothseg segment``, paired against a git ref.

Scans: synthetic upper arches (:func:`toothseg.synth.make_arch`, seed 0) at ``--sizes`` faces,
written once to ``OUT/scans``, and the real ``--real`` scans of ../shared/data when present.
For every scan and every tree (this checkout's ``src`` and, with ``--ref``, that commit checked
out by ``git worktree add`` into a temporary folder), ``--runs`` times, the two trees in turn:

- ``cold``: (after one uncounted run per tree, which fills its numba cache) the whole command ``toothseg segment SCAN -o DIR`` in a fresh process: wall seconds
  and peak resident memory (the process's own ``wait4`` accounting);
- ``stages``: a fresh process that imports the pipeline, reads the scan, runs
  :meth:`toothseg.pipeline.Segmenter.segment` once cold (the model loaded, first-use costs) and
  then ``--warm`` times warm, reporting each call's per-stage seconds
  (:attr:`toothseg.pipeline.Segmentation.timings`) and its peak memory.

Medians are printed as Markdown tables for docs/RESULTS.md; ``ratio`` is the median over runs
of this tree's cold wall / the ref's in the same pair of runs. ``--labels`` also gives the share of each
scan's area on which the two trees' labels agree. ``first stage at``: seconds from the start of a process
with the command's imports to its first stage.

Run: ``nice .venv/bin/python benchmarks/speed.py [--sizes 16000 100000 213000 400000]
[--real ios3d/001_upper.ply] [--runs 3] [--warm 2] [--ref 568611c] [--labels] [--out /tmp/speed]``
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SEGMENT = ("-c", "import sys; from toothseg.cli import main; sys.exit(main())", "segment")
"""``python`` arguments of ``toothseg segment`` (the console script, run by the interpreter given)."""
STAGES = ("orient", "simplify", "features", "networks", "graphcut", "crowns", "numbering", "backproject", "refine")


def _since_process_start() -> float:
    """Seconds since this process started (the kernel's accounting, 10 ms ticks)."""
    start = float(Path(f"/proc/{os.getpid()}/stat").read_text().rsplit(")", 1)[1].split()[19])
    return float(Path("/proc/uptime").read_text().split()[0]) - start / os.sysconf("SC_CLK_TCK")


def _child(scan: str, warm: int, labels_out: str | None) -> None:
    """In a fresh process: the command's imports, cold call, warm calls; one JSON line on stdout
    (``first_stage``: seconds from the process's start to the cold call's first stage)."""
    import resource

    t0 = time.perf_counter()
    import toothseg.cli  # noqa: F401  (what the command imports before it reads the scan)
    from toothseg.io import read_scan
    from toothseg.pipeline import Segmenter

    t_import = time.perf_counter() - t0
    mesh = read_scan(scan).mesh
    seg, calls, first = Segmenter(), [], []
    for _ in range(1 + warm):
        t = time.perf_counter()
        res = seg.segment(mesh, progress=lambda _: first.append(_since_process_start()) if not first else None)
        calls.append({"total": time.perf_counter() - t, **res.timings})
    if labels_out:
        np.save(labels_out, res.labels)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"import": t_import, "first_stage": first[0], "cold": calls[0], "warm": calls[1:],
                      "peak_mib": peak}))


def _run(cmd: list[str], src: Path) -> tuple[float, float, str]:
    """Wall seconds, peak MiB (``wait4``'s accounting of this child) and stdout of ``cmd`` run
    with ``src`` first on the path."""
    env = dict(os.environ, PYTHONPATH=str(src))
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, env=env, cwd=src.parent)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0), err.seek(0)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {err.read().decode()[-2000:]}")
        return wall, usage.ru_maxrss / 1024, out.read().decode()


@contextmanager
def _worktree(ref: str) -> Iterator[Path]:
    """``ref`` checked out into a temporary folder (removed afterwards); yields its ``src``."""
    tmp = Path(tempfile.mkdtemp(prefix="speed-ref-"))
    subprocess.run(["git", "worktree", "add", "--detach", str(tmp / "tree"), ref], cwd=ROOT, check=True,
                   capture_output=True)
    try:
        yield tmp / "tree" / "src"
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(tmp / "tree")], cwd=ROOT, capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


def _scans(out: Path, sizes: list[int], real: list[str]) -> list[Path]:
    """The synthetic arches (written once) and the real scans that exist."""
    from toothseg.io import write_ply
    from toothseg.synth import make_arch

    (out / "scans").mkdir(parents=True, exist_ok=True)
    paths = []
    data = ROOT.parent / "shared" / "data"
    paths += [data / r for r in real if (data / r).is_file()]
    for n in sizes:
        p = out / "scans" / f"synth_{n}.ply"
        if not p.is_file():
            write_ply(p, make_arch("upper", n, seed=0).mesh)
        paths.append(p)
    return paths


def _median(xs: list[float]) -> float:
    return float(np.median(xs)) if xs else float("nan")


def measure(scan: Path, trees: dict[str, Path], runs: int, warm: int, out: Path) -> dict[str, dict]:
    """Per tree: cold walls and peaks, import seconds, cold and warm per-stage seconds, labels."""
    res: dict[str, dict] = {t: {"cold": [], "peak": [], "import": [], "first_stage": [], "first": [], "warm": [],
                                "stage_peak": []} for t in trees}
    py = sys.executable
    for _ in range(runs):
        for name, src in trees.items():
            wall, peak, _ = _run([py, *SEGMENT, str(scan), "-o", str(out / "seg" / name)], src)
            res[name]["cold"].append(wall)
            res[name]["peak"].append(peak)
            lab = out / f"labels_{name}_{scan.stem}.npy"
            _, _, text = _run([py, str(Path(__file__).resolve()), "--child", str(scan), "--warm", str(warm),
                               "--labels-out", str(lab)], src)
            rec = json.loads(text.strip().splitlines()[-1])
            res[name]["import"].append(rec["import"])
            res[name]["first_stage"].append(rec.get("first_stage", float("nan")))
            res[name]["first"].append(rec["cold"])
            res[name]["warm"] += rec["warm"]
            res[name]["stage_peak"].append(rec["peak_mib"])
            res[name]["labels"] = np.load(lab)
    return res


def _row(label: str, calls: list[dict]) -> str:
    cells = [_median([c.get(s, 0.0) for c in calls]) for s in ("total", *STAGES)]
    return f"| {label} | " + " | ".join(f"{v:.2f}" for v in cells) + " |"


def report(scan: Path, faces: int, res: dict[str, dict], check_labels: bool) -> str:
    """Markdown for one scan: the whole command, then the per-stage table."""
    from toothseg.io import read_mesh

    lines = [f"#### {scan.name} ({faces:,} faces)", "",
             "| tree | whole command, s | peak MiB | import, s | first stage at, s | stages process peak MiB |",
             "|---|---|---|---|---|---|"]
    for name, r in res.items():
        lines.append(f"| {name} | {_median(r['cold']):.2f} | {max(r['peak']):.0f} | {_median(r['import']):.2f} | "
                     f"{_median(r['first_stage']):.2f} | {max(r['stage_peak']):.0f} |")
    names = list(res)
    if len(names) == 2:
        a, b = (res[n]["cold"] for n in names)
        ratio = _median([x / y for x, y in zip(a, b)])
        lines += ["", f"Paired ratio of the whole command, {names[0]} / {names[1]}: **{ratio:.3f}** "
                  f"({min(x / y for x, y in zip(a, b)):.3f}–{max(x / y for x, y in zip(a, b)):.3f})"]
        if check_labels:
            a, b = (res[n]["labels"] for n in names)
            w = read_mesh(scan).face_areas
            lines.append(f"Labels: the same on **{np.average(a == b, weights=w):.2%}** of the area "
                         f"({'identical' if np.array_equal(a, b) else 'not identical'})")
    lines += ["", "| call | total | " + " | ".join(STAGES) + " |", "|---|" + "---|" * (len(STAGES) + 1)]
    for name, r in res.items():
        lines.append(_row(f"{name} first (cold)", r["first"]))
        lines.append(_row(f"{name} warm", r["warm"]))
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[16000, 100000, 213000, 400000])
    ap.add_argument("--real", nargs="*", default=["ios3d/001_upper.ply"], help="scans under ../shared/data")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--warm", type=int, default=2, help="warm calls per stages process")
    ap.add_argument("--ref", default=None, help="git ref to pair with (e.g. 568611c)")
    ap.add_argument("--labels", action="store_true", help="compare the labels with --ref's (area that agrees)")
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "toothseg-speed")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--labels-out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.child, args.warm, args.labels_out)
        return
    from toothseg.io import read_mesh

    with nullcontext() if args.ref is None else _worktree(args.ref) as ref_src:
        trees = {"this": ROOT / "src"} | ({} if ref_src is None else {args.ref: ref_src})
        scans = _scans(args.out, args.sizes, args.real)
        for src in trees.values():  # not counted: fills each tree's numba cache
            _run([sys.executable, *SEGMENT, str(scans[0]), "-o", str(args.out / "seg" / "warm-up")], src)
        for scan in scans:
            res = measure(scan, trees, args.runs, args.warm, args.out)
            print(report(scan, read_mesh(scan).n_faces, res, args.labels), flush=True)


if __name__ == "__main__":
    main()
