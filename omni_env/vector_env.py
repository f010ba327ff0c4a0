"""``OmniNavVectorEnv``: N robots advanced together with arrays, a ``gymnasium.vector.VectorEnv``.

The same dynamics as ``OmniNavEnv`` with no Python loop over robots in the step: the env runs on
``core.SimCore(N)``, whose one fused numba kernel per period takes every robot through the
simulator (motors, slip, kinematics, swept-circle collisions, ray cast, ADC sensor model), the
localizer (odometry, EKF predict, expected readings, pair estimates, fusion, EKF update), the
task and the observation (one serial loop over robots; from ``engine.core.PARALLEL_MIN_ROBOTS``
robots one range of robots per core, in threads: ``engine.threads``). The single env is the
N = 1 case of the same core, so the two agree exactly; the core agrees with the numba-free model
tier (``SimPlant``, the filterpy ``Localizer``, ``model.task`` and ``model.observation``) to
1e-9 (tests/test_core.py).

Autoreset (``metadata["autoreset_mode"]``, chosen by the ``autoreset_mode`` argument):

- ``AutoresetMode.NEXT_STEP`` (default, as ``SyncVectorEnv``): the step after an episode ended
  resets that env; it returns the first observation of the new episode with reward 0 and
  ``terminated = truncated = False`` (the action for that env is ignored).
- ``AutoresetMode.SAME_STEP`` (used by the SB3 adapter): a finished env is reset in the step
  that ends it; the returned observation is the new episode's first, the last one is in
  ``info["final_obs"]`` (and its info in ``info["final_info"]``), masked by ``info["_final_obs"]``.

``info`` holds the single env's keys batched (``true_pose (N, 3)``, ``pose_estimate``, ``pose_cov
(N, 3, 3)``, ``ir_true (N, n)``, ``ir_measured``, ``waypoint_index (N,)``, ``route (N, M, 2)``
padded with NaN beyond each route's length, ``collision (N,)``, ``reward_terms`` a dict of (N,)
arrays, ``is_success (N,)``), each with its ``_key`` mask as ``SyncVectorEnv`` writes them.

Randomness: env i's reset-time draws (the random maze) come from its own generator, seeded
``seed + i`` exactly like the i-th env of a ``SyncVectorEnv``, so worlds and starts agree with
it; the per-step noise (sensor noise, slip) comes from two batch streams spawned from the vector
env's own seed, so with noise on the realizations differ from N single envs (with noise off the
two agree to rounding, see tests/test_vector_env.py).

Each env may have its own maze (``RandomMazeVectorEnv``): walls are then a ``model.geometry.WallBatch``
(one padded line array per env, with masks), updated when envs reset.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .engine.core import SimCore
from .env import (
    MazeSpec,
    resolve_robot,
    resolve_world,
    task_route,
)
from .env_checks import check_pose, check_reset_mask
from .localization import LocalizerConfig
from .model.ekf import DRIFT_STATES, LATENCY_STATE
from .model import observation as obs_lib
from .model.action import DEFAULT_ACTION_MODE, action_space, check_action_mode
from .model.geometry import WallBatch
from .model.task import TERMS, TaskParams
from .randomization import Ranges, TrueRobot, resolve_ranges, sample_plant
from .render import RENDER_SIZE, Renderer, RenderState
from .robot import RobotParams, default_robot
from .world import World

__all__ = ["OmniNavVectorEnv", "RandomMazeVectorEnv"]

_INFO_KEYS = ("true_pose", "pose_estimate", "pose_cov", "ir_true", "ir_measured",
              "waypoint_index", "route", "collision", "reward_terms", "is_success",
              "clearance")
_RANDOMIZED_KEYS = ("plant_params",)  # with randomize=


class OmniNavVectorEnv(VectorEnv):
    """N copies of ``OmniNavEnv`` in one batched simulation (see the module docstring).

    Args:
        num_envs: N.
        world, robot, action_mode, obs_mode, terminate_on_collision, sensor_noise, slip, task,
        localizer: as ``OmniNavEnv``.
        render_mode: None or "rgb_array" (draws env 0).
        max_episode_steps: truncation after this many steps (``gym.make_vec`` passes the
            registration's); None = never.
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` or ``SAME_STEP``.
        randomize: domain randomization as ``OmniNavEnv``: env i draws its true robot at each
            of its resets from its own generator (the plant stream's third child, as the single
            env with seed + i), into its own row of the core's PLANT table; ``info`` then has
            ``plant_params`` (a dict of (N, ...) arrays). ``info["clearance"]`` (N,) [m] is
            always there; with drift calibration (``LocalizerConfig.drift_std``, on by
            ``from_tolerances``) ``info["odometry_drift"]`` (N, 7) is the EKF's estimate of
            the odometry's error map (``model.ekf.DRIFT_NAMES``) and
            ``info["ir_latency_offset"]`` (N,) [s] that of the IR latency's offset from the
            stated one.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 25,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        world: World | str | Path | None = None,
        robot: RobotParams | str | Path | None = None,
        action_mode: str = DEFAULT_ACTION_MODE,
        obs_mode: str = "vector",
        terminate_on_collision: bool = True,
        render_mode: str | None = None,
        sensor_noise: bool = True,
        slip: bool = True,
        task: TaskParams | None = None,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        localizer: LocalizerConfig | None = None,
        randomize: str | Path | Ranges | None = None,
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        check_action_mode(action_mode)
        if obs_mode not in ("vector", "dict"):
            raise ValueError(f"obs_mode must be 'vector' or 'dict', got {obs_mode!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        mode = AutoresetMode(autoreset_mode)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {mode}")
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.num_envs = int(num_envs)
        self.randomize = resolve_ranges(randomize)
        self.truths: list[TrueRobot | None] = [None] * int(num_envs)  # episodes' true robots
        self._plant_info: dict[str, np.ndarray] = {}  # their as_info(), stacked (N, ...)
        self.action_mode = action_mode
        self.obs_mode = obs_mode
        self.render_mode = render_mode
        self.sensor_noise = bool(sensor_noise)
        self.slip = bool(slip)
        self.task = dataclasses.replace(
            task or TaskParams(), terminate_on_collision=bool(terminate_on_collision)
        )
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self._robot_override = resolve_robot(robot)
        self._shared_world = self._initial_world(world)
        self.robot = (self._shared_world.robot if self._shared_world is not None
                      else self._robot_override or default_robot())
        self._d_max = np.array([s.d_max for s in self.robot.sensors], dtype=np.float64)
        if localizer is None and self.randomize is not None:
            # the margins of the randomization's tolerances (LocalizerConfig.from_tolerances)
            localizer = LocalizerConfig.from_tolerances(self.randomize, self.robot)
        self.localizer_config = localizer or LocalizerConfig()
        self.core = SimCore(self.num_envs, self.robot, self.task, action_mode, self.sensor_noise,
                            self.slip, localizer=localizer)

        self.single_action_space = action_space()
        self.single_observation_space = (
            obs_lib.vector_space(self._d_max)
            if obs_mode == "vector"
            else obs_lib.dict_space(self._d_max)
        )
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        n = self.num_envs
        self.worlds: list[World | None] = [self._shared_world] * n
        self.walls: Any = None if self._shared_world is None else self._shared_world.walls
        if self.walls is not None:
            self.core.set_walls(self.walls)
        self.steps = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=bool)
        self._all = np.ones(n, dtype=bool)  # the info masks are copies of this
        self._env_rngs: list[np.random.Generator] = []
        self._sensor_rng: np.random.Generator | None = None
        self._slip_rng: np.random.Generator | None = None
        self._started = False
        self._renderer: Renderer | None = None
        self._trail_true: list[np.ndarray] = []
        self._trail_est: list[np.ndarray] = []

    # the core's arrays under the names the env has always had (live views, read-only use)
    state = property(lambda self: self.core.state)
    x = property(lambda self: self.core.x)
    P = property(lambda self: self.core.P)
    route = property(lambda self: self.core.route)
    count = property(lambda self: self.core.count)
    index = property(lambda self: self.core.index)

    # -- worlds -------------------------------------------------------------------------------
    def _initial_world(self, world: Any) -> World | None:
        return resolve_world(world, self._robot_override)

    def _next_world(self, i: int, rng: np.random.Generator) -> World:
        """The world of env ``i``'s next episode (random mazes draw a new one)."""
        return self._shared_world

    def _seed(self, seed: int | list[int | None] | None) -> None:
        """Env i's generator from ``seed + i`` (or ``seed[i]`` for a list, as SyncVectorEnv);
        the batch noise streams from a root apart from those."""
        n = self.num_envs
        if isinstance(seed, (list, tuple)):
            if len(seed) != n:
                raise ValueError(f"got {len(seed)} seeds for {n} envs")
            seeds = [None if s is None else int(s) for s in seed]
        else:
            seeds = [None if seed is None else int(seed) + i for i in range(n)]
        self._env_rngs = [seeding.np_random(s)[0] for s in seeds]
        known = None if any(s is None for s in seeds) else [*seeds, n, 0x5EED]
        root = np.random.SeedSequence(known)
        self._np_random = np.random.Generator(np.random.PCG64(root))
        self._np_random_seed = seeds[0]
        self._sensor_rng, self._slip_rng = self._np_random.spawn(2)

    # -- reset --------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset every env. ``seed``: env i uses ``seed + i``, or ``seed[i]`` for a list (as
        ``SyncVectorEnv``).
        ``options``: ``pose`` (3,) or (N, 3), ``route`` (n, 2) or (N, n, 2); ``reset_mask`` (N,)
        bool resets only those envs (the others keep running)."""
        options = dict(options or {})
        unknown = set(options) - {"pose", "route", "reset_mask"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: pose, route, "
                             "reset_mask")
        if seed is not None or not self._started:
            self._seed(seed)
        mask = options.pop("reset_mask", None)
        rows = (np.arange(self.num_envs) if mask is None
                else check_reset_mask(mask, self.num_envs))
        if not self._started and len(rows) != self.num_envs:
            raise ValueError("the first reset must reset every env")
        self._reset_rows(rows, options)
        self._started = True
        self._autoreset[rows] = False
        return self._output_obs(self.core.obs.copy()), self._info()

    def _reset_rows(self, rows: np.ndarray, options: dict[str, Any] | None = None) -> None:
        """Start new episodes in envs ``rows`` (worlds, routes, plant, filter, counters)."""
        if len(rows) == 0:
            return
        options = options or {}
        n = self.num_envs
        poses = np.empty((len(rows), 3))
        routes: list[np.ndarray] = []
        opt_pose = options.get("pose")
        opt_route = options.get("route")
        core = self.core
        shared = self._shared_world
        if shared is not None and opt_pose is None and opt_route is None and \
                self.randomize is None:
            # the autoreset path: one world, its start and route for every row (no row loop)
            core.set_routes(rows, [task_route(shared)] * len(rows))
            core.reset_rows(rows, np.broadcast_to(shared.start, (len(rows), 3)),
                            self._sensor_rng)
            self._episode_started(rows)
            return
        changed = False
        for k, i in enumerate(rows):  # per-env draws at reset only, never in the step
            if self._shared_world is None or self.randomize is not None:
                # as OmniNavEnv.reset: (world, plant) child streams, the true robot from the
                # plant stream's third child
                world_rng, plant_rng = self._env_rngs[i].spawn(2)
            if self._shared_world is None:
                world = self._next_world(int(i), world_rng)
            else:
                world = self._shared_world
            if self.randomize is not None:
                self._set_truth(int(i), sample_plant(self.robot, self.randomize,
                                                     plant_rng.spawn(3)[2]))
            poses[k] = world.start if opt_pose is None else check_pose(
                world, _row(opt_pose, i, n, 3))
            changed |= world is not self.worlds[i]
            self.worlds[i] = world
            route = task_route(world) if opt_route is None else _route_row(opt_route, i, n)
            if len(route) == 0:
                raise ValueError("the route must have at least one waypoint")
            routes.append(route)
        if not np.all(np.isfinite(poses)):
            raise ValueError(f"reset poses must be finite, got {poses}")
        if changed and self._shared_world is None:
            self.walls = self._restack_walls(rows)
        core.set_walls(self.walls)
        core.set_routes(rows, routes)
        core.reset_rows(rows, poses, self._sensor_rng)
        self._episode_started(rows)

    def _set_truth(self, i: int, truth: TrueRobot) -> None:
        """Env i's episode runs on the true robot ``truth`` (its own PLANT row)."""
        self.truths[i] = truth
        self.core.set_plant(np.array([i]), truth)
        for k, v in truth.as_info().items():
            if k not in self._plant_info:
                self._plant_info[k] = np.zeros((self.num_envs, *np.shape(v)),
                                               dtype=np.asarray(v).dtype)
            self._plant_info[k][i] = v

    def _episode_started(self, rows: np.ndarray) -> None:
        self.steps[rows] = 0
        if 0 in rows:
            self._trail_true = [self.core.pose[0].copy()]
            self._trail_est = [self.core.x[0].copy()]

    def _restack_walls(self, rows: np.ndarray) -> WallBatch:
        """The per-env WallBatch after envs ``rows`` got new mazes (only those rows rebuilt)."""
        old = self.walls
        if not isinstance(old, WallBatch) or len(rows) == self.num_envs:
            return WallBatch.stack([w.walls for w in self.worlds])
        return old.replace_rows(rows, [self.worlds[i].walls for i in rows])

    # -- step ---------------------------------------------------------------------------------
    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions)
        if a.dtype.kind not in "iuf":
            raise TypeError(f"actions must hold real numbers (not bool, complex or strings), "
                            f"got dtype {a.dtype}")
        a = a.astype(np.float64, copy=False)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
            raise ValueError(f"actions must be finite (no NaN or inf); env(s) {bad.tolist()} "
                             f"got action {a[bad[0]].tolist()}")
        if not a.flags.c_contiguous:
            a = np.ascontiguousarray(a)
        core = self.core
        next_step = self.autoreset_mode == AutoresetMode.NEXT_STEP
        skip = None
        if next_step:
            rows = np.flatnonzero(self._autoreset)
            if len(rows):  # these envs ended last step: this step starts their next episode
                self._reset_rows(rows)  # (their reward 0, not terminated, the reset's obs)
                skip = self._autoreset  # and does not advance them (their actions are ignored)
        core.step(a, self._slip_rng, self._sensor_rng, skip, gather=True)  # the info arrays
        obs = core.obs.copy()
        reward = core.reward.copy()
        term = core.done.copy()
        if skip is None:
            self.steps += 1
        else:
            self.steps[~skip] += 1
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = self.steps >= self.max_episode_steps  # as TimeLimit
        if next_step:
            info = self._info()
            self._autoreset = term | truncated
        else:  # SAME_STEP
            done = term | truncated
            rows = np.flatnonzero(done)
            info = self._info()
            if len(rows):
                final_obs = self._output_obs(obs)
                final_info = info
                self._reset_rows(rows)
                obs = obs.copy()  # final_obs keeps the last observations
                obs[rows] = core.obs[rows]
                info = self._info()  # a reset env reports its reset info, as SyncVectorEnv
                info["final_obs"] = final_obs
                info["_final_obs"] = done.copy()
                info["final_info"] = final_info
                info["_final_info"] = done.copy()
        if self.render_mode is not None:
            self._trail_true.append(core.pose[0].copy())
            self._trail_est.append(core.x[0].copy())
        return self._output_obs(obs), reward, term, truncated, info

    # -- outputs ------------------------------------------------------------------------------
    def _output_obs(self, obs: np.ndarray) -> Any:
        return obs if self.obs_mode == "vector" else obs_lib.to_dict(obs)

    def _info(self) -> dict[str, Any]:
        """The batched info of the core's current arrays (fresh arrays), with the masks."""
        n = self.num_envs
        out = self.core.outputs()
        terms = out["terms"]  # (len(TERMS), N): one contiguous row per term
        info: dict[str, Any] = {
            "true_pose": out["pose"],
            "pose_estimate": out["x"],
            "pose_cov": out["P"],
            "ir_true": out["ir_true"],
            "ir_measured": out["ir"],
            "waypoint_index": out["index"],
            "route": out["route"],
            "collision": out["collision"],
            "reward_terms": {k: terms[j] for j, k in enumerate(TERMS)},
            "is_success": (out["index"] >= self.core.count) & ~out["collision"],
            "clearance": out["clearance"],  # the engine's, per period
        }
        if any(self.localizer_config.drift_std):  # the EKF's odometry drift estimates
            info["odometry_drift"] = self.core.kappa[:, :DRIFT_STATES].copy()
            info["ir_latency_offset"] = self.core.kappa[:, LATENCY_STATE].copy()
        if self.randomize is not None:  # the episodes' true robots (filled at their resets)
            info["plant_params"] = {k: v.copy() for k, v in self._plant_info.items()}
        every = self._all if len(self._all) == n else np.ones(n, dtype=bool)
        info["_reward_terms"] = every.copy()  # first, as before (the loop below reassigns it)
        for k in TERMS:
            info["reward_terms"]["_" + k] = every.copy()
        keys = _INFO_KEYS if self.randomize is None else _INFO_KEYS + _RANDOMIZED_KEYS
        calibration = ("odometry_drift", "ir_latency_offset") if "odometry_drift" in info else ()
        for k in keys + calibration:
            info["_" + k] = every.copy()
        return info

    # -- rendering ----------------------------------------------------------------------------
    def render(self) -> tuple[np.ndarray, ...] | None:
        """A one-frame tuple (env 0) in ``rgb_array`` mode; the frame is (H, W, 3) uint8."""
        if self.render_mode is None:
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            self._renderer = Renderer("rgb_array", self.metadata["render_fps"], RENDER_SIZE)
        c = int(self.count[0])
        state = RenderState(
            true_pose=self.state.pose[0], est_pose=self.x[0], cov=self.P[0],
            ir_measured=self.core.ir[0], route=self.route[0, :c],
            waypoint_index=int(self.index[0]), collision=bool(self.core.collision[0]),
            true_trail=self._trail_true,
            est_trail=self._trail_est,
        )
        return (self._renderer.draw(self.worlds[0], state),)

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state


class RandomMazeVectorEnv(OmniNavVectorEnv):
    """The vector env of ``OmniEnv/RandomMaze-v0``: each env draws its own maze at every reset.

    Args:
        num_envs: N.
        rows, cols: inclusive maze size ranges in cells.
        maze_kwargs: further keyword arguments of ``omni_env.maze.generate_maze``.
        **kwargs: those of ``OmniNavVectorEnv`` (except ``world``).
    """

    def __init__(
        self,
        num_envs: int = 1,
        rows: int | tuple[int, int] = (3, 5),
        cols: int | tuple[int, int] = (3, 5),
        maze_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if "world" in kwargs:
            raise TypeError("RandomMazeVectorEnv draws its own worlds; do not pass world=")
        self.maze_spec = MazeSpec(rows, cols, tuple((maze_kwargs or {}).items()))
        super().__init__(num_envs, **kwargs)

    def _initial_world(self, world: Any) -> World | None:
        return None

    def _next_world(self, i: int, rng: np.random.Generator) -> World:
        return self.maze_spec.sample(rng, self.robot)


def _row(value: Any, i: int, n: int, width: int) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape == (width,):
        return a
    if a.shape == (n, width):
        return a[i]
    raise ValueError(f"expected shape ({width},) or ({n}, {width}), got {a.shape}")


def _route_row(value: Any, i: int, n: int) -> np.ndarray:
    if isinstance(value, (list, tuple)) and len(value) == n and np.ndim(value[0]) == 2:
        return np.asarray(value[i], dtype=np.float64).reshape(-1, 2)
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 3:
        return a[i]
    return a.reshape(-1, 2)
