"""The reality-gap effects of a plant, as pure numpy functions (issue 16).

Each function is the reference of one effect that a true plant (``randomization.TrueRobot``)
adds to the nominal model; the simulator applies them, the localizer never sees their true values.
Units: m, rad, s, V; robot frame x forward, y left; world frame x right, y up.

- Held ADC output: the GP2D120 refreshes its output once per measurement (38.3 +- 9.6 ms,
  datasheet), so the ten samples of a period read one output, and their noise is correlated.
- Beam cone: a triangulation sensor reports the centroid of the returned spot on its position
  detector. The spot position is proportional to 1/d and the returned power to 1/d^2, so a beam
  that meets several surfaces reads the power-weighted harmonic mix of their distances.
- Dropouts and outliers: a reading with no return, or a spurious one anywhere in range.
- Wheel errors: per-wheel true radius, contact distance and axis angle in eq. 13.
- Motor stall: on contact the wheels roll only as far as the body moved.
- Latency: the IR output is the distance at an earlier pose; the localizer predicts the pose
  back to the sample time from its odometry.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "adc_sample_noise",
    "cone_rays",
    "dropouts_and_outliers",
    "latency_shift",
    "mix_cone",
    "pose_at",
    "stalled_rim_travel",
    "true_wheel_matrix",
]


def adc_sample_noise(z_indep: np.ndarray, z_common: np.ndarray, var_v: np.ndarray,
                     hold: float) -> np.ndarray:
    """Voltage noise of each ADC sample [V], shape (..., S), for S samples per period.

    Args:
        z_indep: (..., S) standard normals, one per sample.
        z_common: (...) standard normals, one per reading (the held output's own noise).
        var_v: (...) the variance of the *period's mean voltage* [V^2] (the paper's Var(v),
            measured on the sums of eq. 1), which this noise keeps for any ``hold``.
        hold: in [0, 1], the correlation of two samples of one period (0 = independent, today's
            model; 1 = one held output read S times).

    The per-sample variance s^2 solves Var(mean) = s^2 (hold + (1 - hold) / S) = var_v, and
    sample j gets s (sqrt(hold) z_common + sqrt(1 - hold) z_j).
    """
    if not 0.0 <= hold <= 1.0:
        raise ValueError(f"hold must be in [0, 1], got {hold!r}")
    n = z_indep.shape[-1]
    s = np.sqrt(np.asarray(var_v, dtype=np.float64) / (hold + (1.0 - hold) / n))
    return s[..., None] * (np.sqrt(hold) * np.asarray(z_common)[..., None]
                           + np.sqrt(1.0 - hold) * z_indep)


def cone_rays(half_angle: float, n_rays: int) -> tuple[np.ndarray, np.ndarray]:
    """Directions (n,) [rad, relative to the beam axis] and weights (n,) summing to 1 of a cone
    of ``half_angle`` sampled by ``n_rays`` evenly spaced rays (one ray: the axis)."""
    if n_rays < 1 or half_angle < 0.0:
        raise ValueError(f"need n_rays >= 1 and half_angle >= 0, got {n_rays}, {half_angle}")
    offsets = np.zeros(1) if n_rays == 1 else np.linspace(-half_angle, half_angle, n_rays)
    return offsets, np.full(n_rays, 1.0 / n_rays)


def mix_cone(d_rays: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The distance a triangulation sensor reads for a cone (..., n_rays) of ray distances [m].

    A ray at distance d returns power w / d^2 at detector position proportional to 1 / d; the
    centroid gives d_eff = sum(w / d^2) / sum(w / d^3). Rays that hit nothing (inf) return no
    light; a cone that returns none reads inf. With one ray, d_eff = d exactly.
    """
    d = np.asarray(d_rays, dtype=np.float64)
    hit = np.isfinite(d) & (d > 0.0)
    dd = np.where(hit, d, 1.0)
    power = np.where(hit, weights / dd**2, 0.0)
    total = power.sum(axis=-1)
    centroid = np.sum(power / dd, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(total > 0.0, total / np.where(centroid > 0, centroid, 1.0), np.inf)


def dropouts_and_outliers(d: np.ndarray, u: np.ndarray, dropout_rate: float,
                          outlier_rate: float, d_min: np.ndarray,
                          d_max: np.ndarray) -> np.ndarray:
    """True distances (..., n) [m] after dropouts (no return: inf) and outliers (a spurious
    return uniform in [d_min, d_max]), from uniforms ``u`` of shape (..., n, 3): u[..., 0]
    decides a dropout, u[..., 1] an outlier, u[..., 2] places it. A dropout wins."""
    drop = u[..., 0] < dropout_rate
    out = (u[..., 1] < outlier_rate) & ~drop
    spurious = d_min + u[..., 2] * (d_max - d_min)
    return np.where(drop, np.inf, np.where(out, spurious, d))


def true_wheel_matrix(angles: np.ndarray, center_dist: np.ndarray) -> np.ndarray:
    """(3, 3) M with ground rim speeds = M @ (vx, vy, w) in the robot frame, for per-wheel axis
    angles b_i [rad] and contact distances L_i [m]: row i is (-sin b_i, cos b_i, L_i), eq. 13 at
    theta = 0 with each wheel's own values."""
    b = np.asarray(angles, dtype=np.float64)
    return np.column_stack([-np.sin(b), np.cos(b), np.asarray(center_dist, dtype=np.float64)])


def stalled_rim_travel(delta_done: np.ndarray, m_true: np.ndarray,
                       radius_scale: np.ndarray) -> np.ndarray:
    """Rim travel (..., 3) [m, nominal radius] that the encoders count when the wheels roll only
    as far as the body moved (``delta_done``: (..., 3) robot-frame displacement achieved).

    The ground travel of wheel i is (M_true delta)_i; its encoder counts that divided by the
    wheel's true-to-nominal radius ratio.
    """
    return (np.asarray(delta_done) @ m_true.T) / radius_scale


def pose_at(times: np.ndarray, poses: np.ndarray, t: float) -> np.ndarray:
    """The pose (3,) at time ``t`` [s] by linear interpolation of a pose history (k, 3) at
    increasing ``times`` (k,), the heading along the shorter arc; clamped to the history."""
    times = np.asarray(times, dtype=np.float64)
    if t <= times[0]:
        return poses[0].copy()
    if t >= times[-1]:
        return poses[-1].copy()
    i = int(np.searchsorted(times, t, side="right")) - 1
    f = (t - times[i]) / (times[i + 1] - times[i])
    a, b = poses[i], poses[i + 1]
    dth = np.arctan2(np.sin(b[2] - a[2]), np.cos(b[2] - a[2]))
    out = a + f * (b - a)
    out[2] = np.arctan2(np.sin(a[2] + f * dth), np.cos(a[2] + f * dth))
    return out


def latency_shift(world_steps: np.ndarray, latency: float, period: float) -> np.ndarray:
    """The world-frame displacement (3,) [m, m, rad] from the sample time (``latency`` [s]
    before now) to now, from the odometry's world-frame steps of the last periods
    (k, 3), newest last, each assumed at constant velocity over its period.

    The localizer evaluates its measurement model at (prior - shift) and moves the pair
    estimates forward by the same shift, so a late reading does not pull the estimate back.
    """
    steps = np.asarray(world_steps, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(3)
    left = latency / period  # in periods
    for step in steps[::-1]:
        if left <= 0.0:
            break
        f = min(left, 1.0)
        out += f * step
        left -= f
    return out
