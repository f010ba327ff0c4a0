"""WaypointNavigator: the classical agent, a holonomic follower of the next waypoint.

Reads only the observation (``baselines.agent.ObsLayout``): the next waypoint in the robot frame,
the EKF heading and the six IR distances. Each control period (T = 0.04 s) it

1. translates toward the waypoint at a cruise speed, slowing inside ``slow_radius`` of it; on the
   way it steers back onto the line from the previous waypoint (both in the world frame, from the
   EKF pose and the waypoint in the observation; the correction takes at most ``max_lateral`` of
   the cruise), so that corners cut by the env's waypoint tolerance do not bring the robot closer
   to the walls; the cruise slows as the EKF's standard deviations (observation 4-6) grow;
2. turns toward the nearest multiple of ``heading_step`` (90 deg by default): with axis-aligned
   walls, such a heading keeps the pair at 0 deg square to one wall family and the pairs at
   +-120 deg on the other, which is what the pair estimates of eq. 9-10 need (both beams of a
   pair on one wall; see docs/results.md for the measured comparison of steps);
3. uses the IR pairs as bumpers (``pair_walls``): a pair's two hits give the wall it sees (its
   normal snapped to the world's axes), and the robot's distance from it; the velocity toward a
   wall closer than ``body_radius + clearance + slow_range`` is scaled down (to zero at
   ``body_radius + clearance``), and a wall inside ``body_radius + clearance`` pushes the robot
   back; the clearance grows with the EKF's position std (``sigma_margin``, capped);
4. maps the body velocity (robot frame) to rim speeds by eq. 13 (``omni_env.model.kinematics``),
   limits the change of rim speed per period to ``max_accel * T`` and the rim speeds to
   ``max_speed`` (one factor for all three wheels, so the direction of motion is kept).

The action is those rim speeds in the env's action convention (``omni_env.model.action``:
``wheels_to_action``, for ``action_mode="wheels"`` or ``"body"``); build the navigator with
``WaypointNavigator.for_env(env)`` to take the env's mode and robot. Its state, per env of a
batch, is the previous rim speeds (for the acceleration limit) and the current leg (previous and
next waypoint); it is returned as the SB3 ``state`` and restarted where ``episode_start`` is
true. The knobs (``NavigatorParams``) and measured figures are in docs/agents.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from omni_env.model.action import DEFAULT_ACTION_MODE, check_action_mode, wheels_to_action
from omni_env.model.kinematics import clip_wheels, wheel_speeds_robot, wrap_angle
from omni_env.robot import RobotParams, default_robot

from .agent import ObsLayout, as_batch, env_action_mode, env_robot

__all__ = ["NavigatorParams", "WaypointNavigator"]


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
    wall_normals: bool = True  # a pair's two beams give its wall's direction (eq. 9's geometry):
    #   slow and push along the wall's normal at the centre's distance from the wall, not along
    #   the pair axis (which overstates the distance of an oblique wall by 1 / cos of its angle)
    wall_tolerance: float = math.radians(20.0)  # [rad] walls are axis-aligned (DESIGN 3): the
    #   line of a pair's two hits, turned into the world by the EKF heading, is snapped to the
    #   nearest axis; a line farther than this from every axis saw two walls (a corner), and the
    #   nearer beam counts, along the pair axis
    wall_extend: float = 0.15  # [m] a snapped wall counts whole (along its normal) while the
    #   robot is beside it within this of its two hits; farther, the nearer hit counts as a point
    sigma_margin: float = 3.0  # [-] the clearance grows by this many EKF position stds...
    max_inflation: float = 0.015  # [m] ...up to this (a 0.40 m cell leaves 0.02 m of play)
    sigma_slow: float = 0.01  # [m] above this EKF position std the cruise speed scales down as
    #   sigma_slow / std (the IR fixes then come closer together and inside the gates)...
    heading_sigma_slow: float = 0.03  # [rad] ...and as heading_sigma_slow / std above this
    line_gain: float = 3.0  # [1/s] cross-track correction toward the line between waypoints...
    max_lateral: float = 0.7  # [-] ...at most this fraction of the cruise speed, so that at least
    #   sqrt(1 - max_lateral^2) of it goes along the line (a bumper that blocks the correction
    #   then cannot stop the robot)
    switch_distance: float = 0.05  # [m] a waypoint that moves more than this is a new one
    speed_fraction: float = 1.0  # [-] of the robot's rim speed limit the navigator may use
    accel_fraction: float = 1.0  # [-] of the robot's rim acceleration limit it may use

    def __post_init__(self) -> None:
        for name in ("cruise_speed", "slow_radius", "heading_step", "max_turn_rate",
                     "wall_tolerance", "sigma_slow", "heading_sigma_slow"):
            if not getattr(self, name) > 0:
                raise ValueError(f"NavigatorParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("min_speed", "heading_gain", "clearance", "push_gain", "slow_range",
                     "line_gain", "switch_distance", "sigma_margin", "max_inflation",
                     "wall_extend"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"NavigatorParams.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.max_lateral <= 1:
            raise ValueError(f"NavigatorParams.max_lateral must be in [0, 1], got {self.max_lateral}")
        if not (0 < self.speed_fraction <= 1 and 0 < self.accel_fraction <= 1):
            raise ValueError("speed_fraction and accel_fraction must be in (0, 1]")


class WaypointNavigator:
    """Holonomic waypoint follower (see the module docstring).

    Args:
        robot: robot parameters (wheel geometry, limits, sensor mounts); defaults to
            ``default_robot()``. Must match the env's robot.
        action_mode: the env's ``action_mode`` (``"wheels"``, the registered ids' default, or
            ``"body"``).
        params: gains and limits.

    ``WaypointNavigator.for_env(env)`` takes the robot and the action mode from the env.
    """

    def __init__(
        self,
        robot: RobotParams | None = None,
        action_mode: str = DEFAULT_ACTION_MODE,
        params: NavigatorParams | None = None,
    ) -> None:
        check_action_mode(action_mode)
        self.robot = default_robot() if robot is None else robot
        self._obs = ObsLayout(self.robot.n_sensors)  # where the observation holds what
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

    @classmethod
    def for_env(cls, env: Any, params: NavigatorParams | None = None) -> WaypointNavigator:
        """A navigator for ``env`` (a Gymnasium env or vector env of omni-nav, wrapped or not, or
        an SB3 VecEnv of one): its robot and its ``action_mode``."""
        return cls(env_robot(env), env_action_mode(env), params)

    def reset(self) -> None:
        """Forget the previous wheel speeds and leg (the robot is assumed at rest)."""
        self._state = None

    # -- the control law, one step for a batch -------------------------------------------------
    def body_command(self, obs: np.ndarray, segment: np.ndarray | None = None) -> np.ndarray:
        """Desired robot-frame body velocity (n, 3) [m/s, m/s, rad/s] for observations (n, 11 + sensors).

        ``segment`` (n, 4): the previous and the current waypoint in the world frame
        ``(x0, y0, x1, y1)`` [m] (as the EKF sees them); where given and longer than
        ``slow_radius``, the robot is steered back onto the line between them (cross-track gain
        ``line_gain``) until it is within ``slow_radius`` of the waypoint. NaN rows or None: head
        straight for the waypoint.
        """
        p = self.params
        std = obs[:, self._obs.STD]
        pos_std = np.maximum(std[:, 0], std[:, 1])  # [m] the EKF's, the worse axis
        # the EKF's doubt slows the cruise (never below min_speed)
        doubt = np.maximum(pos_std / p.sigma_slow, std[:, 2] / p.heading_sigma_slow)
        floor = min(p.min_speed, p.cruise_speed)
        cruise = np.maximum(p.cruise_speed / np.maximum(doubt, 1.0), floor)
        wp = obs[:, self._obs.WAYPOINT]
        dist = np.hypot(wp[:, 0], wp[:, 1])
        speed = np.clip(cruise * dist / p.slow_radius, p.min_speed, cruise)
        speed = np.minimum(speed, dist / self.robot.period)  # never overshoot in one period
        direction = wp / np.maximum(dist, 1e-9)[:, None]
        v = direction * speed[:, None]
        theta = np.arctan2(obs[:, self._obs.SIN], obs[:, self._obs.COS])
        if segment is not None and p.line_gain > 0:
            v = self._follow_line(obs, theta, segment, dist, v, cruise)

        # the IR pairs as bumpers, with the clearance grown by the EKF's doubt
        limit = (self.robot.body_radius + p.clearance
                 + np.minimum(p.sigma_margin * pos_std, p.max_inflation))
        r, normal = self.pair_walls(obs)
        for k in range(r.shape[1]):
            u = normal[:, k]
            # slow the approach: none inside the clearance, full speed beyond it + slow_range
            slow = np.clip((r[:, k] - limit) / max(p.slow_range, 1e-9), 0.0, 1.0)
            toward = np.einsum("ni,ni->n", v, u)
            v = v - (np.maximum(toward, 0.0) * (1.0 - slow))[:, None] * u
            # push away from a wall inside the clearance
            v = v - (p.push_gain * np.maximum(limit - r[:, k], 0.0))[:, None] * u

        off = p.heading_offset
        target = np.round((theta - off) / p.heading_step) * p.heading_step + off
        w = np.clip(p.heading_gain * wrap_angle(target - theta), -p.max_turn_rate, p.max_turn_rate)
        return np.column_stack([v, np.atleast_1d(w)])

    def pair_walls(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The wall each IR pair sees: distance from the robot centre (n, pairs) [m] (inf: none)
        and the unit direction toward it (n, pairs, 2), robot frame.

        A pair's two hits (mount + reading along the beams) give its wall's line; walls being
        axis-aligned, the line's normal, in the world by the EKF heading, is snapped to the
        nearest axis (so a per-sensor gain error of a few percent, which turns the two-hit line
        by degrees, does not turn the wall), and the distance is the centre's from the snapped
        wall through the two hits (their mean; ``wall_normals``). A line farther than
        ``wall_tolerance`` from its snapped axis, a snapped wall within ``wall_tolerance`` of
        parallel to the beams (which could not hit it), or a pair with one valid reading: the
        nearer reading counts, along the pair axis (exact for a square wall).
        """
        d = obs[:, self._obs.IR]
        valid = (d >= self._d_min) & (d < self._d_max)
        along = np.where(valid, self._mount_along + d, np.inf)  # (n, 6) [m]
        pairs = np.array(self.robot.pairs, dtype=np.int64).reshape(-1, 2)
        i, j = pairs[:, 0], pairs[:, 1]
        r = np.minimum(along[:, i], along[:, j])  # (n, pairs)
        axis = self._mount_dir[i]  # (pairs, 2): the two beams of a pair are parallel
        normal = np.broadcast_to(axis, (*r.shape, 2)).copy()
        if self.params.wall_normals:
            hit_i = self._mount_xy[i] + np.where(valid[:, i], d[:, i], 0.0)[..., None] * axis
            hit_j = self._mount_xy[j] + np.where(valid[:, j], d[:, j], 0.0)[..., None] * axis
            t = hit_i - hit_j  # along the wall (never 0: the beams are 2 Ls apart)
            theta = np.arctan2(obs[:, self._obs.SIN], obs[:, self._obs.COS])[:, None]
            seen = theta + np.arctan2(t[..., 0], -t[..., 1])  # a normal of the line, world [rad]
            axis_angle = np.round(seen / (math.pi / 2)) * (math.pi / 2)  # the nearest axis
            n = np.stack([np.cos(axis_angle - theta), np.sin(axis_angle - theta)], axis=-1)
            n *= np.where(np.sum(n * axis, axis=-1) < 0.0, -1.0, 1.0)[..., None]  # toward it
            tol = self.params.wall_tolerance
            facing = np.sum(n * axis, axis=-1) > math.sin(tol)  # not ~parallel to the beams
            one_wall = (valid[:, i] & valid[:, j] & facing
                        & (np.abs(wrap_angle(seen - axis_angle)) <= tol))
            dist = 0.5 * np.sum(n * (hit_i + hit_j), axis=-1)  # centre to the snapped wall
            # the wall is known near its hits only: beside the robot (the foot of the normal
            # within wall_extend of them along the wall) it counts whole, else the nearer hit
            # counts as a point (an opening may lie between)
            tang = np.stack([-n[..., 1], n[..., 0]], axis=-1)
            s_i, s_j = np.sum(tang * hit_i, axis=-1), np.sum(tang * hit_j, axis=-1)
            ext = self.params.wall_extend
            beside = (np.minimum(s_i, s_j) - ext <= 0.0) & (np.maximum(s_i, s_j) + ext >= 0.0)
            near = np.where((np.linalg.norm(hit_i, axis=-1)
                             <= np.linalg.norm(hit_j, axis=-1))[..., None], hit_i, hit_j)
            near_r = np.linalg.norm(near, axis=-1)
            dist = np.where(beside, dist, near_r)
            n = np.where(beside[..., None], n, near / np.maximum(near_r, 1e-12)[..., None])
            r = np.where(one_wall, dist, r)
            normal = np.where(one_wall[..., None], n, normal)
        return r, normal

    def _follow_line(self, obs: np.ndarray, theta: np.ndarray, segment: np.ndarray,
                     dist: np.ndarray, v_direct: np.ndarray, cruise: np.ndarray) -> np.ndarray:
        """Robot-frame velocity (n, 2) along the segment with cross-track correction, at most
        ``cruise`` (n,) [m/s]."""
        p = self.params
        c, s = np.cos(theta), np.sin(theta)
        seg = segment[:, 2:] - segment[:, :2]
        length = np.hypot(seg[:, 0], seg[:, 1])
        tang = seg / np.maximum(length, 1e-9)[:, None]
        normal = np.column_stack([-tang[:, 1], tang[:, 0]])
        rel = obs[:, 0:2] - segment[:, :2]  # EKF position from the segment start
        cross = np.einsum("ni,ni->n", rel, normal)  # signed cross-track error [m]
        lateral = np.clip(-p.line_gain * cross, -p.max_lateral * cruise, p.max_lateral * cruise)
        along = np.sqrt(np.maximum(cruise**2 - lateral**2, 0.0))
        along = np.minimum(along, cruise * dist / p.slow_radius)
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
        c, s = obs[:, self._obs.COS], obs[:, self._obs.SIN]
        wp = obs[:, self._obs.WAYPOINT]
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
        obs, single = as_batch(observation, self._obs.size)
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

        action = wheels_to_action(wheels, self.action_mode, self.robot)
        action = np.clip(action, -1.0, 1.0).astype(np.float32)
        return (action[0] if single else action), (wheels.copy(), seg.copy())
