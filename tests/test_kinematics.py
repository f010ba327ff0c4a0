"""Eq. 13 (omni kinematics) both ways, the wheel clip and the motion model's Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omni_env.model.kinematics import (
    body_velocity,
    body_velocity_robot,
    clip_wheels,
    motion_jacobian,
    motion_jacobian_delta,
    motion_model,
    robot_to_world,
    wheel_speeds,
    wheel_speeds_robot,
    world_to_robot,
    wrap_angle,
)

L = 0.09
PAPER_B = np.radians([0.0, 120.0, 240.0])
SIMTWO_B = np.radians([-60.0, 60.0, 180.0])


def eq13_printed(theta: float, L: float) -> np.ndarray:
    """The matrix of eq. 13 exactly as printed in the paper."""
    p3 = math.pi / 3
    return np.array(
        [
            [-math.sin(theta), math.cos(theta), L],
            [-math.sin(p3 - theta), -math.cos(p3 - theta), L],
            [math.sin(p3 + theta), -math.cos(p3 + theta), L],
        ]
    )


@pytest.mark.parametrize("theta", [0.0, 0.3, math.pi / 2, 2.0, -2.7, math.pi])
def test_eq13_as_printed(theta: float) -> None:
    rng = np.random.default_rng(0)
    for vel in rng.normal(size=(5, 3)):
        expected = eq13_printed(theta, L) @ vel
        np.testing.assert_allclose(wheel_speeds(vel, theta, PAPER_B, L), expected, atol=1e-12)


def test_eq13_batched_headings() -> None:
    rng = np.random.default_rng(1)
    thetas = rng.uniform(-math.pi, math.pi, 7)
    vel = rng.normal(size=(7, 3))
    got = wheel_speeds(vel, thetas, PAPER_B, L)
    expected = np.stack([eq13_printed(t, L) @ v for t, v in zip(thetas, vel)])
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_simtwo_forward_and_turn() -> None:
    # wheels (+1, -1, 0): straight forward (robot +x), no sideways motion, no rotation
    fwd = body_velocity_robot(np.array([1.0, -1.0, 0.0]), SIMTWO_B, L)
    assert fwd[0] == pytest.approx(1.0 / math.sin(math.radians(60.0)))
    assert fwd[1] == pytest.approx(0.0, abs=1e-12)
    assert fwd[2] == pytest.approx(0.0, abs=1e-12)
    # wheels (-1, -1, -1): turn in place, clockwise at 1 / L rad/s
    turn = body_velocity_robot(np.array([-1.0, -1.0, -1.0]), SIMTWO_B, L)
    np.testing.assert_allclose(turn, [0.0, 0.0, -1.0 / L], atol=1e-12)
    # the same in the world frame at any heading: forward is along the heading
    th = 0.7
    w = body_velocity(np.array([1.0, -1.0, 0.0]), th, SIMTWO_B, L)
    np.testing.assert_allclose(w[:2] / np.linalg.norm(w[:2]), [math.cos(th), math.sin(th)])


@pytest.mark.parametrize("angles", [PAPER_B, SIMTWO_B])
def test_forward_inverse_identity(angles: np.ndarray) -> None:
    rng = np.random.default_rng(2)
    vel = rng.normal(size=(20, 3))
    th = rng.uniform(-4, 4, 20)
    np.testing.assert_allclose(body_velocity(wheel_speeds(vel, th, angles, L), th, angles, L), vel,
                               atol=1e-12)
    wheels = rng.normal(size=(20, 3))
    np.testing.assert_allclose(wheel_speeds(body_velocity(wheels, th, angles, L), th, angles, L),
                               wheels, atol=1e-12)
    np.testing.assert_allclose(
        body_velocity_robot(wheel_speeds_robot(vel, angles, L), angles, L), vel, atol=1e-12)


def test_robot_world_frames_consistent() -> None:
    rng = np.random.default_rng(3)
    vel_r = rng.normal(size=(10, 3))
    th = rng.uniform(-4, 4, 10)
    # world-frame eq. 13 of the rotated velocity equals the robot-frame form
    np.testing.assert_allclose(wheel_speeds(robot_to_world(vel_r, th), th, SIMTWO_B, L),
                               wheel_speeds_robot(vel_r, SIMTWO_B, L), atol=1e-12)
    np.testing.assert_allclose(world_to_robot(robot_to_world(vel_r, th), th), vel_r, atol=1e-12)


def test_clip_keeps_direction() -> None:
    w = np.array([[2.0, -1.0, 0.5], [0.3, 0.2, -0.1], [-4.0, 4.0, 1.0]])
    c = clip_wheels(w, 1.0)
    assert np.all(np.max(np.abs(c), axis=1) <= 1.0 + 1e-12)
    np.testing.assert_allclose(c[1], w[1])  # already within the limit: unchanged
    for row_w, row_c in zip(w, c):
        # one common factor: the body velocity keeps its direction (parallel vectors)
        bw = body_velocity_robot(row_w, SIMTWO_B, L)
        bc = body_velocity_robot(row_c, SIMTWO_B, L)
        np.testing.assert_allclose(np.cross(bw, bc), 0.0, atol=1e-12)
        assert np.dot(bw, bc) > 0
    np.testing.assert_allclose(c[0], w[0] / 2.0)


def test_wrap_angle() -> None:
    a = np.array([0.0, math.pi, -math.pi, 3 * math.pi, 7.0, -7.0])
    w = wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)


def test_motion_model_straight_and_arc() -> None:
    # pure translation in the robot frame at heading pi/2: world +y
    p = motion_model(np.array([1.0, 2.0, math.pi / 2]), np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(p, [1.0, 2.1, math.pi / 2], atol=1e-12)
    # midpoint rule: chord direction at theta + dtheta / 2
    p = motion_model(np.array([0.0, 0.0, 0.0]), np.array([0.1, 0.0, 0.4]))
    np.testing.assert_allclose(p, [0.1 * math.cos(0.2), 0.1 * math.sin(0.2), 0.4], atol=1e-12)


def _num_jac(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = eps
        cols.append((f(x + e) - f(x - e)) / (2 * eps))
    return np.stack(cols, -1)


def test_motion_jacobians_vs_finite_differences() -> None:
    rng = np.random.default_rng(4)
    for _ in range(10):
        pose = np.array([*rng.normal(size=2), rng.uniform(-3, 3)])
        delta = rng.normal(scale=[0.05, 0.05, 0.3])
        # keep theta away from the wrap so the finite difference is smooth
        F = motion_jacobian(pose, delta)
        G = motion_jacobian_delta(pose, delta)
        Fn = _num_jac(lambda p, d=delta: _unwrapped_model(p, d), pose)
        Gn = _num_jac(lambda d, p=pose: _unwrapped_model(p, d), delta)
        np.testing.assert_allclose(F, Fn, atol=1e-8)
        np.testing.assert_allclose(G, Gn, atol=1e-8)
    # batched shapes
    poses = rng.normal(size=(4, 3))
    deltas = rng.normal(size=(4, 3))
    assert motion_jacobian(poses, deltas).shape == (4, 3, 3)
    assert motion_jacobian_delta(poses, deltas).shape == (4, 3, 3)


def _unwrapped_model(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    out = motion_model(pose, delta)
    out[2] = pose[2] + delta[2]  # the model's heading without the wrap
    return out


def test_wrap_angle_scalar_fast_path_is_the_array_formula() -> None:
    # floats take Python's % (fmod with the sign of the divisor, like np.mod): bit-identical
    rng = np.random.default_rng(0)
    k = np.arange(-20, 21) * math.pi
    a = np.concatenate([rng.uniform(-50, 50, 5000), k, np.nextafter(k, 1), np.nextafter(k, -1),
                        [0.0, -0.0, 1e-300, -1e-300, 1e12]])
    ref = np.pi - np.mod(np.pi - a, 2.0 * np.pi)  # the original definition
    np.testing.assert_array_equal(wrap_angle(a), ref)
    for v, r in zip(a, ref):
        for x in (float(v), np.float64(v)):
            w = wrap_angle(x)
            assert type(w) is float and w == r
    assert math.isnan(wrap_angle(math.nan)) and type(wrap_angle(3)) is float
    b = a.copy()
    wrap_angle(b)
    np.testing.assert_array_equal(a, b)  # the input is not modified


def test_kernel_wrap_equals_wrap_angle_bit_for_bit() -> None:
    from omni_env.engine import localizer, plant

    k = np.arange(-8, 9) * math.pi
    a = np.concatenate([np.random.default_rng(1).uniform(-40, 40, 20000), k,
                        np.nextafter(k, 10), np.nextafter(k, -10), [0.0, -0.0, 1e-300, 1e15]])
    want = wrap_angle(a)
    for wrap in (localizer._wrap, plant._wrap):  # the localizer's and the plant's heading
        np.testing.assert_array_equal(np.array([wrap(v) for v in a]), want)
        assert math.isnan(wrap(math.nan))
