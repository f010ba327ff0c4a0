"""The localizer's row functions: one robot's odometry, EKF, pair estimates and fusion (numba).

Inlined into the fused core (``omni_env.engine.core``), around the ray cast of the expected
readings:

- :func:`_predict_row`: odometry (inverse of eq. 13), Q (``model.ekf.process_noise``), the EKF
  predict (eq. 14-18) and the sensor rays at the predicted pose (section IV.C);
- :func:`_absolute_row`: var(d) (eq. 5), the pair estimates with their gates (eq. 9, 10, 12),
  fusion (eq. 11) with the fused covariance, and the EKF update (eq. 19-21, the 3 x 3 embedded
  form of ``model.ekf.ekf_update`` with a closed-form inverse, :func:`_update_one`).

The numba-free reference is ``model.ekf``, ``model.pairs``, ``model.fusion`` and
``localization.localize_step``; tests/test_engine_equality.py holds the fused core to it.
"""

from __future__ import annotations

import math

import numba as _numba
import numpy as np

from ..model.ekf import LATENCY_STATE
from ..model.kinematics import wrap_angle_scalar
from ..wallmap import VERTICAL
from .schema import LATENCY_STEPS

__all__: list[str] = []  # row functions, used by engine.core

# ---------------------------------------------------------------------------------------------
# kernel bodies (plain Python, compiled by numba below)


def _mm(A, B):
    """A @ B for 3 x 3 matrices held as row-major 9-tuples (stack values, no allocation)."""
    return (A[0] * B[0] + A[1] * B[3] + A[2] * B[6], A[0] * B[1] + A[1] * B[4] + A[2] * B[7],
            A[0] * B[2] + A[1] * B[5] + A[2] * B[8],
            A[3] * B[0] + A[4] * B[3] + A[5] * B[6], A[3] * B[1] + A[4] * B[4] + A[5] * B[7],
            A[3] * B[2] + A[4] * B[5] + A[5] * B[8],
            A[6] * B[0] + A[7] * B[3] + A[8] * B[6], A[6] * B[1] + A[7] * B[4] + A[8] * B[7],
            A[6] * B[2] + A[7] * B[5] + A[8] * B[8])


def _mmt(A, B):
    """A @ B^T for row-major 9-tuples."""
    return (A[0] * B[0] + A[1] * B[1] + A[2] * B[2], A[0] * B[3] + A[1] * B[4] + A[2] * B[5],
            A[0] * B[6] + A[1] * B[7] + A[2] * B[8],
            A[3] * B[0] + A[4] * B[1] + A[5] * B[2], A[3] * B[3] + A[4] * B[4] + A[5] * B[5],
            A[3] * B[6] + A[4] * B[7] + A[5] * B[8],
            A[6] * B[0] + A[7] * B[1] + A[8] * B[2], A[6] * B[3] + A[7] * B[4] + A[8] * B[5],
            A[6] * B[6] + A[7] * B[7] + A[8] * B[8])


def _add(A, B):
    return (A[0] + B[0], A[1] + B[1], A[2] + B[2], A[3] + B[3], A[4] + B[4], A[5] + B[5],
            A[6] + B[6], A[7] + B[7], A[8] + B[8])


def _sym(A):
    """0.5 (A + A^T)."""
    return (0.5 * (A[0] + A[0]), 0.5 * (A[1] + A[3]), 0.5 * (A[2] + A[6]),
            0.5 * (A[3] + A[1]), 0.5 * (A[4] + A[4]), 0.5 * (A[5] + A[7]),
            0.5 * (A[6] + A[2]), 0.5 * (A[7] + A[5]), 0.5 * (A[8] + A[8]))


def _load(M, i):
    return (M[i, 0, 0], M[i, 0, 1], M[i, 0, 2], M[i, 1, 0], M[i, 1, 1], M[i, 1, 2],
            M[i, 2, 0], M[i, 2, 1], M[i, 2, 2])


def _store(M, i, A):
    M[i, 0, 0], M[i, 0, 1], M[i, 0, 2] = A[0], A[1], A[2]
    M[i, 1, 0], M[i, 1, 1], M[i, 1, 2] = A[3], A[4], A[5]
    M[i, 2, 0], M[i, 2, 1], M[i, 2, 2] = A[6], A[7], A[8]


def _rows(A, m0, m1, m2):
    """diag(m) A for 0/1 masks m, as selects (m = 1 keeps a row, m = 0 zeroes it): the product's
    value without its 18 multiplications by 0 and 1."""
    return (A[0] if m0 else 0.0, A[1] if m0 else 0.0, A[2] if m0 else 0.0,
            A[3] if m1 else 0.0, A[4] if m1 else 0.0, A[5] if m1 else 0.0,
            A[6] if m2 else 0.0, A[7] if m2 else 0.0, A[8] if m2 else 0.0)


