"""omni_env.engine.threads: row ranges per thread, and kernels in threads equal one range."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from omni_env import threads
from omni_env.model.geometry import HAVE_NUMBA, sweep_circle
from omni_env.wallmap import WallMap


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


def test_run_ranges_returns_results_in_range_order(monkeypatch):
    monkeypatch.setattr(threads, "workers", lambda: 3)
    out = np.zeros(10)

    def kernel(r0, r1, value):
        out[r0:r1] = value + r0
        return (r0, r1)

    ranges = threads.split(10, 1)
    assert threads.run_ranges(kernel, ranges, 0.5) == ranges
    assert ranges == [(0, 3), (3, 6), (6, 10)]
    np.testing.assert_array_equal(out, [0.5] * 3 + [3.5] * 3 + [6.5] * 4)


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_sweep_in_threads_equals_numpy():
    """5000 circles (>= raycast.PARALLEL_MIN_RAYS): ranges in threads, the numpy answer."""
    walls = WallMap.from_rows(horizontal=[(0.0, 0.0, 2.0, 1), (2.0, 0.0, 2.0, 0)],
                              vertical=[(0.0, 0.0, 2.0, 1), (2.0, 0.0, 2.0, 0),
                                        (1.0, 0.5, 1.5, 1)])
    rng = np.random.default_rng(2)
    p = rng.uniform(0.2, 1.8, (5000, 2))
    dp = rng.uniform(-0.5, 0.5, (5000, 2))
    assert len(threads.split(5000, 4096)) == threads.workers()
    t_np, n_np = sweep_circle(p, dp, 0.09, walls, backend="numpy")
    t_nb, n_nb = sweep_circle(p, dp, 0.09, walls, backend="numba")
    assert (t_np < 1).any() and (t_np == 1).any()
    np.testing.assert_allclose(t_nb, t_np, rtol=0, atol=1e-12)
    hit = t_np < 1
    np.testing.assert_allclose(n_nb[hit], n_np[hit], rtol=0, atol=1e-12)


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_a_strided_plant_state_steps_like_a_contiguous_one():
    """The component kernels take their arrays without reference counts when C-contiguous
    (arena.uncounted) and as they are otherwise: a state of strided views (every other row of
    bigger arrays) steps to the same numbers, in threads, and is written in place."""
    from omni_env import WORLDS_DIR
    from omni_env.sim_plant import PlantParams, PlantState, plant_step_batch, reset_rows
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    params = PlantParams.from_robot(world.robot, slip_std=0.05)
    n = 300  # ranges in threads
    start = np.tile(world.start, (n, 1))
    dense = PlantState.zeros(n, params.n_sensors)
    big = PlantState.zeros(2 * n, params.n_sensors)
    strided = PlantState(**{k: getattr(big, k)[::2] for k in
                            ("pose", "wheel", "enc_rem", "t", "seq", "ir_delay")})
    assert not strided.pose.flags.c_contiguous
    refs = np.random.default_rng(1).uniform(-0.5, 0.5, (n, 3))
    outs = []
    for state in (dense, strided):
        reset_rows(state, slice(None), start, world.walls, params)
        rng = np.random.default_rng(2)
        for _ in range(5):
            out = plant_step_batch(state, refs, world.walls, params, slip_rng=rng, sensor_rng=rng)
        outs.append((state.pose.copy(), out.ir_adc.copy(), out.encoders.copy()))
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(big.pose[::2], outs[1][0])  # written into the views
    assert not np.array_equal(outs[0][0], start)
