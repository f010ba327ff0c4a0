"""A curriculum over maze size, driven by the success rate of the episodes.

The random-maze envs (``OmniEnv/RandomMaze-v0`` and its vector env, ``OmniEnv/NavGoal-v0``) draw
each episode's maze from ``env.unwrapped.maze_spec``, which may be replaced between episodes.
``MazeCurriculum`` decides the size from the success of the finished episodes; three hooks feed
it::

    env = MazeCurriculumWrapper(gym.make("OmniEnv/RandomMaze-v0"), MazeCurriculum())  # one env
    model.learn(..., callback=curriculum_callback(MazeCurriculum()))  # SB3, any VecEnv of ours
    curriculum.record(successes); curriculum.apply(env)  # by hand, e.g. a vector env's infos

A level is an inclusive range of cells per side (rows and columns alike). After ``window``
episodes at a level, the curriculum moves up a level when their success rate reached
``promote`` and down one when it fell to ``demote`` or below (``demote=None``: never down).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["MazeCurriculum", "MazeCurriculumWrapper", "curriculum_callback", "maze_env"]


@dataclasses.dataclass
class MazeCurriculum:
    """Maze size by success rate (see the module docstring).

    Attributes:
        levels: cell ranges (lo, hi) per side, easiest first.
        promote: success rate over the window that moves up a level [0, 1].
        demote: success rate at or below which it moves down a level (None: never).
        window: finished episodes judged per decision.
        level: the current level (index into ``levels``).
    """

    levels: tuple[tuple[int, int], ...] = ((2, 3), (3, 4), (4, 6), (6, 8))
    promote: float = 0.8
    demote: float | None = None
    window: int = 100
    level: int = 0
    history: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    _results: list[bool] = dataclasses.field(default_factory=list, repr=False)
    _episodes: int = dataclasses.field(default=0, repr=False)

    def __post_init__(self) -> None:
        from .maze import size_range

        self.levels = tuple(size_range(lv, "curriculum level") for lv in self.levels)
        if not self.levels:
            raise ValueError("a curriculum needs at least one level")
        if not 0.0 <= self.promote <= 1.0:
            raise ValueError(f"promote must be in [0, 1], got {self.promote}")
        if self.window < 1:
            raise ValueError(f"window must be >= 1, got {self.window}")
        if not 0 <= self.level < len(self.levels):
            raise ValueError(f"level must be in [0, {len(self.levels) - 1}], got {self.level}")

    @property
    def size(self) -> tuple[int, int]:
        """The current range of cells per side."""
        return self.levels[self.level]

    def record(self, successes: bool | Iterable[bool]) -> bool:
        """Count finished episodes (one flag or many); True when the level changed."""
        changed = False
        for ok in np.atleast_1d(np.asarray(successes, dtype=bool)).tolist():
            self._episodes += 1
            self._results.append(ok)
            if len(self._results) < self.window:
                continue
            rate = float(np.mean(self._results))
            self._results.clear()
            step = 0
            if rate >= self.promote and self.level < len(self.levels) - 1:
                step = 1
            elif self.demote is not None and rate <= self.demote and self.level > 0:
                step = -1
            if step:
                self.level += step
                changed = True
                self.history.append({"episodes": self._episodes, "success_rate": rate,
                                     "level": self.level, "size": self.size})
        return changed

    def apply(self, env: Any) -> None:
        """Set the current size on the random-maze env inside ``env`` (next reset on)."""
        target = maze_env(env)
        lo, hi = self.size
        target.maze_spec = dataclasses.replace(target.maze_spec, rows=(lo, hi), cols=(lo, hi))


def maze_env(env: Any) -> Any:
    """The random-maze env (the object that holds ``maze_spec``) inside gymnasium wrappers
    (``.env``) and SB3 vec-env wrappers and adapters (``.venv``). Attributes are read from each
    object's own ``__dict__``: SB3's wrappers forward lookups, and a ``maze_spec`` set on a
    wrapper would change nothing."""
    for _ in range(32):
        own = vars(env) if hasattr(env, "__dict__") else {}
        if "maze_spec" in own:
            return env
        inner = own.get("venv", own.get("env"))
        if inner is None:
            break
        env = inner
    raise TypeError(f"{type(env).__name__} holds no random-maze env (no maze_spec)")


class MazeCurriculumWrapper(gym.Wrapper):
    """A single random-maze env whose maze size follows ``curriculum`` (``info["is_success"]``
    of each finished episode; the new size applies from the next reset)."""

    def __init__(self, env: gym.Env, curriculum: MazeCurriculum) -> None:
        super().__init__(env)
        self.curriculum = curriculum
        curriculum.apply(env)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if (terminated or truncated) and self.curriculum.record(bool(info["is_success"])):
            self.curriculum.apply(self.env)
        return obs, reward, terminated, truncated, info


def curriculum_callback(curriculum: MazeCurriculum) -> Any:
    """A stable-baselines3 callback that feeds ``curriculum`` the ``is_success`` of every
    finished training episode and applies it to the training env (needs the ``rl`` extra)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class MazeCurriculumCallback(BaseCallback):
        def _on_training_start(self) -> None:
            curriculum.apply(self.training_env)

        def _on_step(self) -> bool:
            dones = self.locals["dones"]
            infos = self.locals["infos"]
            done = [bool(infos[i].get("is_success", False)) for i in np.flatnonzero(dones)]
            if done and curriculum.record(done):
                curriculum.apply(self.training_env)
                self.logger.record("curriculum/level", curriculum.level)
            return True

    return MazeCurriculumCallback()
