"""Agents for the omni-nav envs, all behind SB3's predictor protocol (``baselines.agent.Agent``).

- ``WaypointNavigator``: the classical holonomic waypoint follower (``baselines.waypoint``).
- ``LearnedPolicy``: a stable-baselines3 PPO model loaded from an explicit path
  (``baselines.learned``; loading unpickles: load only files you trust).
"""

from .agent import Agent, ObsIndex, as_batch
from .waypoint import NavigatorParams, WaypointNavigator

__all__ = ["Agent", "LearnedPolicy", "NavigatorParams", "ObsIndex", "WaypointNavigator", "as_batch"]


def __getattr__(name: str):  # LearnedPolicy imports stable-baselines3 lazily
    if name == "LearnedPolicy":
        from .learned import LearnedPolicy

        return LearnedPolicy
    raise AttributeError(name)