def _cols(A, m0, m1, m2):
    """A diag(m) for 0/1 masks m, as selects (see _rows)."""
    return (A[0] if m0 else 0.0, A[1] if m1 else 0.0, A[2] if m2 else 0.0,
            A[3] if m0 else 0.0, A[4] if m1 else 0.0, A[5] if m2 else 0.0,
            A[6] if m0 else 0.0, A[7] if m1 else 0.0, A[8] if m2 else 0.0)


def _inv3(S):
    """Closed-form inverse (adjugate / determinant) of a 3 x 3 row-major 9-tuple."""
    c00 = S[4] * S[8] - S[5] * S[7]
    c01 = S[5] * S[6] - S[3] * S[8]
    c02 = S[3] * S[7] - S[4] * S[6]
    det = S[0] * c00 + S[1] * c01 + S[2] * c02
    return (c00 / det, (S[2] * S[7] - S[1] * S[8]) / det, (S[1] * S[5] - S[2] * S[4]) / det,
            c01 / det, (S[0] * S[8] - S[2] * S[6]) / det, (S[2] * S[3] - S[0] * S[5]) / det,
            c02 / det, (S[1] * S[6] - S[0] * S[7]) / det, (S[0] * S[4] - S[1] * S[3]) / det)


def _odo_cov(M, w0, w1, w2):
    """Minv diag(w) Minv^T as ekf.odometry_covariance: sum_j M[a, j] w_j M[b, j]."""
    return (M[0, 0] * w0 * M[0, 0] + M[0, 1] * w1 * M[0, 1] + M[0, 2] * w2 * M[0, 2],
            M[0, 0] * w0 * M[1, 0] + M[0, 1] * w1 * M[1, 1] + M[0, 2] * w2 * M[1, 2],
            M[0, 0] * w0 * M[2, 0] + M[0, 1] * w1 * M[2, 1] + M[0, 2] * w2 * M[2, 2],
            M[1, 0] * w0 * M[0, 0] + M[1, 1] * w1 * M[0, 1] + M[1, 2] * w2 * M[0, 2],
            M[1, 0] * w0 * M[1, 0] + M[1, 1] * w1 * M[1, 1] + M[1, 2] * w2 * M[1, 2],
            M[1, 0] * w0 * M[2, 0] + M[1, 1] * w1 * M[2, 1] + M[1, 2] * w2 * M[2, 2],
            M[2, 0] * w0 * M[0, 0] + M[2, 1] * w1 * M[0, 1] + M[2, 2] * w2 * M[0, 2],
            M[2, 0] * w0 * M[1, 0] + M[2, 1] * w1 * M[1, 1] + M[2, 2] * w2 * M[1, 2],
            M[2, 0] * w0 * M[2, 0] + M[2, 1] * w1 * M[2, 1] + M[2, 2] * w2 * M[2, 2])


def _dpkk(Pkk, i, j, r0, r1, r2):
    """Column j of ``D Pkk`` (model.ekf.drift_input's D at the odometry (r0, r1, r2)): the x, y
    and heading rows of D pick kappa's (t_xx, t_xy), (t_yx, t_yy) and (k_x, k_y, k_th)."""
    return (r0 * Pkk[i, 3, j] + r1 * Pkk[i, 4, j], r0 * Pkk[i, 5, j] + r1 * Pkk[i, 6, j],
            r0 * Pkk[i, 0, j] + r1 * Pkk[i, 1, j] + r2 * Pkk[i, 2, j])


def _latency_now(npp, kap, i, reach):
    """localization.latency_periods_now: the stated latency [periods] plus the latency offset
    kappa[LATENCY_STATE] [s] with calibration, within [0, reach]."""
    lat = npp.latency_periods
    if npp.drift_on != 0:
        lat = min(max(lat + kap[i, LATENCY_STATE] / npp.period, 0.0), reach)
    return lat


