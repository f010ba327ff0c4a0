"""Threads for the fused core: one range of robots per core, each in the serial kernel.

The core's kernel is one serial loop over robots ``range(r0, r1)`` compiled with
``nogil=True``. From a threshold of robots (``core.PARALLEL_MIN_ROBOTS``) the core cuts the
robots into one range per core (:func:`split`) and runs the ranges in a shared thread pool
(:func:`pool`, the first range in the calling thread). Robots are independent and every random
number is indexed by its robot, so the results do not depend on the number of threads. numba's
``prange`` is not used: its outlined loop body ran a robot 1.6x slower than the serial kernel on
one thread, and it compiled for as long again (docs/benchmarks.md). The kernel works on
reference-count-free views of its arrays (``arena.bare``), or two threads contend on the counts.

``set_parallel(False)`` or the environment variable OMNI_NAV_NUMBA_PARALLEL=0 keeps every kernel
in the calling thread (on a machine whose cores are busy with other work that can be faster).
"""

from __future__ import annotations

import concurrent.futures
import itertools
import os

import numba as _numba

__all__ = ["parallel_enabled", "pool", "set_parallel", "split", "workers"]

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
    return max(1, int(_numba.get_num_threads()))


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
