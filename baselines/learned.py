"""LearnedPolicy: a stable-baselines3 model (PPO by default) behind the agent interface.

A model's actions mean what they meant in the env it was trained on, so a ``LearnedPolicy`` knows
two action modes (``omni_env.model.action``): ``trained_mode``, the one its model was trained in
(kept beside the model: ``"action_mode"`` in the JSON next to the zip, ``<name>.json`` for
``<name>.zip``, which ``omni-nav train`` writes), and ``action_mode``, the one of the env it drives
(the env's, with ``env=``; else the registered ids' default ``"wheels"``). When they differ, each
action is converted exactly through the kinematics (a ``"body"`` model on a ``"wheels"`` env: eq.
13, then rim speed / max_speed, giving the same rim speeds to float32 rounding); the other way has
no exact conversion (a wheel action can ask for more than the body box holds), so the policy
refuses at construction with a one-line error.

Security: an SB3 ``.zip`` holds pickled Python objects, and loading it unpickles them, which can run
arbitrary code. Load only files you trust (the model shipped in ``baselines/models/`` or one you
trained yourself). ``LearnedPolicy.load`` takes only an explicit path: it never searches for,
guesses or downloads a model. stable-baselines3 is imported only when a model is loaded.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from omni_env.model.action import (
    DEFAULT_ACTION_MODE,
    check_action_mode,
    convert_action,
    converts_exactly,
)
from omni_env.robot import RobotParams, default_robot

from .agent import as_batch, env_action_mode, env_robot

__all__ = ["LearnedPolicy", "trained_action_mode"]

ALGORITHMS = ("PPO", "SAC", "TD3", "A2C")


def trained_action_mode(path: str | Path) -> str | None:
    """The action mode a model zip was trained in, from the JSON beside it (``"action_mode"``, or
    ``config.action_mode`` as ``omni-nav train`` writes it); None when there is no JSON.

    Raises ValueError for a JSON that is malformed or names no (or an unknown) mode.
    """
    meta = Path(path).with_suffix(".json")
    if not meta.is_file():
        return None
    try:
        data = json.loads(meta.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{meta}:{e.lineno}: not valid JSON ({e.msg})") from None
    config = data.get("config") if isinstance(data, dict) else None
    mode = data.get("action_mode") if isinstance(data, dict) else None
    if mode is None and isinstance(config, dict):
        mode = config.get("action_mode")
    if mode is None:
        raise ValueError(f"{meta}: no \"action_mode\" (the mode the model was trained in)")
    try:
        return check_action_mode(mode)
    except ValueError as e:
        raise ValueError(f"{meta}: {e}") from None


class LearnedPolicy:
    """Wraps an SB3 model; ``predict`` accepts one observation (17,) or a batch (n, 17).

    Build one with ``LearnedPolicy.load(path, env=env)`` or ``LearnedPolicy(model, ...)``.

    Args:
        model: an SB3 model (anything with SB3's ``predict``).
        trained_mode: the action mode the model was trained in; None takes it from the model's
            env (``model.get_env()``, set while it trains) and fails when it has none.
        action_mode: the action mode of the env it drives (default ``"wheels"``, the registered
            ids' default).
        robot: the robot whose kinematics convert between the modes (default
            ``default_robot()``); only used when the two modes differ.
        path: where the model came from (for messages).

    Raises:
        TypeError: ``model`` has no ``predict``.
        ValueError: the trained mode is unknown, or cannot be converted to ``action_mode``.
    """

    def __init__(
        self,
        model: Any,
        trained_mode: str | None = None,
        action_mode: str = DEFAULT_ACTION_MODE,
        robot: RobotParams | None = None,
        path: Path | None = None,
    ) -> None:
        if not hasattr(model, "predict"):
            raise TypeError(f"expected a stable-baselines3 model, got {type(model).__name__}")
        name = str(path) if path is not None else f"this {type(model).__name__} model"
        if trained_mode is None:
            get_env = getattr(model, "get_env", None)
            train_env = get_env() if callable(get_env) else None
            if train_env is None:
                raise ValueError(
                    f"the action mode {name} was trained in is unknown: pass trained_mode="
                )
            trained_mode = env_action_mode(train_env)
        self.trained_mode = check_action_mode(trained_mode)
        self.action_mode = check_action_mode(action_mode)
        if not converts_exactly(self.trained_mode, self.action_mode):
            raise ValueError(
                f"{name} was trained with action_mode={self.trained_mode!r} and cannot drive an "
                f"env with action_mode={self.action_mode!r} exactly (body actions reach only part "
                f"of the rim speed box): make the env with action_mode={self.trained_mode!r}"
            )
        self.robot = default_robot() if robot is None else robot
        self.model = model
        self.path = path

    @classmethod
    def load(
        cls,
        path: str | Path,
        env: Any = None,
        *,
        action_mode: str | None = None,
        robot: RobotParams | None = None,
        trained_mode: str | None = None,
        algorithm: str = "PPO",
        device: str = "cpu",
    ) -> LearnedPolicy:
        """Load an SB3 model zip from an explicit ``path``, to drive ``env``.

        Loading unpickles the file: load only files you trust.

        Args:
            path: the model zip; its trained action mode is read from the JSON beside it.
            env: the env it will drive (any omni-nav env, wrapped or vector, or an SB3 VecEnv):
                sets ``action_mode`` and ``robot`` from it. Without it: ``action_mode`` (default
                ``"wheels"``) and ``robot`` (default ``default_robot()``).
            trained_mode: the mode the model was trained in, for a zip without a JSON beside it
                (must agree with the JSON when both exist).
            algorithm: the SB3 class that saved it.

        Raises:
            FileNotFoundError: ``path`` is not an existing file.
            ValueError: unknown ``algorithm``; unknown, conflicting or unconvertible modes.
        """
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(
                f"no model file at {p} (LearnedPolicy.load needs an explicit path)"
            )
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
        recorded = trained_action_mode(p)
        if recorded is None and trained_mode is None:
            raise ValueError(
                f"{p}: the action mode it was trained in is unknown: write "
                f'{{"action_mode": "body"}} (or "wheels") to {p.with_suffix(".json")} '
                "(omni-nav train does) or pass trained_mode="
            )
        if recorded is not None and trained_mode is not None and recorded != trained_mode:
            raise ValueError(f"{p}: trained_mode={trained_mode!r} but its JSON says {recorded!r}")
        if env is not None:
            if action_mode is not None:
                raise ValueError("give env or action_mode, not both")
            action_mode, robot = env_action_mode(env), robot or env_robot(env)
        import stable_baselines3  # lazy: the rl extra is optional

        model = getattr(stable_baselines3, algorithm).load(p, device=device)
        return cls(model, recorded or trained_mode, action_mode or DEFAULT_ACTION_MODE, robot, p)

    def reset(self) -> None:
        """Nothing to forget: the policy is a feed-forward network."""

    @property
    def _obs_size(self) -> int:
        """The observation length the model was trained on (11 + its robot's IR sensors)."""
        return int(self.model.observation_space.shape[0])

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions (3,) or (n, 3) in [-1, 1], of ``action_mode``, for observations (17,) or
        (n, 17) (11 + the sensors of the robot it was trained on)."""
        obs, single = as_batch(observation, self._obs_size)
        action, state = self.model.predict(
            obs.astype(np.float32), state=state, episode_start=episode_start,
            deterministic=deterministic,
        )
        action = np.clip(np.asarray(action, dtype=np.float32).reshape(len(obs), -1), -1.0, 1.0)
        if self.action_mode != self.trained_mode:
            action = convert_action(action, self.trained_mode, self.action_mode,
                                    self.robot).astype(np.float32)
        return (action[0] if single else action), state
