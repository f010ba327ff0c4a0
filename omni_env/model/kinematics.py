"""Omni-wheel kinematics (paper eq. 13, general form of DESIGN section 4) and the pose motion model.

Every function works on a single robot or a batch: leading dimensions broadcast. Wheel speeds are
rim speeds [m/s]; body velocities are ``(vx, vy, w)`` [m/s, m/s, rad/s], either in the world frame
or in the robot frame (x forward, y left). ``angles`` are the wheel angles b_i [rad] and ``L`` the
wheel distance from the centre [m].
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "body_velocity",
    "body_velocity_robot",
    "clip_wheels",
    "motion_jacobian",
    "motion_jacobian_delta",
    "motion_model",
    "robot_to_world",
    "wheel_matrix_robot",
    "wheel_speeds",
    "wheel_speeds_robot",
    "world_to_robot",
    "wrap_angle",
]


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles [rad] to (-pi, pi]."""
    if isinstance(a, float):  # a Python float or np.float64: Python's % is np.mod for floats
        return _PI - (_PI - float(a)) % _TWO_PI
    w = np.subtract(np.pi, np.asarray(a, dtype=np.float64))
    if w.ndim == 0:
        return float(np.pi - np.mod(w, 2.0 * np.pi))
    np.mod(w, 2.0 * np.pi, out=w)
    return np.subtract(np.pi, w, out=w)


_PI = float(np.pi)
_TWO_PI = 2.0 * _PI


def wrap_angle_scalar(a: float) -> float:
    """``wrap_angle`` of one angle [rad], bit for bit: the one wrap the engine compiles (as
    ``_wrap`` in ``engine.plant`` and ``engine.localizer``): ``pi - ((pi - a) mod 2 pi)`` with Python's
    float mod (fmod, plus 2 pi when the signs differ), skipping fmod where its result is known
    exactly: x itself on [0, 2 pi), x - 2 pi on [2 pi, 4 pi) (exact, Sterbenz), and x + 2 pi on
    (-2 pi, 0) (the same addition Python's mod makes)."""
    x = _PI - a
    if x >= 0.0 and x < _TWO_PI:
        return _PI - x
    if x >= _TWO_PI and x < 2.0 * _TWO_PI:
        return _PI - (x - _TWO_PI)
    if x < 0.0 and x > -_TWO_PI:
        return _PI - (x + _TWO_PI)
    return _PI - x % _TWO_PI


def wheel_matrix_robot(angles: np.ndarray, L: float) -> np.ndarray:
    """(3, 3) matrix M with wheel speeds = M @ (vx, vy, w) in the robot frame.

    Row i is ``(-sin b_i, cos b_i, L)``: eq. 13 at theta = 0 for wheel angle b_i.
    """
    b = np.asarray(angles, dtype=np.float64)
    return np.column_stack([-np.sin(b), np.cos(b), np.full_like(b, L)])


def wheel_speeds_robot(vel_robot: np.ndarray, angles: np.ndarray, L: float) -> np.ndarray:
    """Rim speeds (..., 3) [m/s] from robot-frame body velocity (..., 3) (eq. 13, theta = 0)."""
    return np.asarray(vel_robot, dtype=np.float64) @ wheel_matrix_robot(angles, L).T


def body_velocity_robot(wheels: np.ndarray, angles: np.ndarray, L: float) -> np.ndarray:
    """Robot-frame body velocity (..., 3) from rim speeds (..., 3): the inverse of eq. 13."""
    inv = np.linalg.inv(wheel_matrix_robot(angles, L))
    return np.asarray(wheels, dtype=np.float64) @ inv.T


def robot_to_world(vel_robot: np.ndarray, theta: np.ndarray | float) -> np.ndarray:
    """Rotate (..., 3) robot-frame (vx, vy, w) into the world frame by heading theta [rad]."""
    v = np.asarray(vel_robot, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)


def world_to_robot(vel_world: np.ndarray, theta: np.ndarray | float) -> np.ndarray:
    """Rotate (..., 3) world-frame (vx, vy, w) into the robot frame at heading theta [rad]."""
    return robot_to_world(vel_world, -np.asarray(theta, dtype=np.float64))


