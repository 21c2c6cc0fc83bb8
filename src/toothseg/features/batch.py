"""Features for many mesh files at once: a process pool filling one :class:`FeatureCache`.

Each input is read with :func:`toothseg.io.read_mesh`, moved into the canonical frame with
:func:`toothseg.orient.canonical_frame` (unless ``orient=False``: the files are already
canonical), and looked up in / added to the cache. Because the cache key is the hash of the
canonical mesh, anyone who reads the same file and orients it the same way finds the entry:
``FeatureCache(out).get_or_compute(canonical_frame(m).apply(m))``. ``index.csv`` in the cache
folder lists ``path, key, faces`` for every file processed there.
"""

from __future__ import annotations

import csv
import multiprocessing
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import atomic_path
from ..threads import limit_threads, threads_per_worker, worker_environment
from .cache import FeatureCache
from .normalize import FeatureNormalizer, fit_normalizer

__all__ = ["FileResult", "canonical_mesh", "compute_files", "fit_files"]


@dataclass(frozen=True)
class FileResult:
    """One input: its cache key and face count, seconds spent, whether it was cached, or its error."""

    path: str
    key: str | None
    faces: int
    seconds: float
    cached: bool
    error: str | None = None


def canonical_mesh(path: str | Path, orient: bool = True):
    """The mesh of ``path``, in the canonical frame unless ``orient`` is False (an
    :class:`InputError` names the file)."""
    from ..io import read_mesh

    mesh = read_mesh(path)
    if orient:
        from ..orient import canonical_frame

        try:
            mesh = canonical_frame(mesh).apply(mesh)
        except InputError as e:  # the frame's messages do not know the file
            raise InputError(f"{path}: {e}") from None
    return mesh


def _one(path: str, out: str, orient: bool) -> FileResult:
    t0 = time.perf_counter()
    try:
        mesh = canonical_mesh(path, orient)
    except InputError as e:
        return FileResult(path, None, 0, time.perf_counter() - t0, False, str(e))
    cache = FeatureCache(out)
    try:
        cache.get_or_compute(mesh)
    except ValueError as e:  # non-finite features: reported with the file, the batch goes on
        return FileResult(path, None, mesh.n_faces, time.perf_counter() - t0, False, f"{path}: {e}")
    return FileResult(path, cache.key(mesh), mesh.n_faces, time.perf_counter() - t0, cache.hits > 0)


def _write_index(out: Path, results: Iterable[FileResult]) -> Path:
    index = out / "index.csv"
    rows: dict[str, tuple[str, int]] = {}
    if index.is_file():
        with open(index, newline="") as fh:
            rows = {r["path"]: (r["key"], int(r["faces"])) for r in csv.DictReader(fh)}
    rows.update({r.path: (r.key, r.faces) for r in results if r.key is not None})
    with atomic_path(index) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["path", "key", "faces"])
        w.writerows([p, k, n] for p, (k, n) in sorted(rows.items()))
    return index


def compute_files(
    paths: Sequence[str | Path], out: str | Path, workers: int = 1, orient: bool = True, progress: bool = True
) -> list[FileResult]:
    """Fill the cache ``out`` with the features of ``paths`` using ``workers`` processes (in input order)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = [str(Path(p).resolve()) for p in paths]
    workers = max(1, min(int(workers), len(names) or 1))
    results: dict[str, FileResult] = {}
    columns = (TextColumn("features"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("{task.description}"))
    # spawn, not fork: numba's OpenMP threads may already run in this process
    ctx = multiprocessing.get_context("spawn")
    n = threads_per_worker(workers)
    with Progress(*columns, disable=not progress) as bar, worker_environment(n), ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=limit_threads, initargs=(n, False)
    ) as pool:
        task = bar.add_task("", total=len(names))
        futures = {pool.submit(_one, p, str(out), orient): p for p in names}
        for fut in as_completed(futures):
            r = fut.result()
            results[r.path] = r
            bar.update(task, advance=1, description=Path(r.path).name)
    ordered = [results[p] for p in names]
    _write_index(out, ordered)
    return ordered


def fit_files(results: Sequence[FileResult], out: str | Path, per: str = "dim") -> FeatureNormalizer:
    """Normaliser fitted on the cached features of ``results`` (e.g. the training split's files)."""
    directory = Path(out)

    def arrays():
        for r in results:
            if r.key is not None:
                yield np.load(directory / f"{r.key}.npy")

    return fit_normalizer(arrays(), per=per)
