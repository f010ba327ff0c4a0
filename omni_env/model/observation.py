"""The observation: what an agent sees, built in one place from the belief (EKF) and the IR.

The layout is declared once, in ``FIELDS`` below, beside the ``Box`` it defines; the flat
vector (``obs_mode="vector"``) and the ``Dict`` (``obs_mode="dict"``) both derive from it.
Ground truth never enters the observation (it travels in ``info``).

======  =====================  ======================================================  =============
index   Dict key [slot]        meaning                                                 bounds
======  =====================  ======================================================  =============
0, 1    ``pose`` [0, 1]        EKF x, y [m], world frame                               +-1000
2, 3    ``pose`` [2, 3]        cos, sin of the EKF heading theta                       +-1
4, 5    ``pose_std`` [0, 1]    EKF standard deviation of x, y [m]                      [0, 1000]
6       ``pose_std`` [2]       EKF standard deviation of theta [rad]                   [0, 1000]
7-12    ``ir`` [0-5]           the six IR distances as measured [m]; invalid = d_max   [0, d_max]
13, 14  ``waypoint`` [0, 1]    next waypoint relative to the EKF pose, robot frame [m] +-2000
15      ``waypoint`` [2]       distance to the next waypoint [m]                       [0, 3000]
16      ``progress`` [0]       fraction of the route done (waypoints reached / total)  [0, 1]
======  =====================  ======================================================  =============

Values are clipped to the bounds, which a working filter never reaches (they are there so that the
observation stays inside its space even if an estimate diverges). When the route is done the "next"
waypoint is the last one. ``build_observation`` works on one robot or a batch (leading dimensions
broadcast); the fused engine's twin is ``omni_env.engine.observation.observation_row``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

__all__ = [
    "FIELDS",
    "OBS_DIM",
    "POSE_BOUND",
    "Field",
    "build_observation",
    "dict_space",
    "fields",
    "obs_dim",
    "observation_bounds",
    "to_dict",
    "vector_space",
]

POSE_BOUND = 1000.0  # [m] bound of the position entries; worlds are a few metres wide


@dataclass(frozen=True)
class Field:
    """One group of entries of the observation: a ``Dict`` key and a slice of the flat vector."""

    key: str
    start: int
    size: int
    meaning: str

    @property
    def slice(self) -> slice:
        return slice(self.start, self.start + self.size)


def fields(n_sensors: int = 6) -> tuple[Field, ...]:
    """The layout for a robot with ``n_sensors`` IR sensors (the table above is n = 6): the IR
    slots follow the pose entries, the waypoint and progress entries follow them."""
    n = int(n_sensors)
    return (
        Field("pose", 0, 4, "EKF x, y [m], cos theta, sin theta"),
        Field("pose_std", 4, 3, "EKF std of x, y [m] and theta [rad]"),
        Field("ir", 7, n, "IR distances as measured [m], invalid = d_max"),
        Field("waypoint", 7 + n, 3,
              "next waypoint in the robot frame (x, y) [m] and its distance [m]"),
        Field("progress", 10 + n, 1, "fraction of the route done"),
    )


def obs_dim(n_sensors: int = 6) -> int:
    """Length of the flat observation: 11 + the robot's IR sensor count."""
    return 11 + int(n_sensors)


# The layout of the default robot (six sensors), declared once in ``fields``.
FIELDS: tuple[Field, ...] = fields(6)
OBS_DIM = obs_dim(6)


def _per_sensor(d_max: np.ndarray | float) -> tuple[float, ...]:
    """Per-sensor maximum ranges: an (n,) array as it is, a scalar for the six default sensors."""
    d = np.asarray(d_max, dtype=np.float64)
    return tuple(np.broadcast_to(d, (6,)) if d.ndim == 0 else d.reshape(-1))


