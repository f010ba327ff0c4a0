"""omni_env.engine.threads: row ranges per thread (threaded cores equal one range: test_core)."""

from __future__ import annotations

import itertools

import pytest

from omni_env.engine import threads


@pytest.mark.parametrize("n", [1, 2, 3, 255, 256, 1001])
@pytest.mark.parametrize("k", [1, 2, 3, 8])
def test_split_covers_every_row_once(n, k, monkeypatch):
    monkeypatch.setattr(threads, "workers", lambda: k)
    ranges = threads.split(n, 256)
    assert ranges[0][0] == 0 and ranges[-1][1] == n
    assert all(a1 == b0 for (_, a1), (b0, _) in itertools.pairwise(ranges))
    assert all(r1 > r0 for r0, r1 in ranges)
    assert len(ranges) == (min(k, n) if n >= 256 else 1)
    sizes = [r1 - r0 for r0, r1 in ranges]
    assert max(sizes) - min(sizes) <= 1  # balanced
    assert len(threads.split(n, 1, limit=2)) == min(k, n, 2)


def test_split_in_one_range_when_threads_are_off(monkeypatch):
    monkeypatch.setattr(threads, "workers", lambda: 4)
    threads.set_parallel(False)
    try:
        assert threads.split(10**6, 1) == [(0, 10**6)]
    finally:
        threads.set_parallel(True)
    assert len(threads.split(10**6, 1)) == 4