def _predict_row(i, x, P, enc, npp, x_out, P_out, delta_out, Q_out, origins, angles, steps,
                 shift, kap, Pxk, Pkk):
    """Robot i's odometry, Q, EKF predict (eq. 13-18) and sensor rays at the predicted pose,
    with its NOMINAL record npp; returns the cosine and sine of the rays' heading (the core
    turns the beams with them). With an IR latency (localization.localize_step): this period's
    world step goes first into the history ``steps``, the motion since the sample time into
    ``shift``, and the rays are at the sample-time pose (predicted pose - shift).

    With drift calibration (``npp.drift_on``, model.ekf.drift_correction) the odometry is
    ``delta' = (I + K) delta`` in the motion model, F, Q and the step history, and the block
    form of eq. 18 for the state (pose, kappa) with F = [[F, Fk], [0, I]], ``Fk = G D`` (G =
    d pose / d delta' = ((c, -s, ex / 2), (s, c, ey / 2), (0, 0, 1)), D = d delta' / d kappa,
    model.ekf.drift_input): with ``u = Pxk D^T``, ``W = D Pkk`` and ``q = D Pkk D^T``,
    P = F P F^T + F u G^T + (F u G^T)^T + G q G^T + Q, and Pxk = F Pxk + G W in place (Pkk and
    kappa do not change)."""
    ns = origins.shape[1]
    Minv = npp.wheel_inv
    mpc, c0, slip, qxy2, qth2 = npp.metres_per_count, npp.count_var, npp.slip, npp.q_xy2, \
        npp.q_theta2
    t0, t1, t2 = enc[i, 0] * mpc, enc[i, 1] * mpc, enc[i, 2] * mpc  # rim travel [m]
    d0 = t0 * Minv[0, 0] + t1 * Minv[0, 1] + t2 * Minv[0, 2]  # inverse of eq. 13
    d1 = t0 * Minv[1, 0] + t1 * Minv[1, 1] + t2 * Minv[1, 2]
    d2 = t0 * Minv[2, 0] + t1 * Minv[2, 1] + t2 * Minv[2, 2]
    delta_out[i, 0], delta_out[i, 1], delta_out[i, 2] = d0, d1, d2
    drift = npp.drift_on != 0
    r0, r1, r2 = d0, d1, d2  # the odometry as measured (the kappa Jacobian's D)
    if drift:  # model.ekf.drift_correction: delta' = delta + K delta
        d0 = r0 + (kap[i, 3] * r0 + kap[i, 4] * r1)
        d1 = r1 + (kap[i, 5] * r0 + kap[i, 6] * r1)
        d2 = r2 + (kap[i, 0] * r0 + kap[i, 1] * r1 + kap[i, 2] * r2)
    th = x[i, 2]
    mid = th + 0.5 * d2
    c, s = math.cos(mid), math.sin(mid)
    ex = -s * d0 - c * d1  # d x / d theta (the world displacement turned by 90 deg)
    ey = c * d0 - s * d1
    # Q = G Minv W Minv^T G^T + diag(q^2), W = diag(count^2/12 + (slip s_i)^2)
    C = _odo_cov(Minv, c0 + (slip * t0) ** 2, c0 + (slip * t1) ** 2, c0 + (slip * t2) ** 2)
    if drift:  # cov of the corrected displacement: J C J^T with J = I + K
        J = (1.0 + kap[i, 3], kap[i, 4], 0.0, kap[i, 5], 1.0 + kap[i, 6], 0.0, kap[i, 0],
             kap[i, 1], 1.0 + kap[i, 2])
        C = _mmt(_mm(J, C), J)
    G = (c, -s, 0.5 * ex, s, c, 0.5 * ey, 0.0, 0.0, 1.0)
    Q = _add(_mmt(_mm(G, C), G), (qxy2, 0.0, 0.0, 0.0, qxy2, 0.0, 0.0, 0.0, qth2))
    Q = _sym(Q)
    _store(Q_out, i, Q)
    # eq. 14: motion model; eq. 15-18: P = F P F^T + Q with the true Jacobian F
    xn = x[i, 0] + c * d0 - s * d1
    yn = x[i, 1] + s * d0 + c * d1
    tn = _wrap(th + d2)
    x_out[i, 0], x_out[i, 1], x_out[i, 2] = xn, yn, tn
    F = (1.0, 0.0, ex, 0.0, 1.0, ey, 0.0, 0.0, 1.0)
    Pn = _add(_mmt(_mm(F, _load(P, i)), F), Q)
    if drift:  # the block form of eq. 18 (docstring), D's rows (0, 0, 0, r0, r1, 0, 0),
        # (0, 0, 0, 0, 0, r0, r1), (r0, r1, r2, 0, 0, 0, 0) (model.ekf.drift_input)
        u = (Pxk[i, 0, 3] * r0 + Pxk[i, 0, 4] * r1, Pxk[i, 0, 5] * r0 + Pxk[i, 0, 6] * r1,
             Pxk[i, 0, 0] * r0 + Pxk[i, 0, 1] * r1 + Pxk[i, 0, 2] * r2,
             Pxk[i, 1, 3] * r0 + Pxk[i, 1, 4] * r1, Pxk[i, 1, 5] * r0 + Pxk[i, 1, 6] * r1,
             Pxk[i, 1, 0] * r0 + Pxk[i, 1, 1] * r1 + Pxk[i, 1, 2] * r2,
             Pxk[i, 2, 3] * r0 + Pxk[i, 2, 4] * r1, Pxk[i, 2, 5] * r0 + Pxk[i, 2, 6] * r1,
             Pxk[i, 2, 0] * r0 + Pxk[i, 2, 1] * r1 + Pxk[i, 2, 2] * r2)  # Pxk D^T
        w0, w1, w2 = _dpkk(Pkk, i, 0, r0, r1, r2), _dpkk(Pkk, i, 1, r0, r1, r2), \
            _dpkk(Pkk, i, 2, r0, r1, r2)  # the columns of W = D Pkk
        w3, w4, w5 = _dpkk(Pkk, i, 3, r0, r1, r2), _dpkk(Pkk, i, 4, r0, r1, r2), \
            _dpkk(Pkk, i, 5, r0, r1, r2)
        w6 = _dpkk(Pkk, i, 6, r0, r1, r2)
        q = (w3[0] * r0 + w4[0] * r1, w5[0] * r0 + w6[0] * r1, w0[0] * r0 + w1[0] * r1 + w2[0] * r2,
             w3[1] * r0 + w4[1] * r1, w5[1] * r0 + w6[1] * r1, w0[1] * r0 + w1[1] * r1 + w2[1] * r2,
             w3[2] * r0 + w4[2] * r1, w5[2] * r0 + w6[2] * r1,
             w0[2] * r0 + w1[2] * r1 + w2[2] * r2)  # W D^T = D Pkk D^T
        FuG = _mmt(_mm(F, u), G)
        Pn = _add(_add(Pn, _add(FuG, _tr(FuG))), _mmt(_mm(G, q), G))
        # d_tau's column (D's own is zero: u and q have none)
        w7 = _dpkk(Pkk, i, LATENCY_STATE, r0, r1, r2)
        for j, w in ((0, w0), (1, w1), (2, w2), (3, w3), (4, w4), (5, w5), (6, w6), (7, w7)):
            X0, X1, X2 = Pxk[i, 0, j], Pxk[i, 1, j], Pxk[i, 2, j]  # Pxk = F Pxk + G W
            Pxk[i, 0, j] = X0 + ex * X2 + (G[0] * w[0] + G[1] * w[1] + G[2] * w[2])
            Pxk[i, 1, j] = X1 + ey * X2 + (G[3] * w[0] + G[4] * w[1] + G[5] * w[2])
            Pxk[i, 2, j] = X2 + w[2]
    _store(P_out, i, _sym(Pn))
    if npp.latency_periods > 0.0:  # localization.push_step, latency_shift_batch
        lat = _latency_now(npp, kap, i, float(steps.shape[1]))
        for j in range(steps.shape[1] - 1, 0, -1):
            for q in range(3):
                steps[i, j, q] = steps[i, j - 1, q]
        steps[i, 0, 0], steps[i, 0, 1], steps[i, 0, 2] = xn - x[i, 0], yn - x[i, 1], d2
        s0 = s1 = s2 = 0.0
        for j in range(steps.shape[1]):
            w = min(max(lat - j, 0.0), 1.0)  # localization.latency_weights
            s0 += w * steps[i, j, 0]
            s1 += w * steps[i, j, 1]
            s2 += w * steps[i, j, 2]
        shift[i, 0], shift[i, 1], shift[i, 2] = s0, s1, s2
        xn, yn, tn = xn - s0, yn - s1, _wrap(tn - s2)  # the pose at the sample time
    # section IV.C: the sensors in the world frame at the predicted (sample-time) pose
    cn, sn = math.cos(tn), math.sin(tn)
    for k in range(ns):
        mx, my = npp.mount_x[k], npp.mount_y[k]
        origins[i, k, 0] = xn + cn * mx - sn * my
        origins[i, k, 1] = yn + sn * mx + cn * my
        angles[i, k] = tn + npp.mount_angle[k]
    return cn, sn


