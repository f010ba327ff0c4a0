"""Wheel speed loop, slip and encoders, batched over a leading robot dimension.

Pure functions over (N, 3) arrays of rim speeds [m/s] (one row per robot, one column per wheel);
any leading shape works. The simulator (``omni_env.sim_plant``) and the vector env call them once
per speed-loop tick (``loop_dt`` = 10 ms, four ticks per 40 ms control period).

- :func:`motor_step`: one tick of the speed loop: a first-order lag toward the (saturated)
  reference with time constant ``motor_tau`` (exact discretization, ``1 - exp(-dt / tau)`` of the
  error per tick), the change limited to ``max_accel * dt``, the result saturated at
  ``max_speed``. The speed is then held for the tick (zero-order hold), so the rim travels
  ``speed * dt``.
- :func:`slip_factors`: per-wheel multiplicative ground-slip factors ``1 + slip_std * N(0, 1)``.
- :func:`encoder_counts`: whole counts of rim travel ``travel / metres_per_count`` with the
  fractional remainder carried in [0, 1) counts to the next call (floor), so no count is ever lost:
  the sum of all increments is ``floor(total travel / metres_per_count)`` exactly up to rounding.
"""

from __future__ import annotations

import math

import numpy as np

from ..robot import WheelParams

__all__ = ["encoder_counts", "lag_gain", "motor_step", "slip_factors"]


def lag_gain(dt: float, tau: float) -> float:
    """Fraction of the speed error removed per tick by a first-order lag: ``1 - exp(-dt/tau)``
    (1 for tau <= 0: no lag)."""
    return 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)


def motor_step(
    speed: np.ndarray,
    ref: np.ndarray,
    wheels: WheelParams,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """One speed-loop tick (``wheels.loop_dt``) of all motors.

    Args:
        speed: (..., 3) current rim speeds [m/s].
        ref: (..., 3) rim speed references [m/s] (saturated at ``max_speed`` per wheel).
        wheels: motor lag ``motor_tau`` [s], ``max_accel`` [m/s^2], ``max_speed`` [m/s].
        out: optional array to write the new speeds into (may be ``speed``: in place).

    Returns:
        (..., 3) rim speeds after the tick [m/s].
    """
    vmax = wheels.max_speed
    dv_max = wheels.max_accel * wheels.loop_dt
    target = np.clip(ref, -vmax, vmax)
    dv = (target - speed) * lag_gain(wheels.loop_dt, wheels.motor_tau)
    np.clip(dv, -dv_max, dv_max, out=dv)
    if out is None:
        out = np.empty(np.broadcast_shapes(np.shape(speed), np.shape(ref)))
    np.add(speed, dv, out=out)
    return np.clip(out, -vmax, vmax, out=out)


def slip_factors(
    rng: np.random.Generator | None,
    shape: tuple[int, ...],
    slip_std: float,
    out: np.ndarray | None = None,
    *,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """Multiplicative ground-slip factors ``1 + slip_std * N(0, 1)`` of the given shape.

    ``out``: a float64 C-contiguous array of that shape to fill (one Generator call either way;
    the same stream gives the same factors with or without it). ``normals``: standard normals
    of that shape to use instead of drawing (the simulator's counter-based normals); ``rng`` is
    then ignored and may be None.
    """
    if slip_std < 0.0:
        raise ValueError(f"slip_std must be >= 0, got {slip_std}")
    if normals is not None:
        z = np.asarray(normals, dtype=np.float64)
        if z.shape != tuple(shape):
            raise ValueError(f"normals must have shape {tuple(shape)}, got {z.shape}")
        f = np.multiply(z, slip_std, out=out)
        f += 1.0
        return f
    if rng is None:
        raise ValueError("slip_factors needs an rng or normals")
    if out is None:
        f = rng.standard_normal(shape)
    else:
        if out.shape != tuple(shape) or out.dtype != np.float64:
            raise ValueError(f"out must be float64 of shape {tuple(shape)}, got {out.dtype} "
                             f"{out.shape}")
        f = rng.standard_normal(out=out)
    f *= slip_std
    f += 1.0
    return f


def encoder_counts(
    travel: np.ndarray, remainder: np.ndarray, metres_per_count: float
) -> tuple[np.ndarray, np.ndarray]:
    """Encoder increments for a rim travel, carrying the fractional count.

    Args:
        travel: (..., 3) rim travel since the last call [m] (signed).
        remainder: (..., 3) fractional counts carried from the last call, in [0, 1).
        metres_per_count: rim travel of one count, 2 pi r / ppr [m].

    Returns:
        counts (..., 3) int64 and the new remainder (..., 3) in [0, 1).
    """
    acc = np.asarray(travel, dtype=np.float64) / metres_per_count + remainder
    whole = np.floor(acc)
    return whole.astype(np.int64), acc - whole
