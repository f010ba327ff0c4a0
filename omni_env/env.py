"""``OmniNavEnv``: the plant, the localizer and the navigation task behind Gymnasium's API.

One step is the data flow of DESIGN section 1::

    action -> wheel references -> plant.step -> localizer.update -> route progress
           -> observation -> reward terms -> done -> info

(route progress, the waypoint reached on the true pose, comes before the observation because the
observation shows the next waypoint.)

Spaces:
    action: ``Box(-1, 1, (3,), float32)``, clipped. ``action_mode="wheels"``: the three rim speed
        references, ``a * max_speed`` [m/s]. ``action_mode="body"``: robot-frame
        ``(vx, vy, w) = a * (max_speed, max_speed, max_speed / L)`` [m/s, m/s, rad/s], turned into
        rim speeds by eq. 13 and scaled down together (``clip_wheels``) when a wheel would exceed
        the limit. NaN or inf raises ``ValueError``.
    observation: ``obs_mode="vector"``: ``Box((17,), float32)``, the layout of
        ``omni_env.observation`` (EKF x, y, cos, sin; EKF stds; six measured IR distances with
        invalid = d_max; next waypoint in the robot frame and its distance; fraction of the route
        done). ``obs_mode="dict"``: the same entries as a flat ``Dict``.

Reward and termination: ``omni_env.task`` (named, weighted terms judged on the true pose).
Truncation: the step limit of the registration (``TimeLimit``).

``info`` keys (every step and at reset): ``true_pose`` (3,), ``pose_estimate`` (3,), ``pose_cov``
(3, 3), ``ir_true`` (6,) exact distances [m] (inf = nothing hit; NaN when the plant has no
ground truth), ``ir_measured`` (6,) [m] (inf = invalid, no reading in range: inf rather than the
frame's NaN so that infos compare equal, as gymnasium's checker requires), ``waypoint_index``,
``route`` (n, 2), ``collision``, ``reward_terms`` (name -> weighted value). All arrays are fresh
every call.

Randomness: everything is drawn from ``self.np_random``; each reset spawns two child streams
(``Generator.spawn``), one for the world (the random maze) and one for the plant's noise.
"""

from __future__ import annotations

import dataclasses
import math
import weakref
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import observation as obs_lib
from .kinematics import clip_wheels, wheel_speeds_robot
from .render import RENDER_SIZE, Renderer, RenderState
from .robot import RobotParams, default_robot
from .task import (
    TERMS,
    TaskParams,
    advance_route_one,
    clip_scalar,
    current_waypoint,
    reward_terms_one,
    route_fraction,
)
from .world import World

__all__ = [
    "MazeSpec",
    "OmniNavEnv",
    "RandomMazeEnv",
    "action_to_wheels",
    "resolve_robot",
    "resolve_world",
    "task_route",
]

_TRAIL_MAX = 5000  # points kept per trail for rendering
_PLANNED: weakref.WeakKeyDictionary[World, np.ndarray] = weakref.WeakKeyDictionary()


def resolve_robot(robot: RobotParams | str | Path | None) -> RobotParams | None:
    """A robot argument: parameters, a robot XML file, or None (the world's robot)."""
    if robot is None or isinstance(robot, RobotParams):
        return robot
    from .robot_xml import load_robot

    return load_robot(robot)


def resolve_world(world: World | str | Path | None, robot: RobotParams | None = None) -> World:
    """A world argument: a ``World``, a world file path (XML scene or maze text), or None for the
    paper's maze. ``robot`` replaces the world's robot when given."""
    if world is None:
        from . import WORLDS_DIR

        world = WORLDS_DIR / "paper_maze.xml"
    if isinstance(world, World):
        return world if robot is None else dataclasses.replace(world, robot=robot)
    if isinstance(world, (str, Path)):
        from .world_xml import load_world

        return load_world(Path(world), robot=robot)
    raise TypeError(f"world must be a World or a path, got {type(world).__name__}")