# The pair and fusion code decides by selects where it can (``a if c else b`` on values
# computed either way, ``&`` for ``and``): which readings are valid and which estimates pass
# the gates is data, and a mispredicted branch costs ~15 cycles. The values are the same (the
# error model is numpy's: an invalid reading's arithmetic gives inf or NaN, then discarded).


def _var_d(d, npp, k, use_q):
    """Eq. 5 at the measured distance d [m] (model.ir_sensor.distance_variance) plus the stated
    margins (localization.absolute_pose); inf if invalid."""
    vv = npp.var_d[k] * d + npp.var_k[k]
    if use_q:
        vv = vv + npp.var_q[k]
    m = -npp.k2[k] / (d * npp.k2[k] + npp.k1[k]) ** 2  # eq. 4
    margin = npp.range_var + (npp.range_rel * d) ** 2
    return vv / m**2 + margin if math.isfinite(d) else np.inf


def _exp_gated(e, npp, k):
    """An expectation outside [d_min, d_max] counts as none (inf)."""
    return e if (e >= npp.d_min[k]) & (e <= npp.d_max[k]) else np.inf


def _wsum(pvar, i, c):
    """Eq. 11's total weight sum_i 1/var_i of component c over the pairs (inf var: weight 0)."""
    ws = 0.0
    for p in range(pvar.shape[1]):
        v = pvar[i, p, c]
        if math.isfinite(v):
            ws += 1.0 / v
    return ws


