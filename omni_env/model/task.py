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
| clear     | ``clip(1 - clearance / clear_margin, 0, 1) ** 2``, ``clearance`` the true | w_clear | 0 (off) |
|           | distance from the body's edge to the nearest wall [m]          |             |         |
| loc       | ``min(err / loc_scale, 1)``, ``err`` the distance between the EKF's | w_loc   | 0 (off) |
|           | position estimate and the true position after the step [m]      |             |         |

The ``clear`` term (opt-in, e.g. ``TaskParams(w_clear=-0.1)``) penalises the body itself coming
closer to a wall than ``clear_margin`` (4 cm by default, twice the issue's 2 cm target): 0 at the
margin and beyond, growing quadratically (smooth at the margin: no kink for the policy gradient
to chase) to 1 at contact, and bounded there (an overlap within the contact skin counts as 1).
Unlike ``near`` it sees every wall, not only those on a beam, and it is judged on the body, not
on the sensor faces. ``clearance`` is the engine's per-period value (``info["clearance"]``),
whose numpy reference is ``circle_clearance(centre) - body_radius``; NaN (no ground truth) gives
no term, inf (no walls) gives 0.

The ``loc`` term (opt-in, e.g. ``TaskParams(w_loc=-0.05)``) is a privileged training signal on
the localizer's true error: ``err = |x_est[:2] - x_true[:2]|`` [m] after the step, linear up to
``loc_scale`` (2 cm by default, four times the 5 mm position RMSE target) and capped at 1
beyond it, so one lost episode cannot dominate the return. Why: under domain randomization
(the "realistic" preset) the shipped PPO drives at about 1 m/s with an oblique heading, and the
EKF's position RMSE along its episodes is 6.3 mm against the 5 mm target, where the slower
waypoint navigator gets 5.2 mm; this term lets the policy learn to drive so that the EKF stays
accurate. The simulator knows the true pose, so the term is legitimate in training (a
privileged reward: the agent still observes only the estimate); a plant without ground truth
(true position NaN) gets no term.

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
The fused engine's twin for one robot is ``omni_env.engine.task.task_row``. A term whose weight
is 0 is not computed; it is reported as 0.0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "TERMS",
    "TaskParams",
    "advance_route",
    "clearance_penalty",
    "current_waypoint",
    "localization_penalty",
    "reward_terms",
    "route_fraction",
    "terminated",
]

TERMS: tuple[str, ...] = ("progress", "waypoint", "collision", "time", "near", "clear", "loc")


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
    w_clear: float = 0.0  # [-] per step at contact, the ``clear`` term's weight (off by default)
    clear_margin: float = 0.04  # [m] body clearance below which ``clear`` grows
    w_loc: float = 0.0  # [-] per step at an EKF position error >= loc_scale (off by default)
    loc_scale: float = 0.02  # [m] EKF position error at which ``loc`` reaches its cap of 1
    terminate_on_collision: bool = True

    def __post_init__(self) -> None:
        if not self.waypoint_tolerance > 0:
            raise ValueError(f"waypoint_tolerance must be > 0, got {self.waypoint_tolerance}")
        if not self.near_distance > 0:
            raise ValueError(f"near_distance must be > 0, got {self.near_distance}")
        if not self.clear_margin > 0:
            raise ValueError(f"clear_margin must be > 0, got {self.clear_margin}")
        if not self.loc_scale > 0:
            raise ValueError(f"loc_scale must be > 0, got {self.loc_scale}")

    @property
    def weights(self) -> dict[str, float]:
        return {
            "progress": self.w_progress,
            "waypoint": self.w_waypoint,
            "collision": self.w_collision,
            "time": self.w_time,
            "near": self.w_near,
            "clear": self.w_clear,
            "loc": self.w_loc,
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
    nearest = np.min(np.where(np.isnan(d), np.inf, d), axis=-1, initial=np.inf)
    return np.clip((near_distance - nearest) / near_distance, 0.0, 1.0)


def clearance_penalty(clearance: np.ndarray | None, margin: float) -> np.ndarray | float:
    """(...,) the ``clear`` term's raw value in [0, 1]: ``clip(1 - clearance / margin, 0, 1)^2``.

    Args:
        clearance: (...,) distance from the body's edge to the nearest wall [m] (negative:
            overlap, counts as contact; inf: no walls, 0; NaN: unknown, 0). None gives 0.
        margin: the clearance below which the penalty grows [m].
    """
    if clearance is None:
        return 0.0
    c = np.asarray(clearance, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        u = np.clip(1.0 - c / margin, 0.0, 1.0)
    return np.where(np.isnan(u), 0.0, u * u)


def localization_penalty(estimate_xy: np.ndarray | None, true_xy: np.ndarray | None,
                         scale: float) -> np.ndarray | float:
    """(...,) the ``loc`` term's raw value in [0, 1]: ``min(|estimate - true| / scale, 1)``.

    Args:
        estimate_xy: (..., >=2) the EKF's estimate after the step, its first two entries the
            position [m] (a (..., 3) pose will do). None gives 0.
        true_xy: (..., >=2) the true position (or pose) after the step [m]; NaN: unknown (no
            ground truth), 0. None gives 0.
        scale: the position error at which the term reaches its cap of 1 [m].
    """
    if estimate_xy is None or true_xy is None:
        return 0.0
    e = np.asarray(estimate_xy, dtype=np.float64)
    t = np.asarray(true_xy, dtype=np.float64)
    err = np.hypot(e[..., 0] - t[..., 0], e[..., 1] - t[..., 1])
    u = np.minimum(err / scale, 1.0)
    return np.where(np.isnan(u), 0.0, u)


def reward_terms(
    progress: np.ndarray,
    reached: np.ndarray,
    collision: np.ndarray,
    params: TaskParams,
    ir_true: np.ndarray | None = None,
    clearance: np.ndarray | None = None,
    estimate_xy: np.ndarray | None = None,
    true_xy: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The weighted reward terms (name -> (...,) float64) and their sum, the reward.

    ``ir_true`` (..., n) are the exact beam distances [m] for the ``near`` term, ``clearance``
    (...,) the body's clearance [m] for the ``clear`` term, ``estimate_xy`` and ``true_xy``
    (..., >=2) the EKF's and the true position after the step [m] for the ``loc`` term (None:
    no term).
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
        elif k == "near":
            raw = progress if w[k] == 0.0 else np.broadcast_to(
                near_wall(ir_true, params.near_distance), shape)
        elif k == "clear":
            raw = progress if w[k] == 0.0 else np.broadcast_to(
                clearance_penalty(clearance, params.clear_margin), shape)
        else:
            raw = progress if w[k] == 0.0 else np.broadcast_to(
                localization_penalty(estimate_xy, true_xy, params.loc_scale), shape)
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