def task_route(world: World) -> np.ndarray:
    """The route the task follows: the world's ``<route>``, else one planned to its ``<goal>``
    (planned once per World object and cached: a plan takes tens of ms). A fresh array."""
    if len(world.route):
        return np.array(world.route, dtype=np.float64)
    if world.goal is not None:
        route = _PLANNED.get(world)
        if route is None:
            from .planner import plan_route

            route = np.asarray(plan_route(world), dtype=np.float64).reshape(-1, 2)
            _PLANNED[world] = route
        return route.copy()
    raise ValueError(
        f"world {world.name!r} has neither a route nor a goal; give options={{'route': ...}}"
    )


def action_to_wheels(action: np.ndarray, mode: str, robot: RobotParams) -> np.ndarray:
    """Rim speed references (..., 3) [m/s] from actions (..., 3) in [-1, 1] (already clipped)."""
    w = robot.wheels
    a = np.asarray(action, dtype=np.float64)
    if mode == "wheels":
        return a * w.max_speed
    body = a * np.array([w.max_speed, w.max_speed, w.max_speed / w.center_dist])
    return clip_wheels(wheel_speeds_robot(body, w.angles_array, w.center_dist), w.max_speed)


def _invalid_as_inf(ir: np.ndarray) -> np.ndarray:
    """A fresh float64 copy of IR distances with invalid (NaN) readings as inf."""
    ir = np.array(ir, dtype=np.float64)
    ir[np.isnan(ir)] = np.inf
    return ir


