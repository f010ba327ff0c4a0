"""Fusion of the pair estimates into one absolute pose (paper eq. 11).

Per component (x, y, theta), the inverse-variance weighted mean over the pairs,

    p = sum(p_i / var_i) / sum(1 / var_i),     var(p) = 1 / sum(1 / var_i)        # eq. 11

A rejected estimate has ``var = inf`` and so weight exactly 0; a component with no accepted
estimate comes out as NaN with ``var = inf``. Angles are fused as residuals around a reference
angle (the prior heading), so that estimates at +pi - e and -pi + e average to pi, not to 0.

:func:`fused_covariance` gives the full 3 x 3 covariance of the fused pose: the fused components
are fixed linear combinations of the pair estimates, and a pair's position and angle share their
errors (both come from the same two readings), so the fused x (or y) and theta are correlated:
``C_ab = sum_i (w_ia / W_a) (w_ib / W_b) C_i,ab`` with the weights of eq. 11. Its diagonal is
eq. 11's fused variance.
"""

from __future__ import annotations

import numpy as np

from .kinematics import wrap_angle

__all__ = ["fuse", "fused_covariance"]


def fuse(
    z: np.ndarray, var: np.ndarray, theta_ref: np.ndarray | float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 11 over the pair axis.

    Args:
        z: (..., n_pairs, 3) estimates (x [m], y [m], theta [rad]); entries with infinite variance
            are ignored (they may be NaN).
        var: (..., n_pairs, 3) their variances, > 0; ``inf`` = rejected.
        theta_ref: (...) reference heading [rad] around which the angles are averaged (the prior).

    Returns:
        ``(z_fused (..., 3), var_fused (..., 3))``; NaN / inf where every pair was rejected.
        The fused heading is wrapped to (-pi, pi].
    """
    z = np.asarray(z, dtype=np.float64)
    var = np.asarray(var, dtype=np.float64)
    if z.shape != var.shape or z.shape[-1:] != (3,) or z.ndim < 2:
        raise ValueError(f"z and var must both be (..., n_pairs, 3), got {z.shape}, {var.shape}")
    if np.any(~(var > 0)):
        raise ValueError(
            "variances must be positive (inf for a rejected estimate), got <= 0 or NaN"
        )
    ok = np.isfinite(var)
    weight = np.where(ok, 1.0 / var, 0.0)
    ref = np.asarray(theta_ref, dtype=np.float64)
    resid = z.copy()
    resid[..., 2] = wrap_angle(z[..., 2] - ref[..., None])
    resid = np.where(ok, resid, 0.0)
    total = weight.sum(-2)
    have = total > 0
    safe = np.where(have, total, 1.0)
    mean = (weight * resid).sum(-2) / safe  # eq. 11
    mean[..., 2] = wrap_angle(ref + mean[..., 2])
    fused = np.where(have, mean, np.nan)
    fused_var = np.where(have, 1.0 / safe, np.inf)
    return fused, fused_var


def fused_covariance(pair_cov: np.ndarray) -> np.ndarray:
    """Covariance (..., 3, 3) of the eq. 11 fused pose from the pairs' covariances.

    Args:
        pair_cov: (..., n_pairs, 3, 3) per-pair covariance of (x, y, theta); ``inf`` on the
            diagonal where a component was rejected (its row and column are then ignored).

    Returns:
        (..., 3, 3): diagonal = eq. 11's fused variances (``inf`` where no pair gave the
        component), off-diagonal = the propagated cross terms (0 where a component is missing).
    """
    C = np.asarray(pair_cov, dtype=np.float64)
    if C.ndim < 3 or C.shape[-2:] != (3, 3):
        raise ValueError(f"pair_cov must be (..., n_pairs, 3, 3), got {C.shape}")
    var = np.diagonal(C, axis1=-2, axis2=-1)
    ok = np.isfinite(var)
    weight = np.where(ok, 1.0 / np.where(ok, var, 1.0), 0.0)
    total = weight.sum(-2)
    have = total > 0
    omega = weight / np.where(have, total, 1.0)[..., None, :]  # (..., P, 3) eq. 11 weights
    both = ok[..., :, None] & ok[..., None, :]
    Cf = np.where(both, C, 0.0)
    out = np.einsum("...pa,...pb,...pab->...ab", omega, omega, Cf)
    diag = np.where(have, 1.0 / np.where(have, total, 1.0), np.inf)
    idx = np.arange(3)
    out[..., idx, idx] = diag
    return 0.5 * (out + np.swapaxes(out, -1, -2))
