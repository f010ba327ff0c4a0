"""``NavGoalEnv`` (``OmniEnv/NavGoal-v0``): goal-conditioned navigation in Gymnasium-Robotics'
``GoalEnv`` form, for hindsight experience replay (SB3's ``HerReplayBuffer``).

Every episode draws a new random maze with a random start cell and a different random goal
cell (``omni_env.maze.generate_maze(random_cells=True)``); the robot, its sensors and its EKF are
those of the wrapped ``RandomMazeEnv`` (``self.env``: nothing of the physics is duplicated here).
Unlike the route-following envs, the agent gets no planned waypoints: only where it believes it is
and where the goal is, so a relabelled goal (HER) is as valid as the drawn one.

Spaces:
    observation: ``Dict`` of float32 Boxes
        ``observation`` (13,): the belief part of the wrapped env's observation: EKF x, y [m],
            cos, sin theta, EKF stds of x, y [m] and theta [rad], the six measured IR distances
            [m] (invalid = d_max);
        ``achieved_goal`` (2,): the EKF position x, y [m] (world frame), what the robot knows it
            reached (a real robot has no ground truth to relabel goals with);
        ``desired_goal`` (2,): the goal cell's centre x, y [m] (world frame).
    action: the wrapped env's, ``Box(-1, 1, (3,))`` (``action_mode="body"`` by default).

Reward (``compute_reward``, vectorized over leading dimensions as HER needs): ``reward_type=
"sparse"``: -1 per step while the goal is farther than ``distance_threshold``, 0 within it (the
Fetch convention); ``"dense"``: minus the distance [m]. ``compute_terminated``: the goal is within
the threshold. ``compute_truncated``: always False (the registration's ``TimeLimit`` truncates).
Collisions do not end the episode (the robot stops at the wall and loses time).

Judged on the truth: like every env of the package, reward and termination use the TRUE position,
which travels in ``info["true_pose"]`` (HER hands the stored infos to ``compute_reward`` with the
relabelled goals); the observation, ``achieved_goal`` included, is the belief only. Judged on the
EKF position instead, a policy learns to crash into a wall near the goal: the wheels spin, the
odometry runs on, and the estimate "arrives" while the robot does not (measured: most of the
"successes" of a 30 k-step SAC + HER run were such crashes). Without ground truth (no info, or a
NaN true pose) the achieved goal is used.

``info``: the wrapped env's keys, plus ``is_success`` (the goal reached, as above) and
``goal_distance`` [m] (the true distance).

The maze size follows ``maze_spec`` (``rows``, ``cols`` ranges), which a curriculum may replace
(``omni_env.curriculum``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .env import RandomMazeEnv
from .model.observation import FIELDS

__all__ = ["NavGoalEnv"]

_BELIEF = ("pose", "pose_std", "ir")  # the observation fields that do not depend on the goal
_BELIEF_INDEX = np.concatenate([np.arange(f.start, f.start + f.size) for f in FIELDS
                                if f.key in _BELIEF])
_XY = np.arange(FIELDS[0].start, FIELDS[0].start + 2)  # EKF x, y inside the "pose" field
_NO_POSE = np.full(3, np.nan)  # an info without ground truth


class NavGoalEnv(gym.Env):
    """Reach a random goal cell in a random maze from the EKF belief (module docstring).

    Args:
        rows, cols: maze size in cells: an inclusive range drawn each episode, or one size.
        loops: fraction of inner walls removed (loops make more than one way to a goal).
        distance_threshold: goal reached within this distance [m].
        reward_type: "sparse" (-1 / 0) or "dense" (minus the distance).
        action_mode: "body" (robot-frame velocities) or "wheels" (rim speeds).
        render_mode: None, "human" or "rgb_array" (the wrapped env's drawing).
        **kwargs: further arguments of ``OmniNavEnv`` (``robot``, ``sensor_noise``, ``slip``,
            ``task``).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 25}

    def __init__(
        self,
        rows: int | tuple[int, int] = (2, 3),
        cols: int | tuple[int, int] = (2, 3),
        loops: float = 0.2,
        distance_threshold: float = 0.10,
        reward_type: str = "sparse",
        action_mode: str = "body",
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if reward_type not in ("sparse", "dense"):
            raise ValueError(f"reward_type must be 'sparse' or 'dense', got {reward_type!r}")
        if not distance_threshold > 0:
            raise ValueError(f"distance_threshold must be > 0, got {distance_threshold}")
        self.distance_threshold = float(distance_threshold)
        self.reward_type = reward_type
        self.render_mode = render_mode
        self.env = RandomMazeEnv(
            rows, cols, maze_kwargs={"loops": float(loops), "random_cells": True},
            action_mode=action_mode, obs_mode="vector", terminate_on_collision=False,
            render_mode=render_mode, **kwargs,
        )
        inner = self.env.observation_space
        goal_box = spaces.Box(inner.low[_XY], inner.high[_XY], dtype=np.float32)
        self.observation_space = spaces.Dict({
            "observation": spaces.Box(inner.low[_BELIEF_INDEX], inner.high[_BELIEF_INDEX],
                                      dtype=np.float32),
            "achieved_goal": goal_box,
            "desired_goal": goal_box,
        })
        self.action_space = self.env.action_space
        self.goal = np.zeros(2)

    @property
    def maze_spec(self):
        """The wrapped env's maze distribution (replace it to change the size)."""
        return self.env.maze_spec

    @property
    def world(self):
        """The current episode's maze."""
        return self.env.world

    # -- GoalEnv ------------------------------------------------------------------------------
    def _distance(self, achieved_goal: np.ndarray, desired_goal: np.ndarray,
                  info: Any) -> np.ndarray:
        """Distance [m] from the goal(s) of the position judged: the TRUE position carried in
        ``info`` (one dict, or a sequence of them for a batch, as HER passes them), else (no
        info, or no ground truth) the achieved goal."""
        achieved = np.asarray(achieved_goal, dtype=np.float64)
        if isinstance(info, dict):
            info = [info]
        if info is not None and len(info) and isinstance(info[0], dict):
            true = np.array([np.asarray(i.get("true_pose", _NO_POSE), dtype=np.float64)[:2]
                             for i in info])
            true = true.reshape(achieved.shape)
            achieved = np.where(np.isfinite(true), true, achieved)
        return np.linalg.norm(achieved - np.asarray(desired_goal, dtype=np.float64), axis=-1)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray,
                       info: Any = None) -> np.ndarray | float:
        """Reward of reaching ``achieved_goal`` (..., 2) when ``desired_goal`` (..., 2) was asked
        for [m]; judged on the true position in ``info`` when given (see ``_distance``). A float
        for one pair, else an array of the leading shape."""
        d = self._distance(achieved_goal, desired_goal, info)
        r = -d if self.reward_type == "dense" else -(d > self.distance_threshold).astype(
            np.float64)
        return float(r) if np.ndim(r) == 0 else r

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray,
                           info: Any = None) -> np.ndarray | bool:
        """Whether the goal is reached (judged and vectorized like ``compute_reward``)."""
        done = self._distance(achieved_goal, desired_goal, info) <= self.distance_threshold
        return bool(done) if np.ndim(done) == 0 else done

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray,
                          info: Any = None) -> np.ndarray | bool:
        """Never: the step limit of the registration truncates (vectorized like the others)."""
        shape = np.shape(np.asarray(achieved_goal))[:-1]
        return False if shape == () else np.zeros(shape, dtype=bool)

    # -- Gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """A new maze, start and goal. ``options``: ``pose`` (x, y, theta) start pose and
        ``goal`` (x, y) [m] replace the drawn ones (the maze is still drawn)."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"pose", "goal"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: pose, goal")
        inner: dict[str, Any] = {}
        if "pose" in options:
            inner["pose"] = options["pose"]
        if "goal" in options:
            inner["route"] = np.asarray(options["goal"], dtype=np.float64).reshape(1, 2)
        # the wrapped env draws the maze from a child of this env's stream
        obs, info = self.env.reset(seed=int(self.np_random.integers(2**63 - 1)), options=inner)
        self.goal = (np.asarray(options["goal"], dtype=np.float64).reshape(2) if "goal" in options
                     else np.asarray(self.env.world.goal, dtype=np.float64).copy())
        return self._obs(obs), self._info(info)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        obs, _, _, _, info = self.env.step(action)
        o = self._obs(obs)
        info = self._info(info)
        reward = self.compute_reward(o["achieved_goal"], o["desired_goal"], info)
        terminated = self.compute_terminated(o["achieved_goal"], o["desired_goal"], info)
        truncated = self.compute_truncated(o["achieved_goal"], o["desired_goal"], info)
        return o, float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray | None:
        return self.env.render()

    def close(self) -> None:
        self.env.close()

    # -- outputs ------------------------------------------------------------------------------
    def _obs(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {"observation": obs[_BELIEF_INDEX].astype(np.float32),
                "achieved_goal": obs[_XY].astype(np.float32),
                "desired_goal": self.goal.astype(np.float32)}

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        d = float(self._distance(self.goal, self.goal, info))
        info["goal_distance"] = d
        info["is_success"] = d <= self.distance_threshold
        return info
