"""The pose EKF: filterpy wrapper, batched numpy twin, Jacobians, Q model."""

import inspect
import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from omni_env.model.ekf import (
    OdometryNoise,
    PoseEKF,
    ekf_predict,
    ekf_update,
    odometry_covariance,
    process_noise,
)
from omni_env.model.kinematics import motion_jacobian, motion_jacobian_delta, motion_model
from omni_env.robot import default_robot

P0 = np.diag([1e-4, 2e-4, 3e-4])


def test_filterpy_shape_trap_and_our_state_stays_1d():
    # the trap: filterpy starts x as (3, 1); with a 1-D z the update broadcasts x to (3, 3)
    raw = ExtendedKalmanFilter(dim_x=3, dim_z=3)
    assert raw.x.shape == (3, 1)
    raw.update(np.array([0.1, 0.2, 0.3]), HJacobian=lambda x: np.eye(3), Hx=lambda x: x)
    assert raw.x.shape != (3, 1) and raw.x.shape != (3,)
    # ours: 1-D from the start and through every step
    ekf = PoseEKF(np.zeros(3), P0)
    assert ekf.filter.x.shape == (3,)
    for k in range(20):
        ekf.predict(np.array([0.01, 0.002, 0.01]), 1e-6 * np.eye(3))
        assert ekf.filter.x.shape == (3,) and ekf.filter.P.shape == (3, 3)
        r = [1e-4, np.inf, 1e-4] if k % 2 else [np.inf, np.inf, 1e-4]
        ekf.update(np.array([0.01 * k, np.nan, 0.01 * k]), np.array(r))
        assert ekf.filter.x.shape == (3,) and ekf.filter.P.shape == (3, 3)
    with pytest.raises(ValueError):
        PoseEKF(np.zeros((3, 1)), P0)


def test_motion_jacobians_vs_finite_differences():
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(100):
        pose = rng.uniform([-1, -1, -math.pi], [1, 1, math.pi])
        delta = rng.uniform([-0.04, -0.04, -0.2], [0.04, 0.04, 0.2])
        F = motion_jacobian(pose, delta)
        G = motion_jacobian_delta(pose, delta)
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            fd = (motion_model(pose + e, delta) - motion_model(pose - e, delta)) / (2 * h)
            fd[2] = math.remainder(fd[2] * 2 * h, 2 * math.pi) / (2 * h)
            np.testing.assert_allclose(F[:, j], fd, atol=1e-8)
            fd = (motion_model(pose, delta + e) - motion_model(pose, delta - e)) / (2 * h)
            fd[2] = math.remainder(fd[2] * 2 * h, 2 * math.pi) / (2 * h)
            np.testing.assert_allclose(G[:, j], fd, atol=1e-8)


def test_printed_eq15_vs_the_true_jacobian():
    from omni_env.model.kinematics import body_velocity, body_velocity_robot

    # the paper's layout of eq. 13: b = (0, 120, 240) deg
    b = np.radians([0.0, 120.0, 240.0])
    L, T, theta, h = 0.09, 0.04, 0.3, 1e-6

    def dvel_dtheta(V):  # d/dtheta of the world velocity B(theta)^-1 V (eq. 13 inverted)
        return (body_velocity(V, theta + h, b, L) - body_velocity(V, theta - h, b, L)) / (2 * h)

    # the printed eq. 15 entries are the wheel-3 coefficients of that derivative with V3 dropped
    s3 = math.sin(math.pi / 3)
    printed = np.array(
        [
            -math.sin(theta) / (2 * s3) + math.cos(theta) / (2 * (1 + math.cos(math.pi / 3))),
            math.cos(theta) / (2 * s3) + math.sin(theta) / (2 * (1 + math.cos(math.pi / 3))),
        ]
    )
    np.testing.assert_allclose(dvel_dtheta(np.array([0.0, 0.0, 1.0]))[:2], printed, atol=1e-8)
    # the true A* theta column is (d B^-1 / d theta) V: proportional to the wheel speeds ...
    V = np.array([0.3, -0.2, 0.1])
    A_col = dvel_dtheta(V)[:2]
    vw = body_velocity(V, theta, b, L)
    np.testing.assert_allclose(A_col, [-vw[1], vw[0]], atol=1e-8)  # (-ydot, xdot)
    # ... and F (eq. 17) of the integrated model is I + A* T to first order in T
    delta = T * body_velocity_robot(V, b, L)
    F = motion_jacobian(np.array([0.0, 0.0, theta]), delta)
    np.testing.assert_allclose(F[:2, 2], A_col * T, atol=T**2 * 1.0)
    # standing still there is no coupling at all; the printed matrix would still couple theta
    np.testing.assert_array_equal(motion_jacobian(np.array([0, 0, theta]), np.zeros(3)), np.eye(3))
    assert np.all(np.abs(printed * T) > 1e-3)


