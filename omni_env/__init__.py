"""omni-nav: Gymnasium environments for a three-wheel omnidirectional robot with Sharp IR sensors.

``import omni_env`` registers, in the ``OmniEnv`` namespace:

- ``OmniEnv/PaperMaze-v0``: the paper's maze (``worlds/paper_maze.xml``) and its route.
- ``OmniEnv/RandomMaze-v0``: a new seeded maze every reset (``rows=``, ``cols=`` size ranges).
- ``OmniEnv/Nav-v0``: any world file, ``world=PATH`` (XML scene or maze text) or the name of a
  shipped world (``world="corridor.xml"``, see ``omni_env.resources``).
- ``OmniEnv/NavGoal-v0``: goal-conditioned (Gymnasium-Robotics' GoalEnv form, for HER): a random
  maze, start and goal cell every episode (``omni_env.goal_env``).
- ``OmniEnv/Hardware-v0``: the same env on a real robot through the serial gate (``port=``).

The simulated ids have a ``vector_entry_point`` (``omni_env.vector_env:OmniNavVectorEnv``), so
``gym.make_vec(id, num_envs=N)`` gives the native batched env. Importing the package stays light:
only gymnasium's registry is touched; no torch, no pygame, no simulator code until an env is made.
"""

from __future__ import annotations

from typing import Any

from gymnasium.envs.registration import register, registry

from .resources import WORLDS_DIR

__all__ = ["ENV_IDS", "WORLDS_DIR", "OmniNavEnv", "OmniNavVectorEnv", "RandomMazeEnv"]

# id -> (entry point, kwargs, max_episode_steps at 25 Hz)
_SIM_IDS: dict[str, tuple[str, dict[str, Any], int]] = {
    "OmniEnv/PaperMaze-v0": (
        "omni_env.env:OmniNavEnv",
        {"world": "paper_maze.xml"},  # a shipped world (omni_env.resources)
        1500,  # 60 s
    ),
    "OmniEnv/RandomMaze-v0": ("omni_env.env:RandomMazeEnv", {}, 1500),
    "OmniEnv/Nav-v0": ("omni_env.env:OmniNavEnv", {}, 3000),  # 120 s
}
ENV_IDS: tuple[str, ...] = tuple(_SIM_IDS)  # the simulated ids (Hardware-v0 needs a robot)

_VECTOR_ENTRY = {
    "omni_env.env:OmniNavEnv": "omni_env.vector_env:OmniNavVectorEnv",
    "omni_env.env:RandomMazeEnv": "omni_env.vector_env:RandomMazeVectorEnv",
}


def _register() -> None:
    for env_id, (entry, kwargs, steps) in _SIM_IDS.items():
        if env_id not in registry:
            register(
                id=env_id,
                entry_point=entry,
                vector_entry_point=_VECTOR_ENTRY[entry],
                max_episode_steps=steps,
                kwargs=kwargs,
            )
    if "OmniEnv/NavGoal-v0" not in registry:  # a GoalEnv: no vector entry point
        register(
            id="OmniEnv/NavGoal-v0",
            entry_point="omni_env.goal_env:NavGoalEnv",
            max_episode_steps=400,  # 16 s
        )
    if "OmniEnv/Hardware-v0" not in registry:
        register(
            id="OmniEnv/Hardware-v0",
            entry_point="omni_env.hardware_env:HardwareEnv",
            max_episode_steps=3000,
        )


_register()


def __getattr__(name: str) -> Any:  # lazy: keep `import omni_env` light
    if name in ("OmniNavEnv", "RandomMazeEnv"):
        from . import env

        return getattr(env, name)
    if name == "OmniNavVectorEnv":
        from . import vector_env

        return vector_env.OmniNavVectorEnv
    raise AttributeError(f"module 'omni_env' has no attribute {name!r}")