def check_action(action: Any, shape: tuple[int, ...] = (3,)) -> np.ndarray:
    """The action as float64, clipped to [-1, 1]; ``ValueError`` naming it if not finite."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got action={action!r}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite (no NaN or inf), got action={action!r}")
    return np.clip(a, -1.0, 1.0)


@dataclasses.dataclass(frozen=True)
class MazeSpec:
    """The distribution of random mazes: sizes drawn uniformly from the inclusive ranges."""

    rows: tuple[int, int] = (3, 5)
    cols: tuple[int, int] = (3, 5)
    kwargs: tuple[tuple[str, Any], ...] = ()  # extra keyword arguments of ``generate_maze``

    def __post_init__(self) -> None:
        for name in ("rows", "cols"):
            lo, hi = getattr(self, name)
            if not 1 <= lo <= hi:
                raise ValueError(f"{name} range must satisfy 1 <= lo <= hi, got {(lo, hi)}")

    def sample(self, rng: np.random.Generator, robot: RobotParams | None = None) -> World:
        """A new maze; its start and solution route come from the generator."""
        from .maze import generate_maze

        rows = int(rng.integers(self.rows[0], self.rows[1] + 1))
        cols = int(rng.integers(self.cols[0], self.cols[1] + 1))
        kw = dict(self.kwargs)
        if robot is not None:
            kw["robot"] = robot
        return generate_maze(rng, rows, cols, **kw)


class OmniNavEnv(gym.Env):
    """Navigate a route of waypoints from the EKF belief (see the module docstring).

    Args:
        world: a ``World``, a world file path, or None (the paper's maze).
        robot: robot parameters or a robot XML file; None keeps the world's.
        action_mode: "wheels" (rim speed references) or "body" (robot-frame velocities).
        obs_mode: "vector" (flat Box) or "dict".
        terminate_on_collision: end the episode when the robot touches a wall.
        render_mode: None, "human" or "rgb_array".
        sensor_noise, slip: noise switches of the simulator (ignored with ``plant=``).
        plant: any plant (``reset(pose) / step(refs) -> RobotFrame``) to use instead of the
            simulator, e.g. the serial gate of the hardware env.
        task: reward weights and waypoint tolerance (``terminate_on_collision`` overrides its flag).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 25}

    def __init__(
        self,
        world: World | str | Path | None = None,
        robot: RobotParams | str | Path | None = None,
        action_mode: str = "wheels",
        obs_mode: str = "vector",
        terminate_on_collision: bool = True,
        render_mode: str | None = None,
        sensor_noise: bool = True,
        slip: bool = True,
        plant: Any = None,
        task: TaskParams | None = None,
    ) -> None:
        if action_mode not in ("wheels", "body"):
            raise ValueError(f"action_mode must be 'wheels' or 'body', got {action_mode!r}")
        if obs_mode not in ("vector", "dict"):
            raise ValueError(f"obs_mode must be 'vector' or 'dict', got {obs_mode!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.action_mode = action_mode
        self.obs_mode = obs_mode
        self.render_mode = render_mode
        self.sensor_noise = bool(sensor_noise)
        self.slip = bool(slip)
        self.task = dataclasses.replace(
            task or TaskParams(), terminate_on_collision=bool(terminate_on_collision)
        )
        self._robot_override = resolve_robot(robot)
        self._user_plant = plant
        self.world = self._initial_world(world)
        self.robot = self.world.robot if self.world is not None else (
            self._robot_override or default_robot()
        )
        self._d_max = np.array([s.d_max for s in self.robot.sensors], dtype=np.float64)
        self._d_max_t = tuple(self._d_max.tolist())  # for the scalar observation
        self._max_speed = float(self.robot.wheels.max_speed)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.observation_space = (
            obs_lib.vector_space(self._d_max)
            if obs_mode == "vector"
            else obs_lib.dict_space(self._d_max)
        )
        self.render_size = RENDER_SIZE  # (width, height); rgb_array frames are (H, W, 3)
        self.plant: Any = plant
        self.localizer: Any = None
        self._localizer_world: World | None = None
        self._renderer: Renderer | None = None
        self._frame: Any = None
        self._estimate_pose = np.zeros(3)
        self._estimate_cov = np.eye(3)
        self.route = np.zeros((0, 2))
        self._route_src: np.ndarray | None = None  # the array _route_pts was made from
        self._route_pts: list[list[float]] = []  # self.route as floats (the scalar step)
        self.waypoint_index = 0
        self._true_pose = np.zeros(3)
        self._trail_true: list[np.ndarray] = []
        self._trail_est: list[np.ndarray] = []

    # -- construction helpers -----------------------------------------------------------------
    def _initial_world(self, world: Any) -> World | None:
        return resolve_world(world, self._robot_override)

    def _next_world(self, rng: np.random.Generator) -> World:
        """The world of the next episode (the random-maze env draws a new one)."""
        return self.world

    def _make_plant(self, rng: np.random.Generator) -> Any:
        if self._user_plant is not None:
            return self._user_plant
        from .sim_plant import SimPlant

        return SimPlant(self.world, rng, sensor_noise=self.sensor_noise, slip=self.slip)

    def _make_localizer(self) -> Any:
        if self.localizer is None or self._localizer_world is not self.world:
            from .localization import Localizer

            self.localizer = Localizer(self.world.walls, self.robot)
            self._localizer_world = self.world
        return self.localizer

    # -- Gymnasium API -------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode. ``options``: ``pose`` (x, y, theta) start pose (default the world's
        start), ``route`` (n, 2) waypoints (default the world's route or a planned one)."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"pose", "route"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: pose, route")
        world_rng, plant_rng = self.np_random.spawn(2)
        self.world = self._next_world(world_rng)
        pose = np.asarray(options.get("pose", self.world.start), dtype=np.float64).reshape(3)
        if "route" in options:
            route = np.asarray(options["route"], dtype=np.float64).reshape(-1, 2)
        else:
            route = task_route(self.world)
        if len(route) == 0:
            raise ValueError("the route must have at least one waypoint")
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(route))):
            raise ValueError(f"pose and route must be finite, got pose={pose}, route={route}")
        self.route = route
        self.waypoint_index = 0
        self.plant = self._make_plant(plant_rng)
        frame = self.plant.reset(pose)
        self._frame = frame
        self._true_pose = self._truth(frame, pose)
        localizer = self._make_localizer()
        est = localizer.reset(pose)
        self._set_estimate(est, pose)
        self._last_estimate, self._last_refs = est, np.zeros(3)
        self._trail_true = [self._true_pose.copy()]
        self._trail_est = [self._estimate_pose.copy()]
        zero_terms = {k: 0.0 for k in TERMS}
        if self.render_mode == "human":
            self.render()
        return self._observation(frame), self._info(frame, zero_terms)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._frame is None:
            raise RuntimeError("call reset() before step()")
        refs = self._action_refs(action)
        frame = self.plant.step(refs)
        est = self.localizer.update(frame)
        self._set_estimate(est, None)
        self._last_estimate, self._last_refs = est, refs
        px, py = self._true_pose[0], self._true_pose[1]
        self._true_pose = self._truth(frame, self._estimate_pose)
        self._frame = frame
        # the scalar twins of advance_route / reward_terms / terminated (tested equal)
        route = self._route_points()
        index, reached, progress = advance_route_one(
            float(px), float(py), float(self._true_pose[0]), float(self._true_pose[1]), route,
            int(self.waypoint_index), self.task.waypoint_tolerance,
        )
        self.waypoint_index = index
        obs = self._observation(frame)
        ir_true = self._ir_true()
        collision = bool(frame.collision)
        terms, reward = reward_terms_one(
            progress, reached, collision, self.task,
            ir_true.tolist() if self.task.w_near != 0.0 else None,
        )
        done = index >= len(route) or (self.task.terminate_on_collision and collision)
        self._trail_true.append(self._true_pose.copy())
        self._trail_est.append(self._estimate_pose.copy())
        if len(self._trail_true) > _TRAIL_MAX:
            del self._trail_true[0], self._trail_est[0]
        info = self._info(frame, terms, ir_true)
        if self.render_mode == "human":
            self.render()
        return obs, reward, bool(done), False, info

    # -- what the last step saw (for recorders and diagnostics; read-only) -----------------------
    @property
    def last_frame(self) -> Any:
        """The RobotFrame of the last reset or step (None before the first reset)."""
        return self._frame

    @property
    def last_estimate(self) -> Any:
        """The localizer's Estimate of the last reset or step (None before the first reset)."""
        return getattr(self, "_last_estimate", None)

    @property
    def last_wheel_refs(self) -> np.ndarray | None:
        """(3,) rim speed references sent to the plant by the last step [m/s] (zeros after a
        reset, None before the first reset)."""
        refs = getattr(self, "_last_refs", None)
        return None if refs is None else np.array(refs, dtype=np.float64)

    # -- pieces of a step ----------------------------------------------------------------------
    def _action_refs(self, action: Any) -> np.ndarray:
        """``action_to_wheels(check_action(action), ...)`` with plain floats in wheels mode."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,), got action={action!r}")
        a0, a1, a2 = a.tolist()
        if not (math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2)):
            raise ValueError(f"action must be finite (no NaN or inf), got action={action!r}")
        c0, c1, c2 = (clip_scalar(a0, -1.0, 1.0), clip_scalar(a1, -1.0, 1.0),
                      clip_scalar(a2, -1.0, 1.0))
        if self.action_mode == "wheels":
            ms = self._max_speed
            return np.array([c0 * ms, c1 * ms, c2 * ms])
        return action_to_wheels(np.array([c0, c1, c2]), self.action_mode, self.robot)

    def _route_points(self) -> list[list[float]]:
        """``self.route`` as a list of [x, y] floats (rebuilt when the route array changes)."""
        if self._route_src is not self.route:
            self._route_pts = np.asarray(self.route, dtype=np.float64).reshape(-1, 2).tolist()
            self._route_src = self.route
        return self._route_pts

    def _set_estimate(self, est: Any, fallback_pose: np.ndarray | None) -> None:
        if est is None:  # a localizer whose reset returns nothing: start from the given pose
            self._estimate_pose = np.array(fallback_pose, dtype=np.float64)
            self._estimate_cov = np.array(self.localizer.cov, dtype=np.float64)
            return
        self._estimate_pose = np.array(est.pose, dtype=np.float64).reshape(3)
        self._estimate_cov = np.array(est.cov, dtype=np.float64).reshape(3, 3)

    @staticmethod
    def _truth(frame: Any, fallback: np.ndarray) -> np.ndarray:
        """The true pose of a frame; a plant without ground truth falls back to the estimate."""
        if frame.true_pose is None:
            return np.array(fallback, dtype=np.float64).reshape(3)
        return np.array(frame.true_pose, dtype=np.float64).reshape(3)

    def _observation(self, frame: Any) -> Any:
        route = self._route_points()
        n = len(route)
        ir = np.asarray(frame.ir, dtype=np.float64)
        if ir.shape == (len(self._d_max_t),):  # the scalar twin of build_observation
            cov = self._estimate_cov.reshape(9).tolist()
            obs = obs_lib.build_observation_one(
                self._estimate_pose.tolist(), (cov[0], cov[4], cov[8]), ir.tolist(),
                self._d_max_t, route[min(self.waypoint_index, n - 1)], self.waypoint_index / n,
            )
        else:  # let the batched builder raise (or broadcast) as it always did
            obs = obs_lib.build_observation(
                self._estimate_pose, self._estimate_cov, frame.ir, self._d_max,
                current_waypoint(self.route, n, self.waypoint_index),
                route_fraction(n, self.waypoint_index),
            )
        return obs if self.obs_mode == "vector" else obs_lib.to_dict(obs)

    def _ir_true(self) -> np.ndarray:
        ir = getattr(self.plant, "ir_true", None)
        return np.full(6, np.nan) if ir is None else np.array(ir, dtype=np.float64)

    def _info(
        self, frame: Any, terms: dict[str, float], ir_true: np.ndarray | None = None
    ) -> dict[str, Any]:
        """The info dict (fresh arrays); ``ir_true``: a fresh ``_ir_true()`` already made."""
        return {
            "true_pose": self._true_pose.copy(),
            "pose_estimate": self._estimate_pose.copy(),
            "pose_cov": self._estimate_cov.copy(),
            "ir_true": self._ir_true() if ir_true is None else ir_true,
            "ir_measured": _invalid_as_inf(frame.ir),
            "waypoint_index": int(self.waypoint_index),
            "route": self.route.copy(),
            "collision": bool(frame.collision),
            "reward_terms": dict(terms),
        }

    # -- rendering -----------------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; set render_mode at creation")
            return None
        if self._frame is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, self.metadata["render_fps"],
                                      self.render_size)
        state = RenderState(
            true_pose=self._true_pose, est_pose=self._estimate_pose, cov=self._estimate_cov,
            ir_measured=np.asarray(self._frame.ir), route=self.route,
            waypoint_index=self.waypoint_index, collision=bool(self._frame.collision),
            true_trail=self._trail_true, est_trail=self._trail_est,
        )
        return self._renderer.draw(self.world, state)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._user_plant is not None and hasattr(self._user_plant, "close"):
            self._user_plant.close()

    # pickling: the renderer (pygame surfaces, a window) is not part of the state
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state


class RandomMazeEnv(OmniNavEnv):
    """``OmniNavEnv`` on a new seeded maze every reset (``OmniEnv/RandomMaze-v0``).

    Args:
        rows, cols: inclusive ranges of the maze size in cells, drawn uniformly each reset.
        maze_kwargs: further keyword arguments of ``omni_env.maze.generate_maze``.
        **kwargs: those of ``OmniNavEnv`` (except ``world``).
    """

    def __init__(
        self,
        rows: tuple[int, int] = (3, 5),
        cols: tuple[int, int] = (3, 5),
        maze_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if "world" in kwargs:
            raise TypeError("RandomMazeEnv draws its own worlds; do not pass world=")
        self.maze_spec = MazeSpec(
            tuple(rows), tuple(cols), tuple(sorted((maze_kwargs or {}).items()))
        )
        super().__init__(world=None, **kwargs)

    def _initial_world(self, world: Any) -> World | None:
        return None  # the first reset draws the first maze

    def _next_world(self, rng: np.random.Generator) -> World:
        return self.maze_spec.sample(rng, self.robot)
