"""Threads for the numba kernels: one range of rows per core, each in a serial kernel.

Every batched kernel (the fused core, the plant, the ray cast and sweep, the localizer's
predict and update) is one serial loop over rows ``range(r0, r1)`` compiled with
``nogil=True``. From a threshold of rows, :func:`run_ranges` cuts the rows into one range per
core and runs the ranges in a thread pool (the first in the calling thread). Rows are
independent and every random number is indexed by its row, so the results do not depend on the
number of threads. numba's ``prange`` twins of the same loops were dropped: the fused core's ran
a robot 1.6x slower on one thread, the components' no faster per thread than these, and each
twin compiled for as long again (~75 s for the plant's). The kernels work on reference-count-free
views of their arrays (``arena.uncounted``), or two threads contend on the counts.

``set_parallel(False)`` or the environment variable OMNI_NAV_NUMBA_PARALLEL=0 keeps every kernel
in the calling thread (on a machine whose cores are busy with other work that can be faster).
"""

from __future__ import annotations

import concurrent.futures
import itertools
import os
from collections.abc import Callable
from typing import Any

try:
    import numba as _numba
except ImportError:  # pragma: no cover - numba is a project dependency
    _numba = None

__all__ = ["parallel_enabled", "pool", "run_ranges", "set_parallel", "split", "workers"]

_PARALLEL = os.environ.get("OMNI_NAV_NUMBA_PARALLEL", "1") != "0"
_POOL: concurrent.futures.ThreadPoolExecutor | None = None


def set_parallel(enabled: bool) -> None:
    """Allow (default) or forbid threads for big batches (results are identical either way)."""
    global _PARALLEL
    _PARALLEL = bool(enabled)


def parallel_enabled() -> bool:
    """Whether big batches may run in threads (``set_parallel``, OMNI_NAV_NUMBA_PARALLEL)."""
    return _PARALLEL


def workers() -> int:
    """Threads per parallel call: the cores numba may use (NUMBA_NUM_THREADS), at least 1."""
    return max(1, int(_numba.get_num_threads())) if _numba is not None else 1


def split(n: int, threshold: int, limit: int | None = None) -> list[tuple[int, int]]:
    """The row ranges ``[(r0, r1), ...]`` of ``n`` rows: one per thread (at most ``limit``) from
    ``threshold`` rows when threads are allowed, else the single range ``(0, n)``."""
    k = workers() if _PARALLEL and n >= threshold else 1
    k = max(1, min(k, n, limit or k))
    cuts = [n * i // k for i in range(k + 1)]
    return list(itertools.pairwise(cuts))


def pool() -> concurrent.futures.ThreadPoolExecutor:
    """The shared pool of ``workers() - 1`` threads (the calling thread is the other one)."""
    global _POOL
    if _POOL is None:
        _POOL = concurrent.futures.ThreadPoolExecutor(max(1, workers() - 1),
                                                      thread_name_prefix="omni-kernel")
    return _POOL


def _forget_pool() -> None:
    """In a forked child the pool's threads are gone: start a new pool there on first use
    (SubprocVecEnv and multiprocessing fork processes that may step big batches)."""
    global _POOL
    _POOL = None


os.register_at_fork(after_in_child=_forget_pool)


def run_ranges(kernel: Callable[..., Any], ranges: list[tuple[int, int]],
               *args: Any) -> list[Any]:
    """``kernel(r0, r1, *args)`` for every range, the first in this thread and the others in
    the pool at the same time; returns the kernel's results in range order. The kernel must
    release the GIL (``nogil=True``) and write only its own rows."""
    futures = [pool().submit(kernel, r0, r1, *args) for r0, r1 in ranges[1:]]
    first = kernel(ranges[0][0], ranges[0][1], *args)
    return [first, *(f.result() for f in futures)]