def test_restricted_update_by_hand():
    P = np.array([[4e-4, 1e-4, 0.0], [1e-4, 9e-4, 2e-5], [0.0, 2e-5, 1e-4]])
    x = np.array([1.0, 2.0, 0.5])
    ekf = PoseEKF(x, P)
    z = np.array([1.01, np.nan, np.nan])
    assert ekf.update(z, np.array([1e-4, np.inf, np.inf]))
    # scalar measurement of x only: K = P[:, 0] / (P00 + r)
    K = P[:, 0] / (4e-4 + 1e-4)
    np.testing.assert_allclose(ekf.x, x + K * 0.01, rtol=1e-12)
    IKH = np.eye(3) - np.outer(K, [1, 0, 0])
    np.testing.assert_allclose(ekf.P, IKH @ P @ IKH.T + 1e-4 * np.outer(K, K), rtol=1e-12)
    # two components (x, theta): R and H shrink to 2 x 2 and 2 x 3
    ekf2 = PoseEKF(x, P)
    ekf2.update(np.array([1.01, np.nan, 0.52]), np.array([1e-4, np.inf, 4e-4]))
    H = np.eye(3)[[0, 2]]
    R = np.diag([1e-4, 4e-4])
    K2 = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    np.testing.assert_allclose(ekf2.x, x + K2 @ np.array([0.01, 0.02]), rtol=1e-12)
    assert ekf2.filter.K.shape == (3, 2) and ekf2.filter.S.shape == (2, 2)
    # nothing finite: no update at all
    ekf3 = PoseEKF(x, P)
    assert not ekf3.update(np.full(3, np.nan), np.full(3, np.inf))
    np.testing.assert_array_equal(ekf3.x, x)
    np.testing.assert_array_equal(ekf3.P, P)


def test_heading_innovation_and_state_wrapped():
    P = np.diag([1e-4, 1e-4, 1e-2])
    ekf = PoseEKF(np.array([0.0, 0.0, math.pi - 0.01]), P)
    ekf.update(np.array([np.nan, np.nan, -math.pi + 0.01]), np.array([np.inf, np.inf, 1e-2]))
    # innovation +0.02 across the cut (not -2 pi + 0.02); half of it: theta -> pi (wrapped)
    assert abs(abs(ekf.x[2]) - math.pi) < 1e-12
    assert -math.pi < ekf.x[2] <= math.pi
    assert abs(ekf.filter.y[0] - 0.02) < 1e-12


def test_filterpy_update_is_joseph_form():
    src = inspect.getsource(ExtendedKalmanFilter.update)
    assert "I_KH = self._I - dot(self.K, H)" in src
    assert "dot(I_KH, self.P).dot(I_KH.T) + dot(self.K, R).dot(self.K.T)" in src
    # and numerically: with a deliberately non-optimal gain the Joseph form is what comes out
    f = ExtendedKalmanFilter(dim_x=3, dim_z=3)
    f.x = np.zeros(3)
    f.P = P0.copy()
    R = np.diag([2e-4, 1e-4, 5e-4])
    f.update(np.array([0.01, 0.0, 0.0]), HJacobian=lambda x: np.eye(3), Hx=lambda x: x, R=R)
    K = P0 @ np.linalg.inv(P0 + R)
    IKH = np.eye(3) - K
    np.testing.assert_allclose(f.P, IKH @ P0 @ IKH.T + K @ R @ K.T, rtol=1e-12)