def _absolute_row(i, gi, x, P, ir, expected, eline, wl, wvis, npp, pz, pvar, pacc, pline,
                  pcross, fz, fvar, fcov, x_out, P_out, shift, Q, steps, kap, Pxk, Pkk):
    """Robot i (in wall group gi, NOMINAL record npp): var(d) (eq. 5), the pair estimates and
    their gates (eq. 9, 10, 12), fusion (eq. 11) and the EKF update (eq. 19-21) of the prior
    (x, P) into (x_out, P_out); returns its count of non-positive variances. With an IR
    latency the fused pose is at the sample time and moves forward by ``shift`` with the
    period's ``Q`` per period of latency and the latency's own variance times this period's
    world step ``steps[i, 0]`` squared added to R (localization.shift_covariance; 0 with the
    latency state). With drift calibration the latency is the stated one plus the offset
    kappa[LATENCY_STATE] (:func:`_latency_now`), and the update also corrects kappa and its
    covariances, with H's d_tau column from the step the sample time falls in
    (localization.latency_rate; :func:`_update_one`)."""
    npair = pz.shape[1]  # the robot's pairs (the caller cuts the views to them)
    g_angle, g_pos = npp.gate_angle, npp.gate_position
    needs_angle = npp.position_needs_angle != 0
    use_q = npp.quantization_in_r != 0
    cross_terms = npp.cross_terms != 0
    bad = 0
    late = npp.latency_periods > 0.0
    ref = _wrap(x[i, 2] - shift[i, 2]) if late else x[i, 2]  # the readings' heading
    g_inn2 = npp.gate_innovation**2
    gate_innovation = math.isfinite(g_inn2)
    for p in range(npair):
        a, b = npp.pair_first[p], npp.pair_second[p]
        # the noise gate (localization.fix_range): NaN beyond d_fix (and NaN stays NaN)
        d1 = ir[i, a] if ir[i, a] <= npp.d_fix[a] else np.nan
        d2 = ir[i, b] if ir[i, b] <= npp.d_fix[b] else np.nan
        v1, v2 = _var_d(d1, npp, a, use_q), _var_d(d2, npp, b, use_q)
        e1, e2 = _exp_gated(expected[i, a], npp, a), _exp_gated(expected[i, b], npp, b)
        l1, l2 = eline[i, a], eline[i, b]
        same = (l1 == l2) & (l1 >= 0)
        valid = (same & math.isfinite(d1) & math.isfinite(d2) & math.isfinite(v1)
                 & math.isfinite(v2) & math.isfinite(e1) & math.isfinite(e2))
        err = max(abs(d1 - e1), abs(d2 - e2))  # (NaN when invalid: not used)
        acc_a = valid & (err <= g_angle)
        acc_p = valid & (err <= g_pos)
        if needs_angle:
            acc_p = acc_p & acc_a  # eq. 10 uses eq. 9's angle
        pline[i, p] = l1 if same else -1
        pz[i, p, 0] = pz[i, p, 1] = pz[i, p, 2] = np.nan
        pvar[i, p, 0] = pvar[i, p, 1] = pvar[i, p, 2] = np.inf
        pcross[i, p] = 0.0
        if not (acc_a or acc_p):
            pacc[i, p, 0] = pacc[i, p, 1] = False
            continue
        # the wall's normal (pairs.wall_normal)
        vertical = wl[gi, l1, 0] == VERTICAL
        s = 1.0 if wvis[gi, l1] else -1.0
        if vertical:
            psi = 0.0 if s > 0 else np.pi
        else:
            psi = (0.5 if s > 0 else -0.5) * np.pi
        c_wall = wl[gi, l1, 1]
        hs, ce, cl = npp.half_spacing[p], npp.centre_along[p], npp.centre_lateral[p]
        d1p, d2p = d1 + npp.along_first[p], d2 + npp.along_second[p]
        beta = math.atan((d1p - d2p) / (2.0 * hs))  # eq. 9
        mean = 0.5 * (d1p + d2p)
        cb, sb = math.cos(beta), math.sin(beta)
        q = c_wall - s * ((mean + ce) * cb - cl * sb)  # eq. 10
        db1 = cb**2 / (2.0 * hs)
        db2 = -db1
        dq_dbeta = -s * (-(mean + ce) * sb - cl * cb)
        dq1 = -s * 0.5 * cb + dq_dbeta * db1
        dq2 = -s * 0.5 * cb + dq_dbeta * db2
        cq = 0 if vertical else 1
        var_q = dq1**2 * v1 + dq2**2 * v2  # eq. 12
        var_t = db1**2 * v1 + db2**2 * v2  # eq. 12
        theta = _wrap(psi - npp.pair_axis[p] + beta)
        if gate_innovation:  # model.pairs.pair_estimates: the estimates far from the prior out
            dqv = q - (x[i, cq] - shift[i, cq] if late else x[i, cq])
            dth = _wrap(theta - ref)
            acc_p = acc_p & (dqv * dqv <= g_inn2 * (P[i, cq, cq] + var_q))
            acc_a = acc_a & (dth * dth <= g_inn2 * (P[i, 2, 2] + var_t))
        pacc[i, p, 0] = acc_a
        pacc[i, p, 1] = acc_p
        if acc_p:
            pz[i, p, cq] = q
            pvar[i, p, cq] = var_q
        if acc_a:
            pz[i, p, 2] = theta
            pvar[i, p, 2] = var_t
        if acc_p and acc_a:
            pcross[i, p] = dq1 * db1 * v1 + dq2 * db2 * v2  # eq. 12's cross term
    # eq. 11: inverse-variance weights, angles as residuals around the prior heading
    for c in range(3):
        ws = 0.0
        ms = 0.0
        for p in range(npair):
            v = pvar[i, p, c]
            bad += not v > 0
            fin = math.isfinite(v)
            wgt = 1.0 / v
            if c < 2:
                r = pz[i, p, c]
            else:  # the wrap only for an estimate (a call on NaN would cost fmod)
                r = _wrap(pz[i, p, 2] - ref) if fin else 0.0
            ws = ws + wgt if fin else ws
            ms = ms + wgt * r if fin else ms
        if ws > 0:
            mn = ms / ws
            fz[i, c] = mn if c < 2 else _wrap(ref + mn)
            fvar[i, c] = 1.0 / ws
        else:
            fz[i, c] = np.nan
            fvar[i, c] = np.inf
    R = (fvar[i, 0], 0.0, 0.0, 0.0, fvar[i, 1], 0.0, 0.0, 0.0, fvar[i, 2])
    w2 = _wsum(pvar, i, 2)
    if cross_terms and w2 > 0:  # fusion.fused_covariance: sum_i (w_ia/W_a)(w_ib/W_b) C_i,ab
        cx = 0.0
        cy = 0.0
        w0 = _wsum(pvar, i, 0)
        w1 = _wsum(pvar, i, 1)
        for p in range(npair):
            vt = pvar[i, p, 2]
            if math.isfinite(vt):
                if w0 > 0 and math.isfinite(pvar[i, p, 0]):
                    cx += ((1.0 / pvar[i, p, 0]) / w0) * ((1.0 / vt) / w2) * pcross[i, p]
                if w1 > 0 and math.isfinite(pvar[i, p, 1]):
                    cy += ((1.0 / pvar[i, p, 1]) / w1) * ((1.0 / vt) / w2) * pcross[i, p]
        R = (R[0], 0.0, cx, 0.0, R[4], cy, cx, cy, R[8])
    h0 = h1 = h2 = 0.0  # H's d_tau column (localization.latency_rate, negated)
    if late:  # forward to now: z + shift, R + cov(shift) on the measured block
        lat = _latency_now(npp, kap, i, float(LATENCY_STEPS))
        wsum = 0.0
        for j in range(LATENCY_STEPS):
            wsum += min(max(lat - j, 0.0), 1.0)
            if (lat - j > 0.0) & (lat - j < 1.0):  # the period the sample time falls in
                h0 = -steps[i, j, 0] / npp.period
                h1 = -steps[i, j, 1] / npp.period
                h2 = -steps[i, j, 2] / npp.period
        m0, m1, m2 = math.isfinite(fvar[i, 0]), math.isfinite(fvar[i, 1]), \
            math.isfinite(fvar[i, 2])
        v0, v1, v2 = steps[i, 0, 0], steps[i, 0, 1], steps[i, 0, 2]
        Qs = _add(_scale(_load(Q, i), wsum),
                  _scale((v0 * v0, v0 * v1, v0 * v2, v1 * v0, v1 * v1, v1 * v2, v2 * v0,
                          v2 * v1, v2 * v2), npp.latency_var))
        Qs = _cols(_rows(Qs, m0, m1, m2), m0, m1, m2)
        R = _add(R, Qs)
        fz[i, 0] = fz[i, 0] + shift[i, 0]
        fz[i, 1] = fz[i, 1] + shift[i, 1]
        fz[i, 2] = _wrap(fz[i, 2] + shift[i, 2])
        fvar[i, 0], fvar[i, 1], fvar[i, 2] = R[0], R[4], R[8]
    _store(fcov, i, R)
    _update_one(x, P, i, fz, R, x_out, P_out, npp.drift_on != 0, kap, Pxk, Pkk, h0, h1, h2)
    return bad


