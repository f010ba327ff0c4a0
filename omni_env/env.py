"""``OmniNavEnv``: the plant, the localizer and the navigation task behind Gymnasium's API.

One step is the data flow of DESIGN section 1::

    action -> wheel references -> plant -> localizer -> route progress, reward terms, done
           -> observation -> info

run by a core (``omni_env.engine.core``): ``SimCore(1)``, the simulator, localizer and task as one
fused numba kernel (the N = 1 case of the vector env's), or, with ``plant=``, ``PlantCore``:
``plant.step`` and the filterpy ``Localizer`` with the same task and observation stages (route
progress, the waypoint reached on the true pose, comes before the observation because the
observation shows the next waypoint). The two agree to 1e-9 (tests/test_core.py).

Spaces:
    action: ``Box(-1, 1, (3,), float32)``, clipped. ``action_mode="wheels"``: the three rim speed
        references, ``a * max_speed`` [m/s]. ``action_mode="body"``: robot-frame
        ``(vx, vy, w) = a * (max_speed, max_speed, max_speed / L)`` [m/s, m/s, rad/s], turned into
        rim speeds by eq. 13 and scaled down together (``clip_wheels``) when a wheel would exceed
        the limit (``omni_env.model.action``, the one definition agents follow). NaN or inf
        raises ``ValueError``.
    observation: ``obs_mode="vector"``: ``Box((17,), float32)``, the layout of
        ``omni_env.model.observation`` (EKF x, y, cos, sin; EKF stds; six measured IR distances with
        invalid = d_max; next waypoint in the robot frame and its distance; fraction of the route
        done). ``obs_mode="dict"``: the same entries as a flat ``Dict``.

Reward and termination: ``omni_env.model.task`` (named, weighted terms judged on the true pose).
Truncation: the step limit of the registration (``TimeLimit``).

``info`` keys (every step and at reset): ``true_pose`` (3,), ``pose_estimate`` (3,), ``pose_cov``
(3, 3), ``ir_true`` (6,) exact distances [m] (inf = nothing hit; NaN when the plant has no
ground truth), ``ir_measured`` (6,) [m] (inf = invalid, no reading in range: inf rather than the
frame's NaN so that infos compare equal, as gymnasium's checker requires), ``waypoint_index``,
``route`` (n, 2), ``collision``, ``reward_terms`` (name -> weighted value), ``is_success`` (the
route is done and this step had no collision: SB3's ``EvalCallback`` success rate),
``clearance`` [m] (the true distance from the body's edge to the nearest wall line; negative =
overlap, inf = no walls, NaN when the plant has no ground truth). With ``randomize=`` also
``plant_params`` (the episode's true robot, ``TrueRobot.as_info()``). With odometry drift
calibration (``LocalizerConfig.drift_std``; ``from_tolerances``, the default with
``randomize=``, sets it) also ``odometry_drift`` (7,): the EKF's estimate of the odometry's
error map (``model.ekf.DRIFT_NAMES``: k_x, k_y [rad/m], k_th, t_xx, t_xy, t_yx, t_yy [-]) and
``ir_latency_offset`` [s]: its estimate of the IR readings' age minus the stated
``ir_latency`` (0 without the latency state). All arrays are fresh every call.

Domain randomization (``randomize=``: None, a preset name of ``omni_env.randomization.PRESETS``,
a ranges file or a ``Ranges``): each reset draws the episode's true robot from ``np_random``
(``randomization.sample_plant`` on a third child of the plant stream, so the world and the
noise are those of the same seed without randomization) and the
simulator moves it; the localizer and the controller keep the nominal robot file.

Randomness: everything is drawn from ``self.np_random``; each reset spawns two child streams
(``Generator.spawn``), one for the world (the random maze) and one for the plant's noise.
"""

from __future__ import annotations

import dataclasses
import weakref
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from .engine.core import SimCore
from .env_checks import check_action, check_pose
from .frames import RobotFrame
from .localization import Estimate, LocalizerConfig
from .model.ekf import DRIFT_STATES, LATENCY_STATE
from .model import observation as obs_lib
from .model.action import (
    DEFAULT_ACTION_MODE,
    action_space,
    action_to_wheels,
    check_action_mode,
)
from .model.task import TERMS, TaskParams
from .plant_core import PlantCore
from .randomization import Ranges, TrueRobot, resolve_ranges, sample_plant
from .render import RENDER_SIZE, Renderer, RenderState
from .robot import RobotParams, default_robot
from .world import World

