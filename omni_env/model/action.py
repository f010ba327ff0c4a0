"""The action convention: what an action in ``[-1, 1]^3`` asks of the wheels.

Every env declares its ``action_mode`` (``env.unwrapped.action_mode``, also on the vector env) and
every agent emits actions of one mode; this module is the one definition both follow. It is the
numba-free reference: the fused engine's action stage is held equal to ``action_to_wheels``
(``tests/test_actions.py``).

Modes (``ACTION_MODES``; ``DEFAULT_ACTION_MODE`` is what the registered ids use):

- ``"wheels"``: the three rim speed references, ``V = a * max_speed`` [m/s].
- ``"body"``: the robot-frame body velocity
  ``(vx, vy, w) = a * (max_speed, max_speed, max_speed / L)`` [m/s, m/s, rad/s], turned into rim
  speeds by eq. 13 and scaled down together (``clip_wheels``, the direction of motion kept) when a
  wheel would exceed ``max_speed``.

Every body action maps to rim speeds inside the limit, so it has an exact ``"wheels"`` twin. The
converse fails: a ``"wheels"`` action can ask for a translation up to ``max_speed / cos 30 deg``
(for 120-degree wheel spacing), beyond the body box, so only some wheel actions have a ``"body"``
twin (``converts_exactly``).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from ..robot import RobotParams
from .kinematics import body_velocity_robot, clip_wheels, wheel_speeds_robot

__all__ = [
    "ACTION_MODES",
    "DEFAULT_ACTION_MODE",
    "action_scale",
    "action_space",
    "action_to_wheels",
    "check_action_mode",
    "convert_action",
    "converts_exactly",
    "wheels_to_action",
]

ACTION_MODES = ("wheels", "body")
DEFAULT_ACTION_MODE = "wheels"


def check_action_mode(mode: str) -> str:
    """``mode`` itself if it is one of ``ACTION_MODES``; else ValueError."""
    if mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {mode!r}")
    return mode


def action_space() -> spaces.Box:
    """The action space of every mode: ``Box(-1, 1, (3,), float32)`` (out-of-range actions are
    clipped by the env)."""
    return spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)


def action_scale(mode: str, robot: RobotParams) -> np.ndarray:
    """(3,) what ``a = 1`` means per component: ``(max_speed,) * 3`` [m/s] for ``"wheels"``,
    ``(max_speed, max_speed, max_speed / L)`` [m/s, m/s, rad/s] for ``"body"``."""
    w = robot.wheels
    if check_action_mode(mode) == "wheels":
        return np.full(3, float(w.max_speed))
    return np.array([w.max_speed, w.max_speed, w.max_speed / w.center_dist], dtype=np.float64)


def action_to_wheels(action: np.ndarray, mode: str, robot: RobotParams) -> np.ndarray:
    """Rim speed references (..., 3) [m/s] from actions (..., 3) in [-1, 1] (already clipped)."""
    w = robot.wheels
    scaled = np.asarray(action, dtype=np.float64) * action_scale(mode, robot)
    if mode == "wheels":
        return scaled
    # eq. 13 in the robot frame, then one factor for the three wheels
    return clip_wheels(wheel_speeds_robot(scaled, w.angles_array, w.center_dist), w.max_speed)


def wheels_to_action(wheels: np.ndarray, mode: str, robot: RobotParams) -> np.ndarray:
    """The inverse of ``action_to_wheels``: actions (..., 3) of ``mode`` for rim speeds (..., 3).

    For rim speeds within ``max_speed``, ``action_to_wheels(wheels_to_action(V, m), m) == V`` (to
    rounding) wherever the result lies in ``[-1, 1]^3``; outside it, the mode cannot express
    ``V`` (the result is returned unclipped so the caller can tell). ``"body"`` uses the inverse
    of eq. 13.
    """
    w = robot.wheels
    v = np.asarray(wheels, dtype=np.float64)
    if check_action_mode(mode) == "body":
        v = body_velocity_robot(v, w.angles_array, w.center_dist)  # eq. 13 inverse
    return v / action_scale(mode, robot)


def converts_exactly(from_mode: str, to_mode: str) -> bool:
    """Whether every action of ``from_mode`` has an action of ``to_mode`` with the same rim
    speeds: the same mode, or a body action as rim speeds (see the module docstring)."""
    check_action_mode(from_mode)
    check_action_mode(to_mode)
    return from_mode == to_mode or to_mode == "wheels"


def convert_action(action: np.ndarray, from_mode: str, to_mode: str,
                   robot: RobotParams) -> np.ndarray:
    """Actions (..., 3) of ``to_mode`` that drive the wheels as ``action`` does in ``from_mode``.

    ``action`` is clipped to [-1, 1] first, as the env does. Raises ValueError when
    ``converts_exactly(from_mode, to_mode)`` is false.
    """
    if not converts_exactly(from_mode, to_mode):
        raise ValueError(
            f"{from_mode!r} actions have no exact {to_mode!r} equivalent "
            "(only 'wheels' actions can express every rim speed command)"
        )
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    if from_mode == to_mode:
        return a
    return np.clip(wheels_to_action(action_to_wheels(a, from_mode, robot), to_mode, robot),
                   -1.0, 1.0)  # (the clip only removes rounding: the twin lies in the box)
