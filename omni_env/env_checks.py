"""Validation of what users hand to the envs: actions, reset poses and reset masks.

Each check raises ``ValueError`` (or ``TypeError`` for a wrong kind of value) with a one-line
message saying what was expected, so a mistake fails at the call that made it rather than as NaN
observations later.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .world import World

__all__ = ["check_action", "check_pose", "check_reset_mask"]

_NUMBER_KINDS = "iuf"  # signed, unsigned, float; not bool, complex, strings or objects


def check_action(action: Any, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """``action`` as a float64 array of ``shape``; refuses bool, complex, string and object
    values (also inside lists, where numpy would quietly convert them) and NaN / inf."""
    raw = np.asarray(action)
    if raw.dtype.kind not in _NUMBER_KINDS or (
        isinstance(action, (list, tuple)) and any(
            isinstance(v, (bool, np.bool_, str, bytes, complex, np.complexfloating))
            for v in np.asarray(action, dtype=object).reshape(-1))):
        raise TypeError(f"{name} must hold real numbers (not bool, complex or strings), got "
                        f"{action!r:.80}")
    a = raw.astype(np.float64, copy=False)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape} ({action!r:.80})")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite (no NaN or inf), got {action!r:.80}")
    return a


def check_pose(world: World, pose: Any, radius: float | None = None) -> np.ndarray:
    """A reset pose (x, y, theta) [m, m, rad] as float64 (3,): finite, inside the arena (the
    blocks' bounding box) and at least ``radius`` (default the robot's body radius) from every
    block."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"reset pose must be finite (x, y, theta), got {pose!r:.80}")
    if not world.blocks:
        return p
    r = world.robot.body_radius if radius is None else radius
    x0, y0, x1, y1 = world.bounds
    if not (x0 < p[0] < x1 and y0 < p[1] < y1):
        raise ValueError(f"reset pose ({p[0]:g}, {p[1]:g}) is outside the arena of world "
                         f"{world.name!r}: x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}]")
    clearance = float(world.clearance(p[:2]))
    if clearance < r - 1e-9:
        raise ValueError(f"reset pose ({p[0]:g}, {p[1]:g}) is {clearance:.3f} m from a wall of "
                         f"world {world.name!r}: expected at least the body radius {r:g} m")
    return p


def check_reset_mask(mask: Any, n: int) -> np.ndarray:
    """The rows (indices) a ``reset_mask`` of ``n`` envs selects; it must be (n,) bool."""
    m = np.asarray(mask)
    if m.dtype != bool:
        raise TypeError(f"reset_mask must be a bool array of shape ({n},), got dtype {m.dtype}")
    if m.shape != (n,):
        raise ValueError(f"reset_mask must have shape ({n},) for {n} envs, got {m.shape}")
    return np.flatnonzero(m)
