"""Adapter: the native vector env as a stable-baselines3 ``VecEnv``, so PPO trains on it directly.

SB3's VecEnv API autoresets in the same step (the observation returned for a finished env is the
first of its next episode; the last one is in ``info["terminal_observation"]``) and marks time-limit
ends with ``info["TimeLimit.truncated"]``. The adapter runs the vector env in
``AutoresetMode.SAME_STEP`` and translates. Episode statistics for SB3's logger: wrap in
``stable_baselines3.common.vec_env.VecMonitor``.

    >>> from stable_baselines3 import PPO
    >>> from stable_baselines3.common.vec_env import VecMonitor
    >>> from omni_env.sb3_vec import make_sb3_vec_env
    >>> venv = VecMonitor(make_sb3_vec_env("OmniEnv/PaperMaze-v0", num_envs=16, seed=0))
    >>> model = PPO("MlpPolicy", venv, n_steps=64).learn(1024)  # doctest: +SKIP

stable_baselines3 is imported when this module is imported (never by ``import omni_env``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

__all__ = ["SB3VecEnv", "make_sb3_vec_env"]


class SB3VecEnv(VecEnv):
    """Wrap an ``OmniNavVectorEnv`` created with ``autoreset_mode=AutoresetMode.SAME_STEP``."""

    def __init__(self, venv: Any) -> None:
        if venv.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
            raise ValueError(
                "SB3VecEnv needs a vector env with autoreset_mode=AutoresetMode.SAME_STEP, got "
                f"{venv.metadata.get('autoreset_mode')}"
            )
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self.render_mode = venv.render_mode
        self._actions: np.ndarray | None = None

    # -- VecEnv API ---------------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        seed = list(self._seeds) if any(s is not None for s in self._seeds) else None
        options = self._options[0] if self._options and self._options[0] else None
        obs, _ = self.venv.reset(seed=seed, options=options)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            final_obs = info["final_obs"]
            success = info["final_info"]["is_success"]
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = _index(final_obs, i)
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                infos[i]["is_success"] = bool(success[i])  # SB3's success-rate buffer
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        frame = self.venv.render()
        return list(frame) if frame is not None else [None] * self.num_envs

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **kwargs: Any
    ) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def _index(obs: Any, i: int) -> Any:
    if isinstance(obs, dict):
        return {k: np.array(v[i]) for k, v in obs.items()}
    return np.array(obs[i])


def make_sb3_vec_env(
    env_id: str, num_envs: int, seed: int | None = None, **kwargs: Any
) -> SB3VecEnv:
    """``gym.make_vec(env_id, num_envs, **kwargs)`` in SAME_STEP mode, wrapped for SB3."""
    import gymnasium as gym

    import omni_env  # noqa: F401  (registers the ids)

    venv = gym.make_vec(env_id, num_envs=num_envs, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
    wrapped = SB3VecEnv(venv)
    if seed is not None:
        wrapped.seed(seed)
    return wrapped
