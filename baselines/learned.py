"""LearnedPolicy: a stable-baselines3 model (PPO by default) behind the agent interface.

Security: an SB3 ``.zip`` holds pickled Python objects, and loading it unpickles them, which can run
arbitrary code. Load only files you trust (the model shipped in ``baselines/models/`` or one you
trained yourself). ``LearnedPolicy.load`` takes only an explicit path: it never searches for,
guesses or downloads a model. stable-baselines3 is imported only when a model is loaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .agent import as_batch

__all__ = ["LearnedPolicy"]

ALGORITHMS = ("PPO", "SAC", "TD3", "A2C")


class LearnedPolicy:
    """Wraps an SB3 model; ``predict`` accepts one observation (17,) or a batch (n, 17).

    Build one with ``LearnedPolicy.load(path)`` or ``LearnedPolicy(model)``.
    """

    def __init__(self, model: Any, path: Path | None = None) -> None:
        if not hasattr(model, "predict"):
            raise TypeError(f"expected a stable-baselines3 model, got {type(model).__name__}")
        self.model = model
        self.path = path

    @classmethod
    def load(cls, path: str | Path, algorithm: str = "PPO", device: str = "cpu") -> LearnedPolicy:
        """Load an SB3 model zip from an explicit ``path``.

        Loading unpickles the file: load only files you trust.

        Raises:
            FileNotFoundError: ``path`` is not an existing file.
            ValueError: unknown ``algorithm``.
        """
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(
                f"no model file at {p} (LearnedPolicy.load needs an explicit path)"
            )
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
        import stable_baselines3  # lazy: the rl extra is optional

        model = getattr(stable_baselines3, algorithm).load(p, device=device)
        return cls(model, p)

    def reset(self) -> None:
        """Nothing to forget: the policy is a feed-forward network."""

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions (3,) or (n, 3) in [-1, 1] for observations (17,) or (n, 17)."""
        obs, single = as_batch(observation)
        action, state = self.model.predict(
            obs.astype(np.float32), state=state, episode_start=episode_start,
            deterministic=deterministic,
        )
        action = np.clip(np.asarray(action, dtype=np.float32).reshape(len(obs), -1), -1.0, 1.0)
        return (action[0] if single else action), state