def _update_one(x, P, i, z, Rin, x_out, P_out, drift, kap, Pxk, Pkk, h0, h1, h2):
    """Eq. 19-21 for robot i as ekf.ekf_update: S~ = M (P + R) M + (I - M), K = P M S~^-1 M
    (closed-form inverse), Joseph form, heading innovation and result wrapped, P symmetrized.

    With ``drift`` the state is (pose, kappa), H = [M 0]: kappa's gain Kk = Pkx M S~^-1 M and
    the blocks of the Joseph form with A = I - K, B = -Kk (in place in kap, Pxk, Pkk):
    Pxk = A P B^T + A Pxk + K R Kk^T, Pkk = B P B^T + B Pxk + (B Pxk)^T + Pkk + Kk R Kk^T.
    With the optimal gains these are exactly Pxk = A Pxk and Pkk = Pkk - Kk Pxk (K S~ = P M
    and Kk S~ = Pkx M make the other terms cancel), which is what is computed (Pkk's upper
    triangle, mirrored), with Pxk (3 x 8) and Pkk (8 x 8) column by column; the pose block
    keeps the Joseph form (filterpy's).

    With the latency offset's column h = (h0, h1, h2) (H = [M 0 M h], model.ekf) the update is
    the one above in the coordinates ``p' = p + h (d_tau - d_tau^)``, which the fix measures
    alone (H' = [M 0]); a linear change of the state leaves the Kalman update the same. Into
    them: P' = P + h c^T + c h^T + v h h^T, Pxk'[:, j] = Pxk[:, j] + h Pkk[L, j] (c = Pxk[:, L],
    v = Pkk[L, L]; the mean is unchanged at the estimate); back out after it: the same with
    -h, and the pose minus h times d_tau's correction."""
    m0 = math.isfinite(Rin[0])  # the measured components: the 0/1 diagonal of M
    m1 = math.isfinite(Rin[4])
    m2 = math.isfinite(Rin[8])
    R = _cols(_rows(Rin, m0, m1, m2), m0, m1, m2)  # M R M
    Pi = _load(P, i)
    lat = drift & ((h0 != 0.0) | (h1 != 0.0) | (h2 != 0.0))
    L = LATENCY_STATE
    d_tau = kap[i, L]  # the prior's estimate (stays 0 without the latency state)
    if lat:  # into p' = p + h (d_tau - d_tau^)
        Pi = _to_latency_frame(Pi, Pxk, Pkk, i, h0, h1, h2, 1.0)
    IM = (0.0 if m0 else 1.0, 0.0, 0.0, 0.0, 0.0 if m1 else 1.0, 0.0, 0.0, 0.0,
          0.0 if m2 else 1.0)
    S = _add(_cols(_rows(_add(Pi, R), m0, m1, m2), m0, m1, m2), IM)  # eq. 19 (embedded)
    Sinv = _inv3(S)
    K = _cols(_mm(_cols(Pi, m0, m1, m2), Sinv), m0, m1, m2)  # eq. 19: P M S~^-1 M
    y0 = z[i, 0] - x[i, 0] if m0 else 0.0
    y1 = z[i, 1] - x[i, 1] if m1 else 0.0
    y2 = _wrap(z[i, 2] - x[i, 2]) if m2 else 0.0
    x_out[i, 0] = x[i, 0] + (K[0] * y0 + K[1] * y1 + K[2] * y2)  # eq. 21
    x_out[i, 1] = x[i, 1] + (K[3] * y0 + K[4] * y1 + K[5] * y2)
    x_out[i, 2] = _wrap(x[i, 2] + (K[6] * y0 + K[7] * y1 + K[8] * y2))
    A = _add((1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), _neg(K))  # I - K M (K M = K)
    Pn = _add(_mmt(_mm(A, Pi), A), _mmt(_mm(K, R), K))  # eq. 20, Joseph form
    _store(P_out, i, _sym(Pn))
    if drift:  # the kappa blocks (docstring): Pkk = Pkk - Kk Pxk, then Pxk = A Pxk
        nk = kap.shape[1]
        for j in range(nk):  # row j of Kk = (M Pxk[:, j])^T S~^-1 M, and kappa's eq. 21
            a0 = Pxk[i, 0, j] if m0 else 0.0
            a1 = Pxk[i, 1, j] if m1 else 0.0
            a2 = Pxk[i, 2, j] if m2 else 0.0
            kj0 = a0 * Sinv[0] + a1 * Sinv[3] + a2 * Sinv[6] if m0 else 0.0
            kj1 = a0 * Sinv[1] + a1 * Sinv[4] + a2 * Sinv[7] if m1 else 0.0
            kj2 = a0 * Sinv[2] + a1 * Sinv[5] + a2 * Sinv[8] if m2 else 0.0
            kap[i, j] = kap[i, j] + (kj0 * y0 + kj1 * y1 + kj2 * y2)  # eq. 21
            for col in range(j, nk):  # the upper triangle from the old Pxk, mirrored
                v = Pkk[i, j, col] - (kj0 * Pxk[i, 0, col] + kj1 * Pxk[i, 1, col]
                                      + kj2 * Pxk[i, 2, col])
                Pkk[i, j, col] = v
                Pkk[i, col, j] = v
        for j in range(nk):
            X0, X1, X2 = Pxk[i, 0, j], Pxk[i, 1, j], Pxk[i, 2, j]
            Pxk[i, 0, j] = A[0] * X0 + A[1] * X1 + A[2] * X2
            Pxk[i, 1, j] = A[3] * X0 + A[4] * X1 + A[5] * X2
            Pxk[i, 2, j] = A[6] * X0 + A[7] * X1 + A[8] * X2
    if lat:  # back to p = p' - h (d_tau - d_tau^)
        dk = kap[i, L] - d_tau
        x_out[i, 0] = x_out[i, 0] - h0 * dk
        x_out[i, 1] = x_out[i, 1] - h1 * dk
        x_out[i, 2] = _wrap(x_out[i, 2] - h2 * dk)
        _store(P_out, i, _sym(_to_latency_frame(_load(P_out, i), Pxk, Pkk, i, h0, h1, h2,
                                                -1.0)))


