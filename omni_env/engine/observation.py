"""The observation's row function: one robot's observation vector (numba).

Twin of ``omni_env.model.observation.build_observation`` (the same float operations), inlined
into the fused core.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["observation_row"]


def _clip(e, lo, hi):
    """np.clip of one float (NaN stays NaN)."""
    return lo if e < lo else (min(e, hi))


def _observation_row_impl(r, x, P, ir, d_max, route, count, index, low, high, out):
    """Robot r of ``build_observation`` (the same float operations) into ``out[r]`` (float32):
    EKF pose ``x`` (N, 3) and covariance ``P`` (N, 3, 3), measured ``ir`` (N, n) [m] (NaN
    invalid), per-sensor ``d_max`` (n,), the padded ``route`` (N, M, 2) with ``count`` /
    ``index`` (N,), and the float64 bounds ``low`` / ``high`` (11 + n,) (NaN stays NaN)."""
    px = x[r, 0]
    py = x[r, 1]
    c = np.cos(x[r, 2])
    s = np.sin(x[r, 2])
    n = count[r]
    k = min(index[r], n - 1)
    dx = route[r, k, 0] - px
    dy = route[r, k, 1] - py
    out[r, 0] = _clip(px, low[0], high[0])
    out[r, 1] = _clip(py, low[1], high[1])
    out[r, 2] = _clip(c, low[2], high[2])
    out[r, 3] = _clip(s, low[3], high[3])
    for j in range(3):
        var = P[r, j, j]
        std = np.sqrt(var if not var < 0.0 else 0.0)  # np.maximum(var, 0): NaN stays NaN
        out[r, 4 + j] = _clip(std, low[4 + j], high[4 + j])
    ns = ir.shape[1]
    for j in range(ns):
        d = ir[r, j]
        e = min(d, d_max[j]) if np.isfinite(d) else d_max[j]
        out[r, 7 + j] = _clip(e, low[7 + j], high[7 + j])
    w = 7 + ns  # the waypoint entries follow the IR distances
    out[r, w] = _clip(c * dx + s * dy, low[w], high[w])  # world -> robot frame
    out[r, w + 1] = _clip(-s * dx + c * dy, low[w + 1], high[w + 1])
    out[r, w + 2] = _clip(np.hypot(dx, dy), low[w + 2], high[w + 2])
    out[r, w + 3] = _clip(index[r] / n, low[w + 3], high[w + 3])


_clip = numba.njit(cache=True)(_clip)
observation_row = numba.njit(cache=True, inline="always")(_observation_row_impl)
