"""Thread counts for process pools: each worker runs numba, its BLAS (and torch) on its share of the
cores, so that a pool of workers does not oversubscribe the machine."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["THREAD_VARIABLES", "threads_per_worker", "limit_threads", "worker_environment", "numba_threads"]


def threads_per_worker(workers: int) -> int:
    """This machine's cores shared out among ``workers`` (at least one thread each)."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def limit_threads(n: int, with_torch: bool = True) -> None:
    """Run numba, and torch unless ``with_torch`` is False, on ``n`` threads in this process
    (a pool's ``initializer``; numba's count is capped at the threads it was started with). torch
    is not imported for it (1-2 s per worker that the NumPy networks never need); one imported
    later takes its count from :func:`worker_environment`'s ``OMP_NUM_THREADS``."""
    import numba

    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    torch = sys.modules.get("torch") if with_torch else None
    if torch is not None and torch.get_num_threads() != n:
        torch.set_num_threads(n)


#: the thread counts a BLAS (OpenBLAS, MKL) and OpenMP read when they load
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")


@contextmanager
def worker_environment(n: int) -> Iterator[None]:
    """Processes started inside the block load their BLAS and OpenMP with ``n`` threads (the
    variables of :data:`THREAD_VARIABLES`; this process's libraries, already loaded, keep theirs).
    A pool of workers otherwise runs each worker's matrix products on every core: at 2 workers on
    2 cores, 41 scans took 19.2 s against 12.3 s (docs/RESULTS.md, "Batch runs")."""
    before = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    os.environ.update(dict.fromkeys(THREAD_VARIABLES, str(n)))
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextmanager
def numba_threads(n: int) -> Iterator[None]:
    """numba's parallel loops started from this thread run on ``n`` threads inside the block
    (numba's count is per calling thread), then on as many as before."""
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    try:
        yield
    finally:
        numba.set_num_threads(before)