def _random_step(rng):
    delta = rng.uniform([-0.02, -0.02, -0.1], [0.02, 0.02, 0.1])
    z = rng.normal(0, 0.01, 3)
    r = rng.uniform(1e-5, 1e-3, 3)
    r[rng.random(3) < 0.4] = np.inf
    z[~np.isfinite(r)] = np.nan
    return delta, z, r


def test_covariance_spd_over_many_steps():
    rng = np.random.default_rng(5)
    robot = default_robot()
    noise = OdometryNoise.for_wheels(robot.wheels)
    from omni_env.model.kinematics import wheel_matrix_robot

    Minv = np.linalg.inv(wheel_matrix_robot(robot.wheels.angles_array, robot.wheels.center_dist))
    ekf = PoseEKF(np.zeros(3), P0)
    for _ in range(3000):
        delta, z, r = _random_step(rng)
        travel = np.linalg.solve(Minv, delta)
        Q = process_noise(ekf.x, delta, travel, Minv, noise)
        ekf.predict(delta, Q)
        P = ekf.P
        assert np.array_equal(P, P.T) and np.linalg.eigvalsh(P).min() > 0
        ekf.update(ekf.x + z, r)
        P = ekf.P
        assert np.array_equal(P, P.T) and np.linalg.eigvalsh(P).min() > 0


def test_full_r_update_by_hand_and_restricted():
    P = np.array([[4e-4, 1e-4, 0.0], [1e-4, 9e-4, 2e-5], [0.0, 2e-5, 1e-4]])
    x = np.array([1.0, 2.0, 0.5])
    R = np.array([[1e-4, 0, 3e-5], [0, np.inf, 0], [3e-5, 0, 4e-4]])
    z = np.array([1.01, np.nan, 0.52])
    ekf = PoseEKF(x, P)
    ekf.update(z, R)
    H = np.eye(3)[[0, 2]]
    Rm = np.array([[1e-4, 3e-5], [3e-5, 4e-4]])
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + Rm)
    np.testing.assert_allclose(ekf.x, x + K @ np.array([0.01, 0.02]), rtol=1e-12)
    IKH = np.eye(3) - K @ H
    np.testing.assert_allclose(ekf.P, IKH @ P @ IKH.T + K @ Rm @ K.T, rtol=1e-12)
    xb, Pb = ekf_update(x[None], P[None], z[None], R[None])
    np.testing.assert_allclose(xb[0], ekf.x, rtol=1e-12)
    np.testing.assert_allclose(Pb[0], ekf.P, rtol=1e-12)
    with pytest.raises(ValueError, match="covariance"):
        ekf_update(x[None], P[None], z[None], np.ones((1, 2)))


def test_batched_equals_pose_ekf():
    rng = np.random.default_rng(11)
    n = 8
    x0 = rng.uniform([0, 0, -math.pi], [2, 2, math.pi], (n, 3))
    P = np.repeat(P0[None], n, 0)
    x = x0.copy()
    singles = [PoseEKF(x0[i], P0) for i in range(n)]
    for k in range(300):
        steps = [_random_step(rng) for _ in range(n)]
        delta = np.array([s[0] for s in steps])
        z = np.array([s[1] for s in steps]) + x
        r = np.array([s[2] for s in steps])
        if k % 2:  # a full R with a cross term between y and theta
            c = 0.5 * np.sqrt(np.where(np.isfinite(r[:, 1] * r[:, 2]), r[:, 1] * r[:, 2], 0))
            r = np.where(np.eye(3, dtype=bool), r[:, :, None], 0.0)
            r[:, 1, 2] = r[:, 2, 1] = c
        if k % 50 == 0:
            z[:, 2] = math.pi - 1e-3  # measurements near the cut
        Q = np.repeat((1e-6 * np.eye(3))[None], n, 0)
        x, P = ekf_predict(x, P, delta, Q)
        rd = r if r.ndim == 2 else np.diagonal(r, axis1=1, axis2=2)
        z[:, 2] = np.where(np.isfinite(rd[:, 2]), z[:, 2], np.nan)
        x, P = ekf_update(x, P, z, r)
        for i, e in enumerate(singles):
            e.predict(delta[i], Q[i])
            e.update(z[i], r[i])
    for i, e in enumerate(singles):
        dx = e.x - x[i]
        dx[2] = math.remainder(dx[2], 2 * math.pi)
        np.testing.assert_allclose(dx, 0.0, atol=1e-9)
        np.testing.assert_allclose(e.P, P[i], atol=1e-9, rtol=1e-9)