def observation_bounds(d_max: np.ndarray | float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) float32 arrays of shape (11 + n,); ``d_max`` is the (n,) per-sensor maximum
    range [m] (a scalar: six sensors)."""
    low, high = _bounds(_per_sensor(d_max))
    return low.copy(), high.copy()


@functools.lru_cache(maxsize=16)
def _bounds(d: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    n = len(d)
    dim, w = obs_dim(n), 7 + n
    low = np.empty(dim, dtype=np.float64)
    high = np.empty(dim, dtype=np.float64)
    low[0:2], high[0:2] = -POSE_BOUND, POSE_BOUND
    low[2:4], high[2:4] = -1.0, 1.0
    low[4:7], high[4:7] = 0.0, POSE_BOUND
    low[7:w], high[7:w] = 0.0, d
    low[w:w + 2], high[w:w + 2] = -2.0 * POSE_BOUND, 2.0 * POSE_BOUND
    low[w + 2], high[w + 2] = 0.0, 3.0 * POSE_BOUND
    low[w + 3], high[w + 3] = 0.0, 1.0
    return low.astype(np.float32), high.astype(np.float32)  # cached: callers get copies


def vector_space(d_max: np.ndarray | float = 1.0) -> spaces.Box:
    """The flat observation space: ``Box(low, high, (11 + n,), float32)``."""
    low, high = observation_bounds(d_max)
    return spaces.Box(low, high, dtype=np.float32)


def dict_space(d_max: np.ndarray | float = 1.0) -> spaces.Dict:
    """The same entries as a flat ``Dict`` of Boxes (for SB3's ``MultiInputPolicy``)."""
    low, high = observation_bounds(d_max)
    return spaces.Dict({f.key: spaces.Box(low[f.slice], high[f.slice], dtype=np.float32)
                        for f in fields(len(low) - 11)})


def to_dict(obs: np.ndarray) -> dict[str, np.ndarray]:
    """Split flat observation(s) (..., 11 + n) into the ``Dict`` layout (fresh arrays)."""
    obs = np.asarray(obs)
    return {f.key: obs[..., f.slice].copy() for f in fields(obs.shape[-1] - 11)}


def build_observation(
    pose: np.ndarray,
    cov: np.ndarray,
    ir_measured: np.ndarray,
    d_max: np.ndarray,
    waypoint: np.ndarray,
    route_fraction: np.ndarray | float,
) -> np.ndarray:
    """The flat observation (..., 11 + n) float32 (a fresh array).

    Args:
        pose: (..., 3) EKF pose (x, y, theta) [m, m, rad], world frame.
        cov: (..., 3, 3) EKF covariance.
        ir_measured: (..., n) measured IR distances [m]; NaN = invalid reading.
        d_max: (n,) per-sensor maximum range [m]; invalid readings are reported as d_max.
        waypoint: (..., 2) next waypoint, world frame [m].
        route_fraction: (...,) fraction of the route done, in [0, 1].
    """
    pose = np.asarray(pose, dtype=np.float64)
    cov = np.asarray(cov, dtype=np.float64)
    ir = np.asarray(ir_measured, dtype=np.float64)
    wp = np.asarray(waypoint, dtype=np.float64)
    lead = pose.shape[:-1]
    n = ir.shape[-1]
    w = 7 + n  # the waypoint entries follow the IR distances
    out = np.empty(lead + (obs_dim(n),), dtype=np.float64)
    x, y, th = pose[..., 0], pose[..., 1], pose[..., 2]
    c, s = np.cos(th), np.sin(th)
    out[..., 0] = x
    out[..., 1] = y
    out[..., 2] = c
    out[..., 3] = s
    var = np.diagonal(cov, axis1=-2, axis2=-1)
    out[..., 4:7] = np.sqrt(np.maximum(var, 0.0))
    d_max = np.broadcast_to(np.asarray(d_max, dtype=np.float64), (n,))
    out[..., 7:w] = np.where(np.isfinite(ir), np.minimum(ir, d_max), d_max)
    dx, dy = wp[..., 0] - x, wp[..., 1] - y
    out[..., w] = c * dx + s * dy  # world -> robot frame (x forward, y left)
    out[..., w + 1] = -s * dx + c * dy
    out[..., w + 2] = np.hypot(dx, dy)
    out[..., w + 3] = route_fraction
    low, high = _bounds(tuple(d_max.tolist()))
    np.clip(out, low, high, out=out)
    return out.astype(np.float32)