__all__ = [
    "MazeSpec",
    "OmniNavEnv",
    "RandomMazeEnv",
    "action_to_wheels",  # (omni_env.model.action's, for older imports)
    "resolve_robot",
    "resolve_world",
    "task_route",
]

_TRAIL_MAX = 5000  # points kept per trail for rendering
_ROW0 = np.zeros(1, dtype=np.int64)  # the single env is row 0 of its core
_PLANNED: weakref.WeakKeyDictionary[World, np.ndarray] = weakref.WeakKeyDictionary()


def resolve_robot(robot: RobotParams | str | Path | None) -> RobotParams | None:
    """A robot argument: parameters, a robot XML file, or None (the world's robot)."""
    if robot is None or isinstance(robot, RobotParams):
        return robot
    from .robot_xml import load_robot

    return load_robot(robot)


def resolve_world(world: World | str | Path | None, robot: RobotParams | None = None) -> World:
    """A world argument: a ``World``, a world file path (XML scene or maze text) or the name of a
    shipped world (``"corridor.xml"``; a path that exists wins), or None for the paper's maze. ``robot`` replaces the world's robot when given."""
    if world is None:
        world = "paper_maze.xml"  # shipped (omni_env.resources)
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


def _invalid_as_inf(ir: np.ndarray) -> np.ndarray:
    """A fresh float64 copy of IR distances with invalid (NaN) readings as inf."""
    out = np.array(ir, dtype=np.float64)
    out[np.isnan(out)] = np.inf  # (np.where costs 2-3x as much on the six readings of a step)
    return out


