"""The task's row function: route progress, reward terms and termination of one robot.

numba twin of ``omni_env.model.task`` (``advance_route``, ``reward_terms``, ``terminated``),
inlined into the fused core; the same float operations in the same order.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["task_row"]


def _task_row_impl(r, prev_x, prev_y, pose, route, count, index, tolerance, collision, ir_true,
                   clearance, weights, near_distance, clear_margin, terminate_on_collision,
                   terms, reward, done, x, loc_scale):
    """Robot r of ``advance_route`` + ``reward_terms`` + ``terminated`` (the same float
    operations in the same order): advances ``index[r]`` and writes ``terms[r]`` (weighted, in
    ``TERMS`` order), ``reward[r]`` and ``done[r]``. ``prev_x``, ``prev_y``: the true position
    before the step [m]; ``pose`` (N, 3) after it; ``clearance`` (N,) the body's clearance
    after it [m]; ``weights`` (7,) in ``TERMS`` order; ``x`` (N, 3) the EKF's estimate after
    the step (its position [m] against ``pose`` for the ``loc`` term, which reaches its cap of 1
    at an error of ``loc_scale`` [m])."""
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
    clear = 0.0
    if weights[5] != 0.0:  # clearance_penalty: NaN (unknown) gives no term
        u = 1.0 - clearance[r] / clear_margin
        if not np.isnan(u):
            u = min(max(u, 0.0), 1.0)
            clear = weights[5] * (u * u)
    terms[r, 5] = clear
    loc = 0.0
    if weights[6] != 0.0:  # localization_penalty: NaN (no ground truth) gives no term
        u = np.hypot(x[r, 0] - pose[r, 0], x[r, 1] - pose[r, 1]) / loc_scale
        if not np.isnan(u):
            loc = weights[6] * min(u, 1.0)
    terms[r, 6] = loc
    reward[r] = (((((terms[r, 0] + terms[r, 1]) + terms[r, 2]) + terms[r, 3]) + terms[r, 4])
                 + terms[r, 5]) + terms[r, 6]
    done[r] = i >= n or (terminate_on_collision and hit)


task_row = numba.njit(cache=True, inline="always")(_task_row_impl)
