"""The reality-gap effects against hand-computed values and independent derivations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omni_env.model.effects import (
    adc_sample_noise,
    cone_rays,
    dropouts_and_outliers,
    latency_shift,
    mix_cone,
    pose_at,
    stalled_rim_travel,
    true_wheel_matrix,
)


@pytest.mark.parametrize("hold", [0.0, 0.3, 1.0])
def test_held_noise_keeps_the_variance_of_the_mean(hold):
    rng = np.random.default_rng(0)
    n, S, var_v = 200_000, 10, 4e-4
    e = adc_sample_noise(rng.standard_normal((n, S)), rng.standard_normal(n),
                         np.full(n, var_v), hold)
    assert e.mean(axis=1).var() == pytest.approx(var_v, rel=0.02)
    c = np.corrcoef(e[:, 0], e[:, 1])[0, 1]
    assert c == pytest.approx(hold, abs=0.01)


def test_hold_zero_is_todays_per_sample_noise():
    # today's adc_sums: each sample N(0, S var_v)
    z = np.arange(10.0)[None] / 10
    e = adc_sample_noise(z, np.zeros(1), np.array([2e-4]), 0.0)
    assert np.allclose(e, math.sqrt(10 * 2e-4) * z)
    with pytest.raises(ValueError):
        adc_sample_noise(z, np.zeros(1), np.array([2e-4]), 1.5)


def test_cone_one_ray_is_the_axis():
    off, w = cone_rays(math.radians(2), 1)
    assert off.tolist() == [0.0] and w.tolist() == [1.0]
    off, w = cone_rays(0.1, 3)
    assert np.allclose(off, [-0.1, 0, 0.1]) and np.isclose(w.sum(), 1.0)


def test_mix_cone_by_hand():
    w = np.full(2, 0.5)
    # two rays at 0.2 m and 0.4 m: power 1/0.04 = 25 and 1/0.16 = 6.25 (x0.5 each)
    # centroid sum(p/d) = 0.5 (125 + 15.625); d_eff = (25 + 6.25) / (125 + 15.625)
    assert mix_cone(np.array([0.2, 0.4]), w) == pytest.approx(31.25 / 140.625)
    assert mix_cone(np.array([0.3, np.inf]), w) == pytest.approx(0.3)
    assert mix_cone(np.array([np.inf, np.inf]), w) == np.inf
    assert mix_cone(np.array([[0.25]]), np.ones(1))[0] == 0.25
    # the mix lies between the nearest and the farthest return, nearer the near one
    d = mix_cone(np.array([0.1, 0.5, 0.9]), np.full(3, 1 / 3))
    assert 0.1 < d < (0.1 + 0.5 + 0.9) / 3


def test_dropouts_and_outliers():
    d = np.array([0.3, 0.3, 0.3, 0.3])
    u = np.array([[0.001, 0.9, 0.5], [0.9, 0.001, 0.5], [0.001, 0.001, 0.5], [0.9, 0.9, 0.5]])
    out = dropouts_and_outliers(d, u, 0.01, 0.01, np.full(4, 0.1), np.full(4, 0.9))
    assert out.tolist() == [np.inf, 0.5, np.inf, 0.3]


def test_true_wheel_matrix_nominal_and_stall():
    b = np.radians([-60.0, 60.0, 180.0])
    M = true_wheel_matrix(b, np.full(3, 0.09))
    # eq. 13 at theta = 0, row by row: (-sin b, cos b, L)
    assert np.allclose(M[0], [math.sin(math.radians(60)), 0.5, 0.09])
    assert np.allclose(M[2], [0.0, -1.0, 0.09])
    # the body did not move: no wheel rolls; it moved by delta: encoders count M delta / scale
    assert np.allclose(stalled_rim_travel(np.zeros(3), M, np.ones(3)), 0.0)
    delta = np.array([0.01, 0.0, 0.0])
    scale = np.array([1.01, 1.0, 0.99])
    assert np.allclose(stalled_rim_travel(delta, M, scale), (M @ delta) / scale)


def test_pose_at_interpolates_across_the_wrap():
    times = np.array([0.0, 0.01, 0.02])
    poses = np.array([[0.0, 0.0, 3.1], [0.01, 0.0, -3.1], [0.02, 0.0, -3.0]])
    p = pose_at(times, poses, 0.005)
    assert p[0] == pytest.approx(0.005)
    assert abs(abs(p[2]) - math.pi) < 1e-9  # halfway between 3.1 and -3.1 the short way: pi
    assert np.allclose(pose_at(times, poses, -1.0), poses[0])
    assert np.allclose(pose_at(times, poses, 1.0), poses[-1])


def test_latency_shift_sums_whole_and_partial_periods():
    steps = np.array([[0.01, 0, 0], [0.02, 0, 0], [0.04, 0, 0.1]])
    assert np.allclose(latency_shift(steps, 0.0, 0.04), 0.0)
    assert np.allclose(latency_shift(steps, 0.02, 0.04), [0.02, 0, 0.05])
    assert np.allclose(latency_shift(steps, 0.06, 0.04), [0.05, 0, 0.1])
    assert np.allclose(latency_shift(steps, 1.0, 0.04), steps.sum(axis=0))
