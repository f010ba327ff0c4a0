"""``PlantCore``: the single env's arrays filled by an external plant and the filterpy Localizer.

With ``plant=`` (the hardware env, a UDP link, ``SimPlant``) the env runs on this instead of
the fused engine: the same arrays and outputs as ``engine.SimCore(1)``, computed by the model
tier (``model.task``, ``model.observation``) around ``plant.step`` and ``Localizer.update``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .frames import RobotFrame
from .localization import Estimate, Localizer, LocalizerConfig
from .model import observation as obs_lib
from .model.ekf import CALIBRATION_STATES
from .model.geometry import circle_clearance
from .model.observation import build_observation
from .model.task import (
    TERMS,
    TaskParams,
    advance_route,
    current_waypoint,
    reward_terms,
    route_fraction,
    terminated,
)
from .robot import RobotParams
from .wallmap import WallMap

__all__ = ["PlantCore"]


class PlantCore:
    """The arrays of ``SimCore(1)`` filled by an external plant and the filterpy ``Localizer``.

    The component path on the model tier: ``plant.reset(pose) / plant.step(refs) ->
    RobotFrame`` (the simulator's ``SimPlant``, the UDP link, the serial gate of the hardware
    env), ``Localizer.update`` on filterpy's EKF, then ``model.task`` and
    ``model.observation``. ``to_wheels(action, mode, robot)`` turns a clipped action into rim
    speed references (the env's action convention). A plant without ground truth
    (``frame.true_pose`` None) is judged on the estimate; ``ir_true`` is the plant's ``ir_true``
    attribute, NaN when it has none, and so is ``clearance`` (the true body's, from
    ``model.geometry.circle_clearance`` against the map) and the true position the ``loc``
    term compares the estimate with.
    """

    n = 1

    def __init__(self, plant: Any, robot: RobotParams, task: TaskParams,
                 action_mode: str, to_wheels: Callable[..., np.ndarray],
                 localizer: LocalizerConfig | None = None) -> None:
        self._to_wheels = to_wheels
        self.config = localizer  # the estimator's stated margins (on the nominal ``robot``)
        self.plant = plant
        self.robot = robot
        self.task = task
        self.action_mode = action_mode
        self.localizer: Localizer | None = None
        self._walls: Any = None
        ns = robot.n_sensors
        self.d_max = np.array([sn.d_max for sn in robot.sensors], dtype=np.float64)
        z = np.zeros
        self.pose, self.x, self.P = z((1, 3)), z((1, 3)), np.eye(3)[None].copy()
        self.kappa = z((1, CALIBRATION_STATES))  # the EKF's calibration estimate (zeros: none)
        self.refs = z((1, 3))
        self.ir, self.ir_true = np.full((1, ns), np.nan), np.full((1, ns), np.nan)
        self.collision = z(1, dtype=bool)
        self.clearance = np.full(1, np.nan)  # body edge to the nearest wall [m]
        self.route = np.full((1, 1, 2), np.nan)
        self.count, self.index = np.ones(1, dtype=np.int64), z(1, dtype=np.int64)
        self.obs = z((1, obs_lib.obs_dim(ns)), dtype=np.float32)
        self.reward, self.terms, self.done = z(1), z((1, len(TERMS))), z(1, dtype=bool)
        self.last_frame: RobotFrame | None = None
        self.last_estimate: Estimate | None = None

    @property
    def walls(self) -> Any:
        return self._walls

    def set_walls(self, walls: WallMap) -> None:
        """The map the localizer matches readings against (builds the Localizer)."""
        if self.localizer is None or walls is not self._walls:
            self.localizer = Localizer(walls, self.robot, self.config)
            self._walls = walls

    def set_routes(self, rows: np.ndarray, routes: list[np.ndarray]) -> None:
        """The route (k, 2) [m] of the one robot (``routes[0]``)."""
        route = np.asarray(routes[0], dtype=np.float64).reshape(-1, 2)
        if len(route) < 1:
            raise ValueError("the route must have at least one waypoint")
        self.route = route[None].copy()
        self.count[0] = len(route)

    def reset_rows(self, rows: np.ndarray, poses: np.ndarray, sensor_rng: Any = None) -> None:
        """Reset the plant at ``poses[0]`` (the plant owns its noise) and the localizer there
        (with ``LocalizerConfig.init_from_p0``: at a draw from P0, from ``sensor_rng``)."""
        pose = np.asarray(poses, dtype=np.float64).reshape(3)
        frame = self.plant.reset(pose)
        start = self.localizer.model.initial_estimate(pose, sensor_rng)[0]
        self.localizer.reset(start)
        npair, ns = self.localizer.model.geometry.n_pairs, self.robot.n_sensors
        est = Estimate(pose=self.localizer.pose.copy(), cov=self.localizer.cov.copy(),
                       abs_pose=np.full(3, np.nan), abs_var=np.full(3, np.inf),
                       pair_accept=np.zeros((npair, 2), dtype=bool), odometry=start.copy(),
                       pair_pose=np.full((npair, 3), np.nan),
                       pair_var=np.full((npair, 3), np.inf), expected=np.full(ns, np.inf))
        self.index[0] = 0
        self.reward[0], self.terms[0], self.done[0] = 0.0, 0.0, False
        self._store(frame, est, pose)
        self._observe()

    def step(self, actions: np.ndarray, slip_rng: Any = None, sensor_rng: Any = None) -> None:
        """One period: references to the plant, its frame through the localizer, the task."""
        refs = self._to_wheels(np.clip(actions[0], -1.0, 1.0), self.action_mode, self.robot)
        frame = self.plant.step(refs)
        self.refs[0] = refs
        est = self.localizer.update(frame)
        prev = self.pose[0, :2].copy()
        self._store(frame, est, est.pose)
        index, reached, progress = advance_route(prev, self.pose[0, :2], self.route[0],
                                                 self.count[0], self.index[0],
                                                 self.task.waypoint_tolerance)
        self.index[0] = index
        # the loc term: the EKF's position against the true one (NaN without ground truth)
        true_xy = self.pose[0, :2] if frame.true_pose is not None else np.full(2, np.nan)
        terms, reward = reward_terms(progress, reached, self.collision[0], self.task,
                                     self.ir_true[0], self.clearance[0], self.x[0], true_xy)
        self.terms[0] = [terms[k] for k in TERMS]
        self.reward[0] = reward
        self.done[0] = terminated(index, self.count[0], self.collision[0], self.task)
        self._observe()

    def _observe(self) -> None:
        wp = current_waypoint(self.route[0], self.count[0], self.index[0])
        self.obs[0] = build_observation(self.x[0], self.P[0], self.ir[0], self.d_max, wp,
                                        route_fraction(self.count[0], self.index[0]))

    def _store(self, frame: RobotFrame, est: Estimate, fallback: np.ndarray) -> None:
        self.last_frame, self.last_estimate = frame, est
        self.pose[0] = fallback if frame.true_pose is None else frame.true_pose
        self.x[0], self.P[0] = est.pose, est.cov
        self.kappa[0] = self.localizer.ekf.kappa
        self.ir[0] = frame.ir
        self.collision[0] = bool(frame.collision)
        ir_true = getattr(self.plant, "ir_true", None)
        self.ir_true[0] = np.nan if ir_true is None else ir_true
        # the model tier's clearance of the true body (NaN without ground truth)
        self.clearance[0] = np.nan if frame.true_pose is None else float(
            circle_clearance(frame.true_pose[:2], self._walls) - self.robot.body_radius)

    def frame(self, i: int = 0) -> RobotFrame | None:
        return self.last_frame

    def estimate(self, i: int = 0) -> Estimate | None:
        return self.last_estimate

    def close(self) -> None:
        if hasattr(self.plant, "close"):
            self.plant.close()
