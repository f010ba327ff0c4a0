"""``OmniNavVectorEnv``: N robots advanced together with arrays, a ``gymnasium.vector.VectorEnv``.

The same dynamics as ``OmniNavEnv``, with no Python loop over robots in the step: the batched
simulator core (``sim_plant.plant_step_batch``: motors, slip, kinematics, swept-circle collisions,
ray cast, ADC sensor model), the batched localizer (``localization.localize_step``: odometry, EKF
predict, expected readings, pair estimates, fusion, EKF update), and the task and observation
functions of ``omni_env.task`` / ``omni_env.observation``, all over leading dimension N. One copy of
every equation: this module only wires them together (the ray casts run in numba kernels).

Autoreset (``metadata["autoreset_mode"]``, chosen by the ``autoreset_mode`` argument):

- ``AutoresetMode.NEXT_STEP`` (default, as ``SyncVectorEnv``): the step after an episode ended
  resets that env; it returns the first observation of the new episode with reward 0 and
  ``terminated = truncated = False`` (the action for that env is ignored).
- ``AutoresetMode.SAME_STEP`` (used by the SB3 adapter): a finished env is reset in the step
  that ends it; the returned observation is the new episode's first, the last one is in
  ``info["final_obs"]`` (and its info in ``info["final_info"]``), masked by ``info["_final_obs"]``.

``info`` holds the single env's keys batched (``true_pose (N, 3)``, ``pose_estimate``, ``pose_cov
(N, 3, 3)``, ``ir_true (N, 6)``, ``ir_measured``, ``waypoint_index (N,)``, ``route (N, M, 2)``
padded with NaN beyond each route's length, ``collision (N,)``, ``reward_terms`` a dict of (N,)
arrays), each with its ``_key`` mask as ``SyncVectorEnv`` writes them.

Randomness: env i's reset-time draws (the random maze) come from its own generator, seeded
``seed + i`` exactly like the i-th env of a ``SyncVectorEnv``, so worlds and starts agree with
it; the per-step noise (sensor noise, slip) comes from two batch streams spawned from the vector
env's own seed, so with noise on the realizations differ from N single envs (with noise off the
two agree to rounding, see tests/test_vector_env.py).

Each env may have its own maze (``RandomMazeVectorEnv``): walls are then a ``raycast.WallBatch``
(one padded line array per env, with masks), rebuilt when envs reset.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import observation as obs_lib
from .env import (
    MazeSpec,
    _invalid_as_inf,
    action_to_wheels,
    resolve_robot,
    resolve_world,
    task_route,
)
from .localization import LocalizerModel, localize_step
from .raycast import WallBatch
from .render import RENDER_SIZE, Renderer, RenderState
from .robot import RobotParams, default_robot
from .sim_plant import PlantParams, PlantState, plant_step_batch, reset_rows, sense
from .task import (
    TERMS,
    TaskParams,
    advance_route,
    current_waypoint,
    reward_terms,
    route_fraction,
    terminated,
)
from .world import World

__all__ = ["OmniNavVectorEnv", "RandomMazeVectorEnv"]

_INFO_KEYS = ("true_pose", "pose_estimate", "pose_cov", "ir_true", "ir_measured",
              "waypoint_index", "route", "collision", "reward_terms")


class OmniNavVectorEnv(VectorEnv):
    """N copies of ``OmniNavEnv`` in one batched simulation (see the module docstring).

    Args:
        num_envs: N.
        world, robot, action_mode, obs_mode, terminate_on_collision, sensor_noise, slip, task:
            as ``OmniNavEnv``.
        render_mode: None or "rgb_array" (draws env 0).
        max_episode_steps: truncation after this many steps (``gym.make_vec`` passes the
            registration's); None = never.
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` or ``SAME_STEP``.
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
        action_mode: str = "wheels",
        obs_mode: str = "vector",
        terminate_on_collision: bool = True,
        render_mode: str | None = None,
        sensor_noise: bool = True,
        slip: bool = True,
        task: TaskParams | None = None,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if action_mode not in ("wheels", "body"):
            raise ValueError(f"action_mode must be 'wheels' or 'body', got {action_mode!r}")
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
        self.params = PlantParams.from_robot(self.robot)
        self.model = LocalizerModel.from_robot(self.robot)
        self._d_max = np.array([s.d_max for s in self.robot.sensors], dtype=np.float64)
        self._d_max_t = tuple(self._d_max.tolist())
        self._obs_low, self._obs_high = obs_lib.observation_bounds(self._d_max)

        self.single_action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.single_observation_space = (
            obs_lib.vector_space(self._d_max)
            if obs_mode == "vector"
            else obs_lib.dict_space(self._d_max)
        )
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        n, ns = self.num_envs, self.params.n_sensors
        self.worlds: list[World | None] = [self._shared_world] * n
        self.walls: Any = None if self._shared_world is None else self._shared_world.walls
        self.state = PlantState.zeros(n, ns)
        self.x = np.zeros((n, 3))
        self.P = np.tile(self.model.init_cov, (n, 1, 1))
        self.route = np.full((n, 1, 2), np.nan)
        self.count = np.ones(n, dtype=np.int64)
        self.index = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self._ir = np.full((n, ns), np.nan)
        self._ir_true = np.full((n, ns), np.inf)
        self._collision = np.zeros(n, dtype=bool)
        self._autoreset = np.zeros(n, dtype=bool)
        self._all = np.ones(n, dtype=bool)  # the info masks are copies of this
        self._env_rngs: list[np.random.Generator] = []
        self._sensor_rng: np.random.Generator | None = None
        self._slip_rng: np.random.Generator | None = None
        self._started = False
        self._renderer: Renderer | None = None
        self._trail_true: list[np.ndarray] = []
        self._trail_est: list[np.ndarray] = []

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
                else np.flatnonzero(np.asarray(mask, dtype=bool)))
        if not self._started and len(rows) != self.num_envs:
            raise ValueError("the first reset must reset every env")
        self._reset_rows(rows, options)
        self._started = True
        self._autoreset[rows] = False
        obs = self._observation()
        terms = {k: np.zeros(self.num_envs) for k in TERMS}
        return self._output_obs(obs), self._info(terms)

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
        changed = False
        for k, i in enumerate(rows):  # per-env draws at reset only, never in the step
            if self._shared_world is None:  # as OmniNavEnv.reset: (world, plant) child streams
                world = self._next_world(int(i), self._env_rngs[i].spawn(2)[0])
            else:
                world = self._shared_world
            changed |= world is not self.worlds[i]
            self.worlds[i] = world
            poses[k] = world.start if opt_pose is None else _row(opt_pose, i, n, 3)
            route = task_route(world) if opt_route is None else _route_row(opt_route, i, n)
            if len(route) == 0:
                raise ValueError("the route must have at least one waypoint")
            routes.append(route)
        if not np.all(np.isfinite(poses)):
            raise ValueError(f"reset poses must be finite, got {poses}")
        if changed and self._shared_world is None:
            self.walls = self._restack_walls(rows)
        self._set_routes(rows, routes)
        reset_rows(self.state, rows, poses, self.walls, self.params)  # casts these rows only
        # the first frame's readings; ir_delay holds the exact distances at the reset poses
        d, _sums, ir = sense(self.state.pose[rows], self.walls, self.params,
                             self._sensor_rng if self.sensor_noise else None,
                             true_dist=self.state.ir_delay[rows])
        self._ir_true[rows] = d
        self._ir[rows] = ir
        self._collision[rows] = False
        self.x[rows] = self.state.pose[rows]
        self.P[rows] = self.model.init_cov
        self.index[rows] = 0
        self.steps[rows] = 0
        if 0 in rows:
            self._trail_true = [self.state.pose[0].copy()]
            self._trail_est = [self.x[0].copy()]

    def _restack_walls(self, rows: np.ndarray) -> WallBatch:
        """The per-env WallBatch after envs ``rows`` got new mazes (only those rows rebuilt)."""
        old = self.walls
        if not isinstance(old, WallBatch) or len(rows) == self.num_envs:
            return WallBatch.stack([w.walls for w in self.worlds])
        return old.replace_rows(rows, [self.worlds[i].walls for i in rows])

    def _set_routes(self, rows: np.ndarray, routes: list[np.ndarray]) -> None:
        m = max(max(len(r) for r in routes), int(self.count.max()) if self._started else 1)
        if m > self.route.shape[1]:
            pad = np.full((self.num_envs, m - self.route.shape[1], 2), np.nan)
            self.route = np.concatenate([self.route, pad], axis=1)
        for i, r in zip(rows, routes):
            self.route[i] = np.nan
            self.route[i, : len(r)] = r
            self.count[i] = len(r)
        # shrink the padding when the longest route got shorter (keeps info["route"] tight)
        m_now = int(self.count.max())
        if m_now < self.route.shape[1]:
            self.route = self.route[:, :m_now].copy()

    # -- step ---------------------------------------------------------------------------------
    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
            raise ValueError(f"actions must be finite (no NaN or inf); env(s) {bad.tolist()} "
                             f"got action {a[bad[0]].tolist()}")
        if self.action_mode == "wheels":  # action_to_wheels' product, without its checks
            refs = np.clip(a, -1.0, 1.0) * self.robot.wheels.max_speed
        else:
            refs = action_to_wheels(np.clip(a, -1.0, 1.0), self.action_mode, self.robot)
        prev_xy = self.state.pose[:, :2].copy()
        out = plant_step_batch(
            self.state, refs, self.walls, self.params,
            slip_rng=self._slip_rng if self.slip else None,
            sensor_rng=self._sensor_rng if self.sensor_noise else None,
        )
        self.x, self.P, _fix = localize_step(self.x, self.P, out.encoders, out.ir, self.walls,
                                             self.model)
        self._ir, self._ir_true, self._collision = out.ir, out.ir_true, out.collision
        self.index, reached, progress = advance_route(
            prev_xy, self.state.pose[:, :2], self.route, self.count, self.index,
            self.task.waypoint_tolerance,
        )
        obs = self._observation()
        terms, reward = reward_terms(progress, reached, out.collision, self.task, out.ir_true)
        term = terminated(self.index, self.count, out.collision, self.task)
        self.steps += 1
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = self.steps >= self.max_episode_steps  # as TimeLimit
        info_terms = terms

        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            rows = np.flatnonzero(self._autoreset)
            if len(rows):
                self._reset_rows(rows)
                obs[rows] = self._observation(rows)
                reward[rows] = 0.0
                term[rows] = False
                truncated[rows] = False
                for k in TERMS:
                    info_terms[k][rows] = 0.0
            info = self._info(info_terms)
            self._autoreset = term | truncated
        else:  # SAME_STEP
            done = term | truncated
            rows = np.flatnonzero(done)
            info = self._info(info_terms)
            if len(rows):
                final_obs = self._output_obs(obs)
                final_info = info
                self._reset_rows(rows)
                obs = obs.copy()
                obs[rows] = self._observation(rows)
                reset_terms = {k: v.copy() for k, v in info_terms.items()}
                for v in reset_terms.values():
                    v[rows] = 0.0  # a reset env reports its reset info, as SyncVectorEnv
                info = self._info(reset_terms)
                info["final_obs"] = final_obs
                info["_final_obs"] = done.copy()
                info["final_info"] = final_info
                info["_final_info"] = done.copy()
        if self.render_mode is not None:
            self._trail_true.append(self.state.pose[0].copy())
            self._trail_est.append(self.x[0].copy())
        return self._output_obs(obs), reward, term, truncated, info

    # -- outputs ------------------------------------------------------------------------------
    def _observation(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Observations (k, 17) of envs ``rows`` (default all)."""
        if self.num_envs == 1:  # the single env's scalar twin (tested equal), as (1, 17)
            c, i = int(self.count[0]), int(self.index[0])
            cov = self.P[0].reshape(9).tolist()
            return obs_lib.build_observation_one(
                self.x[0].tolist(), (cov[0], cov[4], cov[8]), self._ir[0].tolist(),
                self._d_max_t, self.route[0, min(i, c - 1)].tolist(), i / c,
            )[None]
        count, index = self.count[rows], self.index[rows]
        target = current_waypoint(self.route[rows], count, index)
        return obs_lib.build_observation(
            self.x[rows], self.P[rows], self._ir[rows], self._d_max, target,
            route_fraction(count, index),
        )

    def _output_obs(self, obs: np.ndarray) -> Any:
        return obs if self.obs_mode == "vector" else obs_lib.to_dict(obs)

    def _info(self, terms: dict[str, np.ndarray]) -> dict[str, Any]:
        n = self.num_envs
        info: dict[str, Any] = {
            "true_pose": self.state.pose.copy(),
            "pose_estimate": self.x.copy(),
            "pose_cov": self.P.copy(),
            "ir_true": self._ir_true.copy(),
            "ir_measured": _invalid_as_inf(self._ir),
            "waypoint_index": self.index.copy(),
            "route": self.route.copy(),
            "collision": self._collision.copy(),
            "reward_terms": {k: np.array(v, dtype=np.float64) for k, v in terms.items()},
        }
        every = self._all if len(self._all) == n else np.ones(n, dtype=bool)
        info["_reward_terms"] = every.copy()  # first, as before (the loop below reassigns it)
        for k in TERMS:
            info["reward_terms"]["_" + k] = every.copy()
        for k in _INFO_KEYS:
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
            ir_measured=self._ir[0], route=self.route[0, :c], waypoint_index=int(self.index[0]),
            collision=bool(self._collision[0]), true_trail=self._trail_true,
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
        rows: tuple[int, int] = (3, 5),
        cols: tuple[int, int] = (3, 5),
        maze_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        if "world" in kwargs:
            raise TypeError("RandomMazeVectorEnv draws its own worlds; do not pass world=")
        self.maze_spec = MazeSpec(tuple(rows), tuple(cols),
                                  tuple(sorted((maze_kwargs or {}).items())))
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