def _to_latency_frame(Pi, Pxk, Pkk, i, h0, h1, h2, sign):
    """The pose block (returned) and Pxk (in place) of robot i's covariance in the coordinates
    ``p + sign h d_tau`` (:func:`_update_one`): P + s (h c^T + c h^T) + v h h^T with
    c = Pxk[:, L], v = Pkk[L, L], and Pxk[:, j] + s h Pkk[L, j]."""
    L = LATENCY_STATE
    g0, g1, g2 = sign * h0, sign * h1, sign * h2
    c0, c1, c2, v = Pxk[i, 0, L], Pxk[i, 1, L], Pxk[i, 2, L], Pkk[i, L, L]
    Pn = (Pi[0] + 2.0 * g0 * c0 + v * g0 * g0, Pi[1] + g0 * c1 + c0 * g1 + v * g0 * g1,
          Pi[2] + g0 * c2 + c0 * g2 + v * g0 * g2, Pi[3] + g1 * c0 + c1 * g0 + v * g1 * g0,
          Pi[4] + 2.0 * g1 * c1 + v * g1 * g1, Pi[5] + g1 * c2 + c1 * g2 + v * g1 * g2,
          Pi[6] + g2 * c0 + c2 * g0 + v * g2 * g0, Pi[7] + g2 * c1 + c2 * g1 + v * g2 * g1,
          Pi[8] + 2.0 * g2 * c2 + v * g2 * g2)
    for j in range(Pkk.shape[1]):
        k = Pkk[i, L, j]
        Pxk[i, 0, j] = Pxk[i, 0, j] + g0 * k
        Pxk[i, 1, j] = Pxk[i, 1, j] + g1 * k
        Pxk[i, 2, j] = Pxk[i, 2, j] + g2 * k
    return Pn


