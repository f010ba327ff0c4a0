"""The agent interface: stable-baselines3's ``PolicyPredictor`` protocol plus ``reset()``.

Every agent maps observations of the env (the 17-float layout of ``docs/architecture.md``: EKF
pose, its standard deviations, the six IR distances, the next waypoint in the robot frame) to
actions in ``[-1, 1]^3``. ``predict`` takes one observation ``(17,)`` or a batch ``(n, 17)`` as a
vector env gives, and returns actions of shape ``(3,)`` or ``(n, 3)``; SB3's ``evaluate_policy``
and ``omni-nav evaluate`` accept any agent. Agents never see the env's ``info`` (ground truth).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from omni_env.model.action import check_action_mode
from omni_env.robot import RobotParams

__all__ = ["OBS_SIZE", "Agent", "ObsIndex", "as_batch", "check_agent_env", "env_action_mode",
           "env_robot"]

OBS_SIZE = 17


class ObsIndex:
    """Indices into the vector observation (docs/architecture.md)."""

    X, Y, COS, SIN = 0, 1, 2, 3  # EKF pose, world frame [m], heading as cos / sin
    STD = slice(4, 7)  # EKF std of x, y [m] and theta [rad]
    IR = slice(7, 13)  # six IR distances as measured [m]; invalid = d_max
    WAYPOINT = slice(13, 15)  # next waypoint relative to the EKF pose, robot frame [m]
    WP_DIST = 15  # distance to the next waypoint [m]
    PROGRESS = 16  # fraction of the route done [0, 1]


@runtime_checkable
class Agent(Protocol):
    """SB3's predictor protocol (``stable_baselines3.common.type_aliases.PolicyPredictor``)."""

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for one observation (17,) or a batch (n, 17); the next agent state."""
        ...

    def reset(self) -> None:
        """Forget any internal state (call at the start of a new run)."""
        ...


def as_batch(observation: np.ndarray) -> tuple[np.ndarray, bool]:
    """``(n, 17)`` float64 view of one observation or a batch, and whether it was a single one.

    Raises ValueError for a wrong trailing size or non-finite values.
    """
    obs = np.asarray(observation, dtype=np.float64)
    single = obs.ndim == 1
    obs = obs.reshape(1, -1) if single else obs
    if obs.ndim != 2 or obs.shape[1] != OBS_SIZE:
        raise ValueError(
            f"expected an observation of shape ({OBS_SIZE},) or (n, {OBS_SIZE}), "
            f"got {np.shape(observation)}"
        )
    if not np.all(np.isfinite(obs)):
        raise ValueError("observation contains NaN or inf")
    return obs, single


def _env_attr(env: Any, name: str) -> Any:
    """``name`` of an omni-nav env: a Gymnasium env or vector env (through its wrappers) or an
    SB3 VecEnv (``get_attr``, the same value in every env); None when it has none."""
    value = getattr(getattr(env, "unwrapped", env), name, None)
    if value is None and hasattr(env, "get_attr"):  # an SB3 VecEnv
        try:
            values = env.get_attr(name)
        except AttributeError:
            return None
        if any(v != values[0] for v in values[1:]):
            raise ValueError(f"the envs of {type(env).__name__} differ in {name}")
        value = values[0] if values else None
    return value


def env_action_mode(env: Any) -> str:
    """The action mode an env declares (``env.unwrapped.action_mode``), or ``env`` itself when it
    is a mode name. Raises ValueError for an env that declares none."""
    mode = env if isinstance(env, str) else _env_attr(env, "action_mode")
    if mode is None:
        raise ValueError(
            f"{type(env).__name__} declares no action_mode (expected an omni-nav env); "
            "pass action_mode='wheels' or 'body'"
        )
    return check_action_mode(mode)


def env_robot(env: Any) -> RobotParams | None:
    """The robot an env simulates or drives (``env.unwrapped.robot``); None when unknown."""
    robot = _env_attr(env, "robot")
    return robot if isinstance(robot, RobotParams) else None


def check_agent_env(agent: Any, env: Any) -> None:
    """Raise ValueError when ``agent`` emits actions of another mode than ``env`` declares (an
    agent without an ``action_mode`` attribute is not checked)."""
    mode = getattr(agent, "action_mode", None)
    if mode is not None and mode != env_action_mode(env):
        raise ValueError(
            f"{type(agent).__name__} emits {mode!r} actions but the env has action_mode="
            f"{env_action_mode(env)!r}: build the agent with .for_env(env) (or env=env)"
        )
