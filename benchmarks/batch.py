"""Throughput of batch runs (``toothseg segment DIR/ -o OUT``): in-process, a process pool and a
Dask LocalCluster, on the same shared scans; checks that all three give the same labels and that
a second run resumes without redoing anything.

Run: ``nice .venv/bin/python benchmarks/batch.py [--split test] [--limit 12] [--out /tmp/batch_bench]``
Prints a Markdown table for docs/RESULTS.md.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np

from toothseg.batch import SUMMARY, run_batch
from toothseg.data import SharedDataset, find_shared_data
from toothseg.io import read_scan


def _labels(out: Path) -> dict[str, np.ndarray]:
    return {p.stem: read_scan(p).face_labels for p in sorted(out.glob("*.ply"))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", default="test")
    ap.add_argument("--limit", type=int, default=12)
    ap.add_argument("--out", type=Path, default=Path("/tmp/batch_bench"))
    args = ap.parse_args()
    root = find_shared_data()
    entries = list(SharedDataset(root, split=args.split).entries)[: args.limit]
    if args.out.exists():
        shutil.rmtree(args.out)
    scans = args.out / "scans"
    scans.mkdir(parents=True)
    for e in entries:  # one flat folder of scans, as a clinic's export would be
        shutil.copy(root / e.file, scans / f"{e.source}_{Path(e.file).name}")
    n = len(entries)
    run_batch([sorted(scans.iterdir())[0]], args.out / "warmup", progress=False)  # numba compiled, model cached

    rows, results = [], {}
    for name, kw in (("in-process (--workers 1)", {"workers": 1}), ("process pool (--workers 2)", {"workers": 2})):
        out = args.out / name.split()[0]
        t0 = time.perf_counter()
        run_batch([scans], out, summary=out / SUMMARY, progress=False, **kw)
        rows.append((name, time.perf_counter() - t0))
        results[name] = _labels(out)
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0") as cluster:
        out = args.out / "dask"
        t0 = time.perf_counter()
        run_batch([scans], out, executor="dask", scheduler=cluster.scheduler_address, summary=out / SUMMARY,
                  progress=False)
        rows.append(("Dask LocalCluster, 2 workers × 1 thread", time.perf_counter() - t0))
        results["dask"] = _labels(out)
    first = args.out / "in-process"
    t0 = time.perf_counter()
    again = run_batch([scans], first, summary=first / SUMMARY, progress=False)
    rows.append(("resume: the in-process run again", time.perf_counter() - t0))

    ref = next(iter(results.values()))
    same = all(set(r) == set(ref) and all(np.array_equal(r[k], ref[k]) for k in ref) for r in results.values())
    print(f"| run ({n} {args.split} scans) | wall s | s / scan |")
    print("|---|---|---|")
    for name, secs in rows:
        print(f"| {name} | {secs:.1f} | {secs / n:.2f} |")
    print(f"\nsame labels in all three runs: {same}; resume skipped {sum(r.status == 'skipped' for r in again)}/{n}")


if __name__ == "__main__":
    main()