def _tr(A):
    """A^T for a row-major 9-tuple."""
    return (A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8])


def _scale(A, k):
    return (k * A[0], k * A[1], k * A[2], k * A[3], k * A[4], k * A[5], k * A[6], k * A[7],
            k * A[8])


def _neg(A):
    return (-A[0], -A[1], -A[2], -A[3], -A[4], -A[5], -A[6], -A[7], -A[8])


# the one angle wrap (model.kinematics.wrap_angle_scalar), compiled
_wrap = _numba.njit(cache=True, error_model="numpy")(wrap_angle_scalar)
for _f in (_mm, _mmt, _add, _sym, _load, _store, _rows, _cols, _inv3, _wsum, _neg, _scale,
           _tr, _dpkk):
    globals()[_f.__name__] = _numba.njit(cache=True, error_model="numpy")(_f)
# the row functions are inlined into their callers: as calls they re-read their array arguments
# and count references on them (docs/benchmarks.md); so are the helpers that take the NOMINAL
# record or one of its arrays
for _f in (_odo_cov, _var_d, _exp_gated, _update_one, _predict_row, _absolute_row,
           _latency_now, _to_latency_frame):
    globals()[_f.__name__] = _numba.njit(cache=True, error_model="numpy", inline="always")(_f)
del _f