@dataclasses.dataclass(frozen=True)
class MazeSpec:
    """The distribution of random mazes: sizes drawn uniformly from the inclusive ranges (an int
    is a fixed size: ``rows=4`` is ``(4, 4)``)."""

    rows: tuple[int, int] = (3, 5)
    cols: tuple[int, int] = (3, 5)
    kwargs: tuple[tuple[str, Any], ...] = ()  # extra keyword arguments of ``generate_maze``

    def __post_init__(self) -> None:
        from .maze import size_range

        for name in ("rows", "cols"):
            object.__setattr__(self, name, size_range(getattr(self, name), name))
        object.__setattr__(self, "kwargs", tuple(sorted(dict(self.kwargs).items())))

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
        action_mode: "wheels" (rim speed references, the default) or "body" (robot-frame
            velocities): ``omni_env.model.action``; agents read it as ``env.unwrapped.action_mode``.
        obs_mode: "vector" (flat Box) or "dict".
        terminate_on_collision: end the episode when the robot touches a wall.
        render_mode: None, "human" or "rgb_array".
        sensor_noise, slip: noise switches of the simulator (ignored with ``plant=``).
        plant: any plant (``reset(pose) / step(refs) -> RobotFrame``) to use instead of the
            simulator, e.g. the serial gate of the hardware env; it runs with the filterpy
            ``Localizer`` (``plant_core.PlantCore``). Without it the simulator, localizer and task run
            as ``core.SimCore(1)``, one fused kernel per step.
        task: reward weights and waypoint tolerance (``terminate_on_collision`` overrides its flag).
        localizer: the estimator's stated margins and options (``LocalizerConfig``: Q's slip,
            ``ir_latency``, ``init_from_p0``, ``LocalizerConfig.paper()``). None: the default
            config, or with ``randomize=`` the margins of its tolerances
            (``LocalizerConfig.from_tolerances``: what a user who knows them would state; never
            the episode's true draw). The estimator runs on ``robot``, the nominal file.
        randomize: domain randomization (module docstring): None (the plant is the robot file),
            ``"ideal"``, ``"paper"``, ``"realistic"``, ``"harsh"``, a ranges file or a ``Ranges``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 25}

    def __init__(
        self,
        world: World | str | Path | None = None,
        robot: RobotParams | str | Path | None = None,
        action_mode: str = DEFAULT_ACTION_MODE,
        obs_mode: str = "vector",
        terminate_on_collision: bool = True,
        render_mode: str | None = None,
        sensor_noise: bool = True,
        slip: bool = True,
        plant: Any = None,
        task: TaskParams | None = None,
        localizer: LocalizerConfig | None = None,
        randomize: str | Path | Ranges | None = None,
    ) -> None:
        check_action_mode(action_mode)
        self.randomize = resolve_ranges(randomize)
        if self.randomize is not None and plant is not None:
            raise ValueError("randomize= needs the simulator: it cannot change a plant= robot")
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
        self.world = self._initial_world(world)
        self.robot = self.world.robot if self.world is not None else (
            self._robot_override or default_robot()
        )
        self._d_max = np.array([s.d_max for s in self.robot.sensors], dtype=np.float64)
        if localizer is None and self.randomize is not None:
            # the margins of the randomization's tolerances (LocalizerConfig.from_tolerances)
            localizer = LocalizerConfig.from_tolerances(self.randomize, self.robot)
        self.localizer_config = localizer or LocalizerConfig()
        self.action_space = action_space()
        self.observation_space = (
            obs_lib.vector_space(self._d_max)
            if obs_mode == "vector"
            else obs_lib.dict_space(self._d_max)
        )
        self.render_size = RENDER_SIZE  # (width, height); rgb_array frames are (H, W, 3)
        self.plant: Any = plant
        self._core: SimCore | PlantCore = (
            SimCore(1, self.robot, self.task, action_mode, self.sensor_noise, self.slip,
                    localizer=localizer)
            if plant is None else PlantCore(plant, self.robot, self.task, action_mode,
                                            action_to_wheels, localizer)
        )
        self._action = np.zeros((1, 3))
        self._slip_rng: np.random.Generator | None = None
        self._sensor_rng: np.random.Generator | None = None
        self._started = False
        self._truth: TrueRobot | None = None  # the episode's true robot (with randomize=)
        self._renderer: Renderer | None = None
        self.route = np.zeros((0, 2))
        self._trail_true: list[np.ndarray] = []
        self._trail_est: list[np.ndarray] = []

    # -- construction helpers -----------------------------------------------------------------
    def _initial_world(self, world: Any) -> World | None:
        return resolve_world(world, self._robot_override)

    def _next_world(self, rng: np.random.Generator) -> World:
        """The world of the next episode (the random-maze env draws a new one)."""
        return self.world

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
        world = self._next_world(world_rng)  # env.world changes only if the reset is valid
        pose = check_pose(world, options["pose"]) if "pose" in options else world.start
        self.world = world
        if "route" in options:
            route = np.asarray(options["route"], dtype=np.float64).reshape(-1, 2)
        else:
            route = task_route(self.world)
        if len(route) == 0:
            raise ValueError("the route must have at least one waypoint")
        if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(route))):
            raise ValueError(f"pose and route must be finite, got pose={pose}, route={route}")
        self.route = route
        core = self._core
        core.set_walls(self.world.walls)
        core.set_routes(_ROW0, [route])
        # the plant's two noise streams, in SimPlant's order (sensor, slip), and the true robot's
        self._sensor_rng, self._slip_rng, truth_rng = plant_rng.spawn(3)
        if self.randomize is not None:
            self._truth = sample_plant(self.robot, self.randomize, truth_rng)
            core.set_plant(_ROW0, self._truth)
        core.reset_rows(_ROW0, pose[None], self._sensor_rng)
        self._started = True
        self._action[:] = 0.0
        self._trail_true = [core.pose[0].copy()]
        self._trail_est = [core.x[0].copy()]
        if self.render_mode == "human":
            self.render()
        return self._observation(), self._info()

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = check_action(action, (3,))
        self._action[0] = a
        core = self._core
        core.step(self._action, self._slip_rng, self._sensor_rng)
        if self.render_mode is not None:  # the trails are drawn, nothing else reads them
            self._trail_true.append(core.pose[0].copy())
            self._trail_est.append(core.x[0].copy())
            if len(self._trail_true) > _TRAIL_MAX:
                del self._trail_true[0], self._trail_est[0]
            if self.render_mode == "human":
                self.render()
        return (self._observation(), float(core.reward[0]), bool(core.done[0]), False,
                self._info())

    # -- what the last step saw (for recorders and diagnostics; read-only) -----------------------
    @property
    def waypoint_index(self) -> int:
        """Index of the waypoint being sought (== len(route) once the route is done)."""
        return int(self._core.index[0])

    @property
    def last_frame(self) -> RobotFrame | None:
        """The RobotFrame of the last reset or step (None before the first reset)."""
        return self._core.frame(0) if self._started else None

    @property
    def last_estimate(self) -> Estimate | None:
        """The localizer's Estimate of the last reset or step (None before the first reset)."""
        return self._core.estimate(0) if self._started else None

    @property
    def last_wheel_refs(self) -> np.ndarray | None:
        """(3,) rim speed references sent to the plant by the last step [m/s] (zeros after a
        reset, None before the first reset)."""
        return self._core.refs[0].copy() if self._started else None

    # -- outputs -------------------------------------------------------------------------------
    def _observation(self) -> Any:
        obs = self._core.obs[0].copy()
        return obs if self.obs_mode == "vector" else obs_lib.to_dict(obs)

    def _info(self) -> dict[str, Any]:
        """The info dict of the last reset or step (fresh arrays)."""
        core = self._core
        return {
            "true_pose": core.pose[0].copy(),
            "pose_estimate": core.x[0].copy(),
            "pose_cov": core.P[0].copy(),
            "ir_true": core.ir_true[0].copy(),
            "ir_measured": _invalid_as_inf(core.ir[0]),
            "waypoint_index": int(core.index[0]),
            "route": self.route.copy(),
            "collision": bool(core.collision[0]),
            "reward_terms": dict(zip(TERMS, core.terms[0].tolist())),
            # route done without a collision on this step (SB3's EvalCallback and HER read it)
            "is_success": bool(core.index[0] >= len(self.route) and not core.collision[0]),
            "clearance": float(core.clearance[0]),
        } | ({} if self._truth is None else {"plant_params": self._truth.as_info()}) | (
            {"odometry_drift": core.kappa[0, :DRIFT_STATES].copy(),
             "ir_latency_offset": float(core.kappa[0, LATENCY_STATE])}
            if any(self.localizer_config.drift_std) else {})

    # -- rendering -----------------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; set render_mode at creation")
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, self.metadata["render_fps"],
                                      self.render_size)
        core = self._core
        state = RenderState(
            true_pose=core.pose[0], est_pose=core.x[0], cov=core.P[0], ir_measured=core.ir[0],
            route=self.route, waypoint_index=int(core.index[0]),
            collision=bool(core.collision[0]), true_trail=self._trail_true,
            est_trail=self._trail_est,
        )
        return self._renderer.draw(self.world, state)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if isinstance(self._core, PlantCore):
            self._core.close()

    # pickling: the renderer (pygame surfaces, a window) is not part of the state
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state


class RandomMazeEnv(OmniNavEnv):
    """``OmniNavEnv`` on a new seeded maze every reset (``OmniEnv/RandomMaze-v0``).

    Args:
        rows, cols: inclusive ranges of the maze size in cells, drawn uniformly each reset, or
            one size. ``env.unwrapped.maze_spec`` may be replaced between episodes (a curriculum:
            ``omni_env.curriculum``).
        maze_kwargs: further keyword arguments of ``omni_env.maze.generate_maze``, e.g.
            ``{"random_cells": True}`` for a random start and goal cell every episode.
        **kwargs: those of ``OmniNavEnv`` (except ``world``).
    """

    def __init__(
        self,
        rows: int | tuple[int, int] = (3, 5),
        cols: int | tuple[int, int] = (3, 5),
        maze_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if "world" in kwargs:
            raise TypeError("RandomMazeEnv draws its own worlds; do not pass world=")
        self.maze_spec = MazeSpec(rows, cols, tuple((maze_kwargs or {}).items()))
        super().__init__(world=None, **kwargs)

    def _initial_world(self, world: Any) -> World | None:
        return None  # the first reset draws the first maze

    def _next_world(self, rng: np.random.Generator) -> World:
        return self.maze_spec.sample(rng, self.robot)
