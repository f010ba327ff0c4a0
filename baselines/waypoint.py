"""WaypointNavigator: the classical agent, a holonomic follower of the next waypoint.

Reads only the observation (``baselines.agent.ObsIndex``): the next waypoint in the robot frame,
the EKF heading and the six IR distances. Each control period (T = 0.04 s) it

1. translates toward the waypoint at a cruise speed, slowing inside ``slow_radius`` of it; on the
   way it steers back onto the line from the previous waypoint (both in the world frame, from the
   EKF pose and the waypoint in the observation), so that corners cut by the env's waypoint
   tolerance do not bring the robot closer to the walls;
2. turns toward the nearest multiple of ``heading_step`` (90 deg by default): with axis-aligned
   walls, such a heading keeps the pair at 0 deg square to one wall family and the pairs at
   +-120 deg on the other, which is what the pair estimates of eq. 9-10 need (both beams of a
   pair on one wall; see docs/results.md for the measured comparison of steps);
3. uses the IR readings: each pair gives the distance from the robot centre to the wall along its
   axis (mount offset + the nearer valid reading); the velocity component along a pair axis whose
   wall is closer than ``body_radius + clearance + slow_range`` is scaled down (to zero at
   ``body_radius + clearance``), and a wall inside ``body_radius + clearance`` pushes the robot
   back along that axis;
4. maps the body velocity (robot frame) to rim speeds by eq. 13 (``omni_env.model.kinematics``), limits
   the change of rim speed per period to ``max_accel * T`` and the rim speeds to ``max_speed``
   (one factor for all three wheels, so the direction of motion is kept).

The action is the three rim speeds / max_speed (``action_mode="wheels"``) or the robot-frame body
velocity scaled as the env expects (``action_mode="body"``: vx / max_speed, vy / max_speed,
w L / max_speed). Its state, per env of a batch, is the previous rim speeds (for the acceleration
limit) and the current leg (previous and next waypoint); it is returned as the SB3 ``state`` and
restarted where ``episode_start`` is true.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from omni_env.model.kinematics import (
    body_velocity_robot,
    clip_wheels,
    wheel_speeds_robot,
    wrap_angle,
)
from omni_env.robot import RobotParams, default_robot

from .agent import ObsIndex, as_batch

__all__ = ["NavigatorParams", "WaypointNavigator"]

ACTION_MODES = ("wheels", "body")


@dataclass(frozen=True)
class NavigatorParams:
    """Gains and limits of the navigator."""

    cruise_speed: float = 0.35  # [m/s] translation speed far from the waypoint
    slow_radius: float = 0.20  # [m] below this waypoint distance the speed scales down...
    min_speed: float = 0.10  # [m/s] ...to no less than this
    heading_step: float = math.pi / 2  # [rad] headings held: multiples of this...
    heading_offset: float = 0.0  # [rad] ...plus this offset (for the sweep in docs/results.md)
    heading_gain: float = 3.0  # [1/s] turn rate per rad of heading error
    max_turn_rate: float = 1.5  # [rad/s]
    clearance: float = 0.08  # [m] beyond the body radius: closer walls push the robot away (the
    #   IR sees no closer than d_min 0.07 m from a sensor, 0.06 m from the body)
    push_gain: float = 4.0  # [1/s] push speed per metre of intrusion
    slow_range: float = 0.05  # [m] beyond the clearance: approach speed scales from 0 (at the
    #   clearance) to full (at clearance + slow_range)
    line_gain: float = 3.0  # [1/s] cross-track correction toward the line between waypoints
    switch_distance: float = 0.05  # [m] a waypoint that moves more than this is a new one
    speed_fraction: float = 1.0  # [-] of the robot's rim speed limit the navigator may use
    accel_fraction: float = 1.0  # [-] of the robot's rim acceleration limit it may use

    def __post_init__(self) -> None:
        for name in ("cruise_speed", "slow_radius", "heading_step", "max_turn_rate"):
            if not getattr(self, name) > 0:
                raise ValueError(f"NavigatorParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("min_speed", "heading_gain", "clearance", "push_gain", "slow_range",
                     "line_gain", "switch_distance"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"NavigatorParams.{name} must be >= 0, got {getattr(self, name)}")
        if not (0 < self.speed_fraction <= 1 and 0 < self.accel_fraction <= 1):
            raise ValueError("speed_fraction and accel_fraction must be in (0, 1]")


class WaypointNavigator:
    """Holonomic waypoint follower (see the module docstring).

    Args:
        robot: robot parameters (wheel geometry, limits, sensor mounts); defaults to
            ``default_robot()``. Must match the env's robot.
        action_mode: ``"wheels"`` or ``"body"``, as the env's ``action_mode``.
        params: gains and limits.
    """

    def __init__(
        self,
        robot: RobotParams | None = None,
        action_mode: str = "wheels",
        params: NavigatorParams | None = None,
    ) -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        self.robot = default_robot() if robot is None else robot
        self.action_mode = action_mode
        self.params = NavigatorParams() if params is None else params
        w = self.robot.wheels
        self._angles = w.angles_array
        self._L = w.center_dist
        self._vmax = w.max_speed * self.params.speed_fraction  # [m/s] rim
        self._dv = w.max_accel * self.params.accel_fraction * self.robot.period  # [m/s] per period
        mounts = self.robot.sensor_array()
        self._mount_xy = mounts[:, :2]  # (6, 2) robot frame [m]
        self._mount_dir = np.column_stack([np.cos(mounts[:, 2]), np.sin(mounts[:, 2])])
        self._mount_along = np.sum(self._mount_xy * self._mount_dir, axis=1)  # (6,) [m]
        self._d_min = np.array([s.d_min for s in self.robot.sensors])
        self._d_max = np.array([s.d_max for s in self.robot.sensors])
        # per env of a batch: previous rim speeds (n, 3) [m/s], current leg (n, 4) [m]
        self._state: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        """Forget the previous wheel speeds and leg (the robot is assumed at rest)."""
        self._state = None

    # -- the control law, one step for a batch -------------------------------------------------
    def body_command(self, obs: np.ndarray, segment: np.ndarray | None = None) -> np.ndarray:
        """Desired robot-frame body velocity (n, 3) [m/s, m/s, rad/s] for observations (n, 17).

        ``segment`` (n, 4): the previous and the current waypoint in the world frame
        ``(x0, y0, x1, y1)`` [m] (as the EKF sees them); where given and longer than
        ``slow_radius``, the robot is steered back onto the line between them (cross-track gain
        ``line_gain``) until it is within ``slow_radius`` of the waypoint. NaN rows or None: head
        straight for the waypoint.
        """
        p = self.params
        wp = obs[:, ObsIndex.WAYPOINT]
        dist = np.hypot(wp[:, 0], wp[:, 1])
        speed = np.clip(p.cruise_speed * dist / p.slow_radius, p.min_speed, p.cruise_speed)
        speed = np.minimum(speed, dist / self.robot.period)  # never overshoot in one period
        direction = wp / np.maximum(dist, 1e-9)[:, None]
        v = direction * speed[:, None]
        theta = np.arctan2(obs[:, ObsIndex.SIN], obs[:, ObsIndex.COS])
        if segment is not None and p.line_gain > 0:
            v = self._follow_line(obs, theta, segment, dist, v)

        # IR, per pair: distance from the robot centre to the wall along the pair's axis (exact
        # for a wall square to the beams); the nearer valid beam of the pair counts
        d = obs[:, ObsIndex.IR]
        valid = (d >= self._d_min) & (d < self._d_max)
        along = np.where(valid, self._mount_along + d, np.inf)  # (n, 6) [m]
        limit = self.robot.body_radius + p.clearance
        for i, j in self.robot.pairs:
            r = np.minimum(along[:, i], along[:, j])
            u = self._mount_dir[i]
            # slow the approach: none inside the clearance, full speed beyond it + slow_range
            slow = np.clip((r - limit) / max(p.slow_range, 1e-9), 0.0, 1.0)
            toward = v @ u
            v = v - (np.maximum(toward, 0.0) * (1.0 - slow))[:, None] * u
            # push away from a wall inside the clearance
            v = v - (p.push_gain * np.maximum(limit - r, 0.0))[:, None] * u

        off = p.heading_offset
        target = np.round((theta - off) / p.heading_step) * p.heading_step + off
        w = np.clip(p.heading_gain * wrap_angle(target - theta), -p.max_turn_rate, p.max_turn_rate)
        return np.column_stack([v, np.atleast_1d(w)])

    def _follow_line(self, obs: np.ndarray, theta: np.ndarray, segment: np.ndarray,
                     dist: np.ndarray, v_direct: np.ndarray) -> np.ndarray:
        """Robot-frame velocity (n, 2) along the segment with cross-track correction."""
        p = self.params
        c, s = np.cos(theta), np.sin(theta)
        seg = segment[:, 2:] - segment[:, :2]
        length = np.hypot(seg[:, 0], seg[:, 1])
        tang = seg / np.maximum(length, 1e-9)[:, None]
        normal = np.column_stack([-tang[:, 1], tang[:, 0]])
        rel = obs[:, 0:2] - segment[:, :2]  # EKF position from the segment start
        cross = np.einsum("ni,ni->n", rel, normal)  # signed cross-track error [m]
        lateral = np.clip(-p.line_gain * cross, -p.cruise_speed, p.cruise_speed)
        along = np.sqrt(np.maximum(p.cruise_speed**2 - lateral**2, 0.0))
        along = np.minimum(along, p.cruise_speed * dist / p.slow_radius)
        vw = along[:, None] * tang + lateral[:, None] * normal  # world frame
        v_line = np.column_stack([c * vw[:, 0] + s * vw[:, 1], -s * vw[:, 0] + c * vw[:, 1]])
        use = (
            np.all(np.isfinite(segment), axis=1)
            & (length > p.slow_radius)
            & (dist > p.slow_radius)
            & (np.einsum("ni,ni->n", segment[:, 2:] - obs[:, 0:2], tang) > 0)  # not past it
        )
        return np.where(use[:, None], v_line, v_direct)

    def _segments(self, obs: np.ndarray, seg: np.ndarray, start: np.ndarray) -> np.ndarray:
        """Update the (previous, current) world waypoint pairs (n, 4) from the observations."""
        c, s = obs[:, ObsIndex.COS], obs[:, ObsIndex.SIN]
        wp = obs[:, ObsIndex.WAYPOINT]
        wp_world = obs[:, 0:2] + np.column_stack([c * wp[:, 0] - s * wp[:, 1],
                                                  s * wp[:, 0] + c * wp[:, 1]])
        seg = seg.copy()
        fresh = start | ~np.all(np.isfinite(seg), axis=1)
        seg[fresh, 0:2] = obs[fresh, 0:2]  # the first leg starts where the robot is
        seg[fresh, 2:4] = wp_world[fresh]
        moved = ~fresh & (np.hypot(*(wp_world - seg[:, 2:4]).T) > self.params.switch_distance)
        seg[moved, 0:2] = seg[moved, 2:4]  # a new waypoint: the old one starts the new leg
        seg[moved, 2:4] = wp_world[moved]
        return seg

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """Actions (3,) or (n, 3) in [-1, 1] for observations (17,) or (n, 17).

        ``state`` (as returned by a previous call) is ``(rim speeds (n, 3) [m/s],
        legs (n, 4) [m])``:
        the previous command and the (previous, current) waypoint in the world frame; without it
        the navigator uses its own copy. ``episode_start`` (n,) restarts them where true.
        The navigator is deterministic; ``deterministic`` is accepted for the protocol.
        """
        obs, single = as_batch(observation)
        n = len(obs)
        if state is not None and len(state) == 2 and np.shape(state[0]) == (n, 3):
            prev, seg = (np.array(x, dtype=np.float64) for x in state)
        elif self._state is not None and self._state[0].shape == (n, 3):
            prev, seg = (x.copy() for x in self._state)
        else:
            prev, seg = np.zeros((n, 3)), np.full((n, 4), np.nan)
        start = np.zeros(n, dtype=bool)
        if episode_start is not None:
            start = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
            prev[start] = 0.0
        seg = self._segments(obs, seg, start)

        wheels = wheel_speeds_robot(self.body_command(obs, seg), self._angles, self._L)  # eq. 13
        wheels = clip_wheels(wheels, self._vmax)
        delta = wheels - prev
        peak = np.max(np.abs(delta), axis=1, keepdims=True)
        delta *= np.minimum(1.0, self._dv / np.maximum(peak, 1e-12))
        wheels = clip_wheels(prev + delta, self._vmax)
        self._state = (wheels, seg)

        vmax = self.robot.wheels.max_speed
        if self.action_mode == "wheels":
            action = wheels / vmax
        else:
            body = body_velocity_robot(wheels, self._angles, self._L)  # eq. 13 inverse
            action = body / np.array([vmax, vmax, vmax / self._L])
        action = np.clip(action, -1.0, 1.0).astype(np.float32)
        return (action[0] if single else action), (wheels.copy(), seg.copy())
