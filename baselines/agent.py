"""The agent interface: stable-baselines3's ``PolicyPredictor`` protocol plus ``reset()``.

Every agent maps observations of the env (the layout of ``docs/architecture.md``: EKF pose, its
standard deviations, the robot's n IR distances, the next waypoint in the robot frame; 11 + n
floats, 17 for the paper's six sensors) to actions in ``[-1, 1]^3``. ``predict`` takes one
observation ``(11 + n,)`` or a batch ``(k, 11 + n)`` as a vector env gives, and returns actions
of shape ``(3,)`` or ``(k, 3)``; SB3's ``evaluate_policy``
and ``omni-nav evaluate`` accept any agent. Agents never see the env's ``info`` (ground truth).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from omni_env.model.action import check_action_mode
from omni_env.robot import RobotParams

__all__ = ["OBS_SIZE", "Agent", "ObsIndex", "ObsLayout", "as_batch", "check_agent_env",
           "env_action_mode", "env_robot"]


@dataclass(frozen=True)
class ObsLayout:
    """Indices into the vector observation of a robot with ``n_sensors`` IR sensors
    (docs/architecture.md; ``ObsIndex`` is the paper robot's, six sensors)."""

    n_sensors: int = 6
    X, Y, COS, SIN = 0, 1, 2, 3  # EKF pose, world frame [m], heading as cos / sin
    STD = slice(4, 7)  # EKF std of x, y [m] and theta [rad]

    @property
    def IR(self) -> slice:
        """The IR distances as measured [m]; invalid = d_max."""
        return slice(7, 7 + self.n_sensors)

    @property
    def WAYPOINT(self) -> slice:
        """The next waypoint relative to the EKF pose, robot frame [m]."""
        return slice(7 + self.n_sensors, 9 + self.n_sensors)

    @property
    def WP_DIST(self) -> int:
        """Distance to the next waypoint [m]."""
        return 9 + self.n_sensors

    @property
    def PROGRESS(self) -> int:
        """Fraction of the route done [0, 1]."""
        return 10 + self.n_sensors

    @property
    def size(self) -> int:
        """Length of the observation."""
        return 11 + self.n_sensors


ObsIndex = ObsLayout(6)  # the paper robot's layout
OBS_SIZE = ObsIndex.size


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


def as_batch(observation: np.ndarray, size: int = OBS_SIZE) -> tuple[np.ndarray, bool]:
    """``(n, size)`` float64 view of one observation or a batch, and whether it was a single one
    (``size`` = 11 + the robot's IR sensors, 17 for the paper's robot).

    Raises ValueError for a wrong trailing size or non-finite values.
    """
    obs = np.asarray(observation, dtype=np.float64)
    single = obs.ndim == 1
    obs = obs.reshape(1, -1) if single else obs
    if obs.ndim != 2 or obs.shape[1] != size:
        raise ValueError(
            f"expected an observation of shape ({size},) or (n, {size}), "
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
