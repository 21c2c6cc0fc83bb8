"""Thread limiting for process pools: the cores shared out, numba and torch held to the share."""

from __future__ import annotations

import os
import subprocess
import sys

import numba
import torch

from toothseg.threads import THREAD_VARIABLES, limit_threads, threads_per_worker, worker_environment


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


def test_limit_threads_leaves_torch_unloaded() -> None:
    """A pool worker that never runs torch does not import it."""
    code = "import sys; from toothseg.threads import limit_threads; limit_threads(1); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False"]


def test_worker_environment_reaches_started_processes_and_is_restored() -> None:
    code = "import os; print(' '.join(os.environ[k] for k in %r))" % (THREAD_VARIABLES,)
    before = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    with worker_environment(1):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["1"] * len(THREAD_VARIABLES)
    assert {k: os.environ.get(k) for k in THREAD_VARIABLES} == before
