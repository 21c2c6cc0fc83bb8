"""Thread counts for process pools: each worker runs numba (and torch) on its share of the cores,
so that a pool of workers does not oversubscribe the machine."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["threads_per_worker", "limit_threads", "numba_threads"]


def threads_per_worker(workers: int) -> int:
    """This machine's cores shared out among ``workers`` (at least one thread each)."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def limit_threads(n: int, with_torch: bool = True) -> None:
    """Run numba, and torch unless ``with_torch`` is False, on ``n`` threads in this process
    (a pool's ``initializer``; numba's count is capped at the threads it was started with)."""
    import numba

    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    if with_torch:
        import torch

        if torch.get_num_threads() != n:
            torch.set_num_threads(n)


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
