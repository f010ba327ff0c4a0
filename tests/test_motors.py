"""Wheel speed loop (lag, acceleration limit, saturation), slip factors and encoder counting."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from omni_env.model.motors import encoder_counts, lag_gain, motor_step, slip_factors
from omni_env.robot import WheelParams

W = WheelParams()


def run_period_counts(speed0: np.ndarray, ref: np.ndarray, seconds: float):
    """Speed loop every 10 ms, encoders read every 40 ms; returns total counts and true travel."""
    speed = speed0.astype(float).copy()
    rem = np.zeros_like(speed)
    total = np.zeros(speed.shape, dtype=np.int64)
    travel_total = np.zeros_like(speed)
    for _ in range(round(seconds / 0.04)):
        travel = np.zeros_like(speed)
        for _ in range(4):
            motor_step(speed, ref, W, out=speed)
            travel += speed * W.loop_dt
        counts, rem = encoder_counts(travel, rem, W.metres_per_count)
        total += counts
        travel_total += travel
    return total, travel_total


def test_ten_seconds_constant_speed_counts() -> None:
    v = np.array([0.5, -0.3, 1.0])
    total, _ = run_period_counts(v, v, 10.0)
    expected = np.abs(v) * 10.0 / (2 * math.pi * W.radius) * W.ppr * np.sign(v)
    assert np.all(np.abs(total - expected) <= 1.0)
    assert total[0] == pytest.approx(19894, abs=1)


def test_no_count_lost_from_rest_with_lag() -> None:
    ref = np.array([[0.7, -0.2, 0.05], [1.0, 1.0, -1.0]])
    total, travel = run_period_counts(np.zeros_like(ref), ref, 10.0)
    np.testing.assert_allclose(total, travel / W.metres_per_count, atol=1.0)


def test_encoder_remainder_carried() -> None:
    rng = np.random.default_rng(0)
    steps = rng.normal(scale=0.003, size=(2000, 3))
    rem = np.zeros(3)
    total = np.zeros(3, dtype=np.int64)
    for s in steps:
        c, rem = encoder_counts(s, rem, W.metres_per_count)
        assert c.dtype == np.int64
        assert np.all((rem >= 0.0) & (rem < 1.0))
        total += c
    exact = steps.sum(axis=0) / W.metres_per_count
    np.testing.assert_array_equal(total, np.floor(exact + 1e-9).astype(np.int64))


def test_first_order_lag_below_accel_limit() -> None:
    ref = np.full(3, 0.05)  # small step: dv per tick < max_accel * dt
    speed = np.zeros(3)
    for k in range(1, 11):
        speed = motor_step(speed, ref, W)
        expected = 0.05 * (1.0 - math.exp(-k * W.loop_dt / W.motor_tau))
        np.testing.assert_allclose(speed, expected, rtol=1e-12)
    assert lag_gain(0.01, 0.03) == pytest.approx(1 - math.exp(-1 / 3))
    assert lag_gain(0.01, 0.0) == 1.0


def test_acceleration_limit_and_saturation() -> None:
    speed = np.zeros(3)
    ref = np.array([1.0, -1.0, 3.0])
    for k in range(1, 4):
        speed = motor_step(speed, ref, W)
        # the lag asks for 28 % of the error, the limit allows 0.04 m/s per tick
        np.testing.assert_allclose(np.abs(speed), 0.04 * k)
    for _ in range(200):
        speed = motor_step(speed, ref, W)
        assert np.all(np.abs(speed) <= W.max_speed)
    np.testing.assert_allclose(speed, [1.0, -1.0, 1.0])  # 3.0 saturates at the rim limit


def test_no_lag_motor_follows_instantly_within_limits() -> None:
    fast = dataclasses.replace(W, motor_tau=0.0, max_accel=1e9)
    np.testing.assert_allclose(motor_step(np.zeros(3), np.array([0.3, -2.0, 0.0]), fast),
                               [0.3, -1.0, 0.0])


def test_batched_in_place() -> None:
    speed = np.zeros((5, 3))
    ref = np.random.default_rng(1).uniform(-1, 1, (5, 3))
    out = motor_step(speed, ref, W, out=speed)
    assert out is speed and speed.shape == (5, 3) and np.any(speed != 0)


def test_slip_factors() -> None:
    f = slip_factors(np.random.default_rng(2), (20000, 3), 0.05)
    assert f.shape == (20000, 3)
    assert np.mean(f) == pytest.approx(1.0, abs=0.002)
    assert np.std(f) == pytest.approx(0.05, rel=0.03)
    np.testing.assert_array_equal(f, slip_factors(np.random.default_rng(2), (20000, 3), 0.05))
    np.testing.assert_array_equal(slip_factors(np.random.default_rng(2), (2, 3), 0.0), 1.0)
    with pytest.raises(ValueError):
        slip_factors(np.random.default_rng(2), (2, 3), -0.1)


def test_slip_factors_into_a_buffer() -> None:
    buf = np.full((4, 7, 3), np.nan)
    f = slip_factors(np.random.default_rng(3), (4, 7, 3), 0.05, out=buf)
    assert f is buf
    np.testing.assert_array_equal(f, slip_factors(np.random.default_rng(3), (4, 7, 3), 0.05))
    with pytest.raises(ValueError):
        slip_factors(np.random.default_rng(3), (4, 7, 3), 0.05, out=np.empty((4, 7)))


def test_slip_factors_from_given_normals() -> None:
    z = np.random.default_rng(4).standard_normal((4, 7, 3))
    np.testing.assert_array_equal(slip_factors(None, (4, 7, 3), 0.05, normals=z),
                                  slip_factors(np.random.default_rng(4), (4, 7, 3), 0.05))
    buf = np.empty((4, 7, 3))
    f = slip_factors(None, (4, 7, 3), 0.1, out=buf, normals=z)
    assert f is buf
    np.testing.assert_allclose(f, 1.0 + 0.1 * z, rtol=0, atol=1e-15)
    with pytest.raises(ValueError):
        slip_factors(None, (4, 7, 3), 0.05, normals=z[:2])
    with pytest.raises(ValueError):
        slip_factors(None, (4, 7, 3), 0.05)
