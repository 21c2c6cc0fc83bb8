"""Thread limiting for process pools: the cores shared out, numba and torch held to the share."""

from __future__ import annotations

import os

import numba
import torch

from toothseg.threads import limit_threads, threads_per_worker


def test_threads_per_worker() -> None:
    cores = os.cpu_count() or 1
    assert threads_per_worker(1) == cores
    assert threads_per_worker(0) == cores
    assert threads_per_worker(10 * cores) == 1


def test_limit_threads_sets_numba_and_torch() -> None:
    before = numba.get_num_threads(), torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        limit_threads(1, with_torch=False)
        assert (numba.get_num_threads(), torch.get_num_threads()) == (1, 2)
        limit_threads(1)
        assert (numba.get_num_threads(), torch.get_num_threads()) == (1, 1)
        limit_threads(10**6, with_torch=False)  # numba is capped at the threads it started with
        assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS
    finally:
        numba.set_num_threads(before[0])
        torch.set_num_threads(before[1])
