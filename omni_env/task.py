"""The navigation task: follow a route of waypoints; reward as named, weighted terms; termination.

Everything here is judged on the TRUE pose (ground truth travels beside the frame for reward and
metrics, DESIGN section 1); the agent only ever sees the EKF estimate in its observation. A plant
without ground truth (hardware without global vision) falls back to the estimate.

Reward = sum of the weighted terms of ``TaskParams`` (defaults below), each also reported in
``info["reward_terms"]`` already multiplied by its weight, so the terms add up to the reward:

| term      | raw value                                                 | weight      | default |
| --------- | --------------------------------------------------------- | ----------- | ------- |
| progress  | decrease of the true distance to the current waypoint [m] | w_progress  | 10 /m   |
| waypoint  | 1 when the current waypoint is reached this step          | w_waypoint  | 1       |
| collision | 1 when the robot touched a wall during the step           | w_collision | -10     |
| time      | 1 every step                                              | w_time      | -0.01   |
| near      | how far the nearest true IR distance is inside ``near_distance``, | w_near | 0 (off) |
|           | ``clip((near_distance - min ir_true) / near_distance, 0, 1)``  |             |         |

The ``near`` term (opt-in, ``TaskParams(w_near=-0.05)``) penalises sensor faces closer to a wall
than the GP2D120's minimum range (7 cm, where its curve folds back). The shipped PPO model was
trained without it; one run with ``w_near=-0.05`` did not keep the policy farther from the walls
(docs/results.md), so it stays off by default. A plant without ground truth (``ir_true`` NaN)
gets no ``near`` term.

A waypoint counts as reached when the true position is within ``waypoint_tolerance`` of it (one
waypoint per step at most). The episode terminates when the last waypoint is reached, or on a
collision when ``terminate_on_collision``; truncation by the step limit is the TimeLimit wrapper's
(or the vector env's) job. All functions are batched: leading dimensions of the arrays broadcast;
routes of a batch are padded to a common length with ``count`` giving each one's real length.
``task_row`` is the fused kernel's twin for one robot (numba; the same float operations in the
same order: tests/test_core.py checks it equal to the batched functions). A term whose weight is
0 is not computed; it is reported as 0.0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "TERMS",
    "TaskParams",
    "advance_route",
    "current_waypoint",
    "reward_terms",
    "route_fraction",
    "task_row",
    "terminated",
]

TERMS: tuple[str, ...] = ("progress", "waypoint", "collision", "time", "near")


@dataclass(frozen=True)
class TaskParams:
    """Weights of the reward terms and the waypoint tolerance."""

    waypoint_tolerance: float = 0.10  # [m] true position within this of a waypoint = reached
    w_progress: float = 10.0  # [1/m] per metre of progress toward the current waypoint
    w_waypoint: float = 1.0  # [-] per waypoint reached
    w_collision: float = -10.0  # [-] per step with a collision
    w_time: float = -0.01  # [-] per step
    w_near: float = 0.0  # [-] per step at full depth inside near_distance (off by default)
    near_distance: float = 0.07  # [m] true IR distance below which ``near`` grows (sensor d_min)
    terminate_on_collision: bool = True

    def __post_init__(self) -> None:
        if not self.waypoint_tolerance > 0:
            raise ValueError(f"waypoint_tolerance must be > 0, got {self.waypoint_tolerance}")
        if not self.near_distance > 0:
            raise ValueError(f"near_distance must be > 0, got {self.near_distance}")

    @property
    def weights(self) -> dict[str, float]:
        return {
            "progress": self.w_progress,
            "waypoint": self.w_waypoint,
            "collision": self.w_collision,
            "time": self.w_time,
            "near": self.w_near,
        }


def current_waypoint(route: np.ndarray, count: np.ndarray, index: np.ndarray) -> np.ndarray:
    """(..., 2) the waypoint being sought: ``route[index]``, or the last one once the route is done.

    Args:
        route: (..., M, 2) waypoints, padded beyond ``count`` [m].
        count: (...,) number of real waypoints (>= 1).
        index: (...,) index of the next waypoint to reach (== count when the route is done).
    """
    route = np.asarray(route, dtype=np.float64)
    i = np.minimum(np.asarray(index), np.asarray(count) - 1).astype(np.intp)
    if route.ndim == 2:  # one route
        return route[int(i)].copy()
    lead = route.shape[:-2]
    if len(lead) == 1:  # the vector env's (N, M, 2): the same gather without np.indices
        return route[np.arange(lead[0]), i if i.shape == lead else np.broadcast_to(i, lead)]
    return route[(*np.indices(lead, sparse=True), np.broadcast_to(i, lead))]


def route_fraction(count: np.ndarray, index: np.ndarray) -> np.ndarray:
    """(...,) fraction of the route done: waypoints reached / waypoints, in [0, 1]."""
    return np.asarray(index, dtype=np.float64) / np.asarray(count, dtype=np.float64)


def advance_route(
    prev_xy: np.ndarray,
    xy: np.ndarray,
    route: np.ndarray,
    count: np.ndarray,
    index: np.ndarray,
    tolerance: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Route progress over one step, judged on the true position.

    Args:
        prev_xy, xy: (..., 2) true position before and after the step [m].
        route, count, index: as in ``current_waypoint`` (index before the step).
        tolerance: a waypoint is reached within this distance [m].

    Returns:
        ``(new_index, reached, progress)``: the index after the step, whether the current
        waypoint was reached (bool), and the decrease of the distance to it [m] (0 once done).
    """
    prev_xy = np.asarray(prev_xy, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    index = np.asarray(index)
    count = np.asarray(count)
    target = current_waypoint(route, count, index)
    active = index < count
    d_prev = np.hypot(target[..., 0] - prev_xy[..., 0], target[..., 1] - prev_xy[..., 1])
    d_now = np.hypot(target[..., 0] - xy[..., 0], target[..., 1] - xy[..., 1])
    reached = active & (d_now <= tolerance)
    progress = np.where(active, d_prev - d_now, 0.0)
    return index + reached.astype(index.dtype), reached, progress


def near_wall(ir_true: np.ndarray | None, near_distance: float) -> np.ndarray | float:
    """(...,) depth of the nearest true IR distance inside ``near_distance``, in [0, 1].

    Args:
        ir_true: (..., n) exact distances along the beams [m]; inf = nothing hit, NaN = unknown
            (no ground truth: contributes nothing). None gives 0.
        near_distance: the distance below which the term grows [m].
    """
    if ir_true is None:
        return 0.0
    d = np.asarray(ir_true, dtype=np.float64)
    nearest = np.min(np.where(np.isnan(d), np.inf, d), axis=-1)
    return np.clip((near_distance - nearest) / near_distance, 0.0, 1.0)


def reward_terms(
    progress: np.ndarray,
    reached: np.ndarray,
    collision: np.ndarray,
    params: TaskParams,
    ir_true: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The weighted reward terms (name -> (...,) float64) and their sum, the reward.

    ``ir_true`` (..., n) are the exact beam distances [m] for the ``near`` term (None: no term).
    """
    progress = np.asarray(progress, dtype=np.float64)
    shape = np.shape(progress)
    w = params.weights
    terms: dict[str, np.ndarray] = {}
    for k in TERMS:  # a term of weight 0 is not computed: zeros
        if k == "progress":
            raw = progress
        elif k == "waypoint":
            raw = reached if w[k] == 0.0 else np.asarray(reached, dtype=np.float64)
        elif k == "collision":
            raw = collision if w[k] == 0.0 else np.asarray(collision, dtype=np.float64)
        elif k == "time":
            raw = progress if w[k] == 0.0 else np.ones(shape)
        else:
            raw = progress if w[k] == 0.0 else np.broadcast_to(
                near_wall(ir_true, params.near_distance), shape)
        terms[k] = np.zeros(np.shape(raw)) if w[k] == 0.0 else w[k] * raw
    reward = sum(terms[k] for k in TERMS)
    return terms, reward


def terminated(
    index: np.ndarray, count: np.ndarray, collision: np.ndarray, params: TaskParams
) -> np.ndarray:
    """(...,) bool: the route is done, or a collision when ``params.terminate_on_collision``."""
    done = np.asarray(index) >= np.asarray(count)
    if params.terminate_on_collision:
        done = done | np.asarray(collision, dtype=bool)
    return done


# --- the fused kernel's twin (omni_env.core): one robot, numba-compiled ------------------------


def task_row(r, prev_x, prev_y, pose, route, count, index, tolerance, collision, ir_true,
             weights, near_distance, terminate_on_collision, terms, reward, done):
    """Robot r of ``advance_route`` + ``reward_terms`` + ``terminated`` (the same float
    operations in the same order): advances ``index[r]`` and writes ``terms[r]`` (weighted, in
    ``TERMS`` order), ``reward[r]`` and ``done[r]``. ``prev_x``, ``prev_y``: the true position
    before the step [m]; ``pose`` (N, 3) after it; ``weights`` (5,) in ``TERMS`` order."""
    n = count[r]
    i = index[r]
    reached = False
    progress = 0.0
    if i < n:
        tx = route[r, i, 0]
        ty = route[r, i, 1]
        d_prev = np.hypot(tx - prev_x, ty - prev_y)
        d_now = np.hypot(tx - pose[r, 0], ty - pose[r, 1])
        reached = d_now <= tolerance
        progress = d_prev - d_now
        if reached:
            i += 1
            index[r] = i
    hit = collision[r]
    terms[r, 0] = weights[0] * progress if weights[0] != 0.0 else 0.0
    terms[r, 1] = weights[1] * (1.0 if reached else 0.0) if weights[1] != 0.0 else 0.0
    terms[r, 2] = weights[2] * (1.0 if hit else 0.0) if weights[2] != 0.0 else 0.0
    terms[r, 3] = weights[3] * 1.0 if weights[3] != 0.0 else 0.0
    near = 0.0
    if weights[4] != 0.0:  # near_wall: NaN (unknown) distances never compare, so are skipped
        nearest = np.inf
        for j in range(ir_true.shape[1]):
            nearest = min(nearest, ir_true[r, j])
        depth = (near_distance - nearest) / near_distance
        near = weights[4] * min(max(depth, 0.0), 1.0)
    terms[r, 4] = near
    reward[r] = (((terms[r, 0] + terms[r, 1]) + terms[r, 2]) + terms[r, 3]) + terms[r, 4]
    done[r] = i >= n or (terminate_on_collision and hit)


try:
    import numba as _numba

    task_row = _numba.njit(cache=True, inline="always")(task_row)  # inlined in the core
except ImportError:  # pragma: no cover - numba is a project dependency
    pass