def test_q_model():
    robot = default_robot()
    from omni_env.model.kinematics import wheel_matrix_robot

    M = wheel_matrix_robot(robot.wheels.angles_array, robot.wheels.center_dist)
    Minv = np.linalg.inv(M)
    noise = OdometryNoise(count=robot.wheels.metres_per_count, slip=0.05, q_xy=0.0, q_theta=0.0)
    # standing still: quantization only, count^2/12 on each wheel
    C0 = odometry_covariance(np.zeros(3), Minv, noise)
    np.testing.assert_allclose(C0, noise.count**2 / 12 * Minv @ Minv.T, rtol=1e-12, atol=1e-20)
    # moving: slip proportional to each wheel's travel, mapped through the inverse of eq. 13
    travel = np.array([0.01, -0.01, 0.0])
    W = np.diag(noise.count**2 / 12 + (0.05 * travel) ** 2)
    pose = np.array([0.5, 0.5, 1.0])
    delta = Minv @ travel
    G = motion_jacobian_delta(pose, delta)
    np.testing.assert_allclose(
        process_noise(pose, delta, travel, Minv, noise),
        G @ Minv @ W @ Minv.T @ G.T,
        rtol=1e-12,
        atol=1e-20,
    )
    # batched over leading dims
    Q = process_noise(
        np.tile(pose, (2, 4, 1)), np.tile(delta, (2, 4, 1)), np.tile(travel, (2, 4, 1)), Minv, noise
    )
    assert Q.shape == (2, 4, 3, 3)


def test_prepared_predict_and_cov_update_equal_the_plain_calls():
    """PoseEKF.predict_prepared / update_cov (the Localizer's fast path) == predict / update."""
    rng = np.random.default_rng(12)
    a, b = PoseEKF(np.array([0.3, 0.2, 3.1]), P0), PoseEKF(np.array([0.3, 0.2, 3.1]), P0)
    for _ in range(200):
        delta, z, r = _random_step(rng)
        z = z + a.x
        Q = 1e-6 * np.eye(3)
        a.predict(delta, Q)
        b.predict_prepared(motion_jacobian(b.x, delta), Q, delta, motion_model(b.x, delta))
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.P, b.P)
        R = np.where(np.eye(3, dtype=bool), r[:, None], 0.0)
        assert a.update(z, r) == b.update_cov(z, R)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.P, b.P)
    with pytest.raises(ValueError, match="r > 0"):
        b.update_cov(np.zeros(3), np.diag([0.0, np.inf, np.inf]))


def test_closed_form_inverse():
    from omni_env.model.ekf import inv3

    rng = np.random.default_rng(13)
    A = rng.normal(size=(2, 50, 3, 3))
    S = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(3)  # SPD, like the innovation covariance
    Si = inv3(S)
    np.testing.assert_allclose(Si @ S, np.broadcast_to(np.eye(3), S.shape), atol=1e-10)
    np.testing.assert_allclose(Si, np.linalg.inv(S), rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(inv3(np.diag([2.0, 4.0, 0.5])), np.diag([0.5, 0.25, 2.0]))