def wheel_speeds(
    vel_world: np.ndarray, theta: np.ndarray | float, angles: np.ndarray, L: float
) -> np.ndarray:
    """Eq. 13: ``V_i = -sin(theta + b_i) Vx + cos(theta + b_i) Vy + L w`` (world-frame Vx, Vy)."""
    v = np.asarray(vel_world, dtype=np.float64)
    phi = np.asarray(theta, dtype=np.float64)[..., None] + np.asarray(angles, dtype=np.float64)
    return -np.sin(phi) * v[..., 0:1] + np.cos(phi) * v[..., 1:2] + L * v[..., 2:3]


def body_velocity(
    wheels: np.ndarray, theta: np.ndarray | float, angles: np.ndarray, L: float
) -> np.ndarray:
    """World-frame body velocity (..., 3) from rim speeds (..., 3): the inverse of eq. 13."""
    return robot_to_world(body_velocity_robot(wheels, angles, L), theta)


def clip_wheels(wheels: np.ndarray, max_speed: float) -> np.ndarray:
    """Scale rim speeds so the fastest wheel is at most ``max_speed`` [m/s], keeping the direction
    of motion (all three wheels scaled by one factor)."""
    w = np.asarray(wheels, dtype=np.float64)
    peak = np.max(np.abs(w), axis=-1, keepdims=True)
    scale = np.where(peak > max_speed, max_speed / np.maximum(peak, 1e-300), 1.0)
    return w * scale


def motion_model(pose: np.ndarray, delta_robot: np.ndarray) -> np.ndarray:
    """Pose after a robot-frame displacement over one period (eq. 14 integrated, midpoint rule).

    Args:
        pose: (..., 3) world-frame (x, y, theta) [m, m, rad] at the start of the period.
        delta_robot: (..., 3) displacement (dx, dy, dtheta) in the robot frame at the start heading,
            i.e. the inverse of eq. 13 applied to the wheel travel over the period [m, m, rad].

    The translation is rotated by the heading at mid-period, ``theta + dtheta / 2``; the result's
    heading is wrapped to (-pi, pi].
    """
    p = np.asarray(pose, dtype=np.float64)
    d = np.asarray(delta_robot, dtype=np.float64)
    mid = p[..., 2] + 0.5 * d[..., 2]
    c, s = np.cos(mid), np.sin(mid)
    x = p[..., 0] + c * d[..., 0] - s * d[..., 1]
    y = p[..., 1] + s * d[..., 0] + c * d[..., 1]
    th = wrap_angle(p[..., 2] + d[..., 2])
    return np.stack([x, y, np.asarray(th)], -1)


def motion_jacobian(pose: np.ndarray, delta_robot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) Jacobian F = d motion_model / d pose (the state transition matrix of eq. 16-17).

    The printed eq. 15 drops the wheel-speed factors; this is the derivative of the model actually
    integrated: only the theta column is non-trivial,
    ``dx/dtheta = -sin(mid) dx_r - cos(mid) dy_r`` and ``dy/dtheta = cos(mid) dx_r - sin(mid) dy_r``.
    """
    p = np.asarray(pose, dtype=np.float64)
    d = np.asarray(delta_robot, dtype=np.float64)
    mid = p[..., 2] + 0.5 * d[..., 2]
    c, s = np.cos(mid), np.sin(mid)
    F = np.zeros(np.broadcast_shapes(p.shape, d.shape)[:-1] + (3, 3))
    F[..., 0, 0] = F[..., 1, 1] = F[..., 2, 2] = 1.0
    F[..., 0, 2] = -s * d[..., 0] - c * d[..., 1]
    F[..., 1, 2] = c * d[..., 0] - s * d[..., 1]
    return F


def motion_jacobian_delta(pose: np.ndarray, delta_robot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) Jacobian d motion_model / d delta_robot, used to map odometry noise into Q."""
    p = np.asarray(pose, dtype=np.float64)
    d = np.asarray(delta_robot, dtype=np.float64)
    mid = p[..., 2] + 0.5 * d[..., 2]
    c, s = np.cos(mid), np.sin(mid)
    G = np.zeros(np.broadcast_shapes(p.shape, d.shape)[:-1] + (3, 3))
    G[..., 0, 0], G[..., 0, 1] = c, -s
    G[..., 1, 0], G[..., 1, 1] = s, c
    G[..., 0, 2] = 0.5 * (-s * d[..., 0] - c * d[..., 1])
    G[..., 1, 2] = 0.5 * (c * d[..., 0] - s * d[..., 1])
    G[..., 2, 2] = 1.0
    return G
