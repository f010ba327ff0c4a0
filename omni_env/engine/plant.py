"""The plant's row functions: one robot's period of motors, motion, encoders and IR readings.

numba code, inlined into the fused core (``omni_env.engine.core``). The numba-free reference is
``omni_env.model.plant`` (with ``model.motors``, ``model.geometry``, ``model.ir_sensor``); the
two are held equal by tests/test_engine_equality.py. One period, per robot:

1. motors (``_wheel_tick``, ``model.motors.motor_step``): lag, acceleration limit, saturation;
2. rim travel of the tick, what the encoders count; ground travel = rim travel times the slip
   factor (``_slip_row``);
3. the robot-frame displacement by the inverse of eq. 13, integrated with the midpoint heading
   in ``pose_substeps`` substeps, each swept against the walls (``_motion_row``), then the
   body's clearance at the new pose (``geometry._nearest2``, ground truth for the task);
4. encoder increments with the remainder carried, ``seq += 1``, ``t = seq * period``;
5. the sensor rays, the ray cast (eq. 6-8) and the ADC chain (eq. 1-2, ``_adc_one``).
"""

from __future__ import annotations

import numba
import numpy as np

from ..model.geometry import CONTACT_SKIN
from ..model.ir_sensor import HELD_SMALL_STD, HELD_TERMS
from ..model.kinematics import wrap_angle_scalar
from ..model.noise import STREAM_ADC, STREAM_FAULTS, STREAM_HOLD, STREAM_SLIP
from .geometry import _cast_one, _cast_three, _nearest2, _sweep_sel
from .noise import normal as _normal
from .noise import uniform as _uniform

__all__: list[str] = []  # row functions, used by engine.core


def _wheel_tick_impl(wheel, refs, r, j, vmax, dv_max, gain):  # pragma: no cover
    # numba twin of model.motors.motor_step for one wheel; updates wheel[r, j], returns the new speed
    target = min(max(refs[r, j], -vmax), vmax)
    dv = (target - wheel[r, j]) * gain
    dv = min(max(dv, -dv_max), dv_max)
    v = min(max(wheel[r, j] + dv, -vmax), vmax)
    wheel[r, j] = v
    return v


def _motion_row_impl(r, g, pose, wheel, refs, slip, has_slip, pp, lines, sel, nsel,
                     cand):  # pragma: no cover
    # numba twin of model.plant.advance_motion for robot r against wall group g (same
    # arithmetic) with its PLANT record pp; updates pose[r] and wheel[r], returns the rim
    # travel, the contact flag and the body's clearance at the new pose [m]
    ticks, vmax, dv_max, gain, dt = pp.ticks, pp.max_speed, pp.dv_max, pp.motor_gain, pp.loop_dt
    inv_s, substeps, radius, slide = pp.wheel_inv, pp.substeps, pp.body_radius, pp.slide != 0
    x = pose[r, 0]
    y = pose[r, 1]
    th = pose[r, 2]
    pose0_x, pose0_y = x, y
    # broad phase once per period: the lines this robot can reach in the whole period. The
    # lag approaches the target without overshoot, so |speed| <= max(|now|, |target|); with
    # the largest slip factor that bounds the substep's |dx_r| + |dy_r|; the world-frame
    # |dx| + |dy| is at most sqrt 2 times that (1.5 here).
    smax = 1.0
    if has_slip:
        for k in range(ticks):
            for j in range(3):
                smax = max(smax, abs(slip[k, r, j]))
    step = 0.0
    for j in range(3):
        vj = max(abs(wheel[r, j]), min(abs(refs[r, j]), vmax))
        step += vj * dt * smax * (abs(inv_s[0, j]) + abs(inv_s[1, j]))
    reach = radius + 2.0 * CONTACT_SKIN + 1.5 * ticks * substeps * step
    ncand = 0
    for m in range(nsel[g]):
        k = sel[g, m]
        if lines[g, k, 0] == 0.0:
            pn, pa = y, x
        else:
            pn, pa = x, y
        if abs(pn - lines[g, k, 1]) <= reach and lines[g, k, 2] - reach <= pa <= \
                lines[g, k, 3] + reach:
            cand[ncand] = k
            ncand += 1
    tr0 = 0.0  # scalars: no allocation inside the loop
    tr1 = 0.0
    tr2 = 0.0
    hit = False
    stall = pp.stall != 0
    fwd = pp.wheel_fwd
    for k in range(ticks):
        u0 = _wheel_tick(wheel, refs, r, 0, vmax, dv_max, gain) * dt
        u1 = _wheel_tick(wheel, refs, r, 1, vmax, dv_max, gain) * dt
        u2 = _wheel_tick(wheel, refs, r, 2, vmax, dv_max, gain) * dt
        v0, v1, v2 = u0, u1, u2  # the rim travel, before slip
        if not stall:
            tr0 += u0
            tr1 += u1
            tr2 += u2
        if has_slip:
            u0 *= slip[k, r, 0]
            u1 *= slip[k, r, 1]
            u2 *= slip[k, r, 2]
        d0 = u0 * inv_s[0, 0] + u1 * inv_s[0, 1] + u2 * inv_s[0, 2]
        d1 = u0 * inv_s[1, 0] + u1 * inv_s[1, 1] + u2 * inv_s[1, 2]
        d2 = u0 * inv_s[2, 0] + u1 * inv_s[2, 1] + u2 * inv_s[2, 2]
        for _sub in range(substeps):
            mid = th + 0.5 * d2  # motion_model: midpoint heading
            c = np.cos(mid)
            s = np.sin(mid)
            dpx = (x + c * d0 - s * d1) - x
            dpy = (y + s * d0 + c * d1) - y
            t, nx, ny = _sweep_sel(x, y, dpx, dpy, radius, lines, g, cand, ncand)
            if t < 1.0:
                hit = True
            x_0, y_0 = x, y
            x += t * dpx
            y += t * dpy
            if slide and t < 1.0:
                rx = (1.0 - t) * dpx
                ry = (1.0 - t) * dpy
                into = min(rx * nx + ry * ny, 0.0)
                rx -= into * nx
                ry -= into * ny
                t2, _nx2, _ny2 = _sweep_sel(x, y, rx, ry, radius, lines, g, cand, ncand)
                x += t2 * rx
                y += t2 * ry
            if stall:  # model.plant.advance_motion: blocked wheels roll as far as the body
                if t < 1.0:
                    ax = x - x_0
                    ay = y - y_0
                    e0 = c * ax + s * ay
                    e1 = -s * ax + c * ay
                    tr0 += fwd[0, 0] * e0 + fwd[0, 1] * e1 + fwd[0, 2] * d2
                    tr1 += fwd[1, 0] * e0 + fwd[1, 1] * e1 + fwd[1, 2] * d2
                    tr2 += fwd[2, 0] * e0 + fwd[2, 1] * e1 + fwd[2, 2] * d2
                else:
                    tr0 += v0 / substeps
                    tr1 += v1 / substeps
                    tr2 += v2 / substeps
            a = th + d2
            th = _wrap(a)  # wrap_angle, bit for bit, without fmod on (-3 pi, 3 pi)
    pose[r, 0] = x
    pose[r, 1] = y
    pose[r, 2] = th
    # the clearance: every line not among the candidates is farther than reach from the
    # start, so farther than reach - moved from here; the nearest candidate is the nearest
    # line when it is within that, else every line of the group is searched
    near2 = _nearest2(x, y, lines, g, cand, ncand)
    room = reach - np.hypot(x - pose0_x, y - pose0_y)
    if not (room > 0.0 and near2 <= room * room):
        near2 = _nearest2(x, y, lines, g, sel[g], nsel[g])
    return tr0, tr1, tr2, hit, np.sqrt(near2) - radius




def _slip_row_impl(slip, r, ticks, key, slip_std):  # pragma: no cover
    # numba twin of the slip factors of robot r: slip[k, r, j] = 1 + slip_std z, z = normal
    # (r * ticks + k) * 3 + j of the slip stream (motors.slip_factors with those normals)
    base = r * ticks * 3
    for k in range(ticks):
        for j in range(3):
            slip[k, r, j] = 1.0 + slip_std * _normal(key, STREAM_SLIP, base + 3 * k + j)


def _adc_one_impl(d, pp, j, key, base, mode, hold_f):  # pragma: no cover
    """numba twin of model.ir_sensor.adc_sums (mode 1: exact chain, sample k with the ADC-stream
    normal base + k), adc_sums_fast (mode 2: the one normal base, with its hold) and the noise-free chain
    (mode 0) for one reading of sensor j (PLANT record pp) at true distance d [m]; returns (sum, distance [m] or
    NaN). With ``pp.adc_hold`` (mode 1) the samples share the held output's normal hold_f of
    the hold stream. The normals are counter_normals(key, ..., STREAM_ADC) computed in place. Same
    arithmetic in the same order; only the fold-back exp (below d_min) is libm's where numpy
    may differ by an ulp, which moves a sum only on an exact rounding tie."""
    k1 = pp.k1[j]
    k2 = pp.k2[j]
    amax = pp.adc_max[j]
    ns = pp.samples[j]
    # voltage(): negative -> 0, NaN -> inf (no wall)
    if d >= 0.0:
        dd = d
    elif np.isnan(d):
        dd = np.inf
    else:
        dd = 0.0
    if dd < pp.d_min[j]:
        z = (dd - pp.d_peak[j]) / pp.fold_w[j]
        v = pp.fold_v[j] * np.exp(-0.5 * z * z)  # fold-back
    else:
        v = 1.0 / (k2 * dd + k1)  # eq. 2 inverted
    scale = amax / pp.vref[j]  # counts per volt
    if mode == 0:
        cnt = min(max(np.rint(v * scale), 0.0), amax)
        total = cnt * ns
    else:
        df = d if np.isfinite(d) else 0.0
        var_v = pp.var_d[j] * df + pp.var_k[j]  # voltage_variance
        if mode == 1 and pp.adc_hold > 0.0:  # the held output (model.plant.sense)
            h = pp.adc_hold
            sd = np.sqrt(ns * var_v) * scale
            vs = v * scale
            g = 1.0 / np.sqrt(ns * h + 1.0 - h)
            zc = np.sqrt(h) * _normal(key, STREAM_HOLD, hold_f)
            b = np.sqrt(1.0 - h)
            total = 0.0
            if b == 0.0:  # one held output (h = 1): the samples' own normals enter times
                # b = 0, so every sample is the held value (the same sum, none drawn)
                held = min(max(np.rint(g * zc * sd + vs), 0.0), amax)
                for k in range(int(ns)):
                    total += held
            else:
                for k in range(int(ns)):
                    x = g * (zc + b * _normal(key, STREAM_ADC, base + k)) * sd + vs
                    total += min(max(np.rint(x), 0.0), amax)
        elif mode == 1:
            sd = np.sqrt(ns * var_v) * scale
            vs = v * scale
            # two running sums of whole counts (exact in any order below 2^53): half the chain
            # of dependent additions
            total = 0.0
            odd = 0.0
            for k in range(0, int(ns) - 1, 2):
                x = _normal(key, STREAM_ADC, base + k) * sd + vs
                total += min(max(np.rint(x), 0.0), amax)
                x = _normal(key, STREAM_ADC, base + k + 1) * sd + vs
                odd += min(max(np.rint(x), 0.0), amax)
            if int(ns) % 2:
                x = _normal(key, STREAM_ADC, base + int(ns) - 1) * sd + vs
                total += min(max(np.rint(x), 0.0), amax)
            total += odd
        else:
            var_s = ns * var_v * scale ** 2
            var = ns * var_s + (ns - 1.0) / 12.0
            h = pp.adc_hold
            if h > 0.0:  # the held output's correlated rounding errors (adc_sums_fast)
                own = np.sqrt(var_s * (1.0 - h) / (ns * h + 1.0 - h))
                var = var + ns * (ns - 1.0) * _held_cov(own)
            x = _normal(key, STREAM_ADC, base) * np.sqrt(var) + ns * scale * v
            total = min(max(np.rint(x), 0.0), ns * amax)
    # adc_to_distance: eq. 1 then eq. 2, NaN outside [d_min, d_max]. Selects, not branches:
    # whether a reading is valid is data (~80 % are), and the mispredicted branches cost a
    # robot-step ~60 ns (measured alone, 217 vs 159 ns for six readings; the whole step 1.8 %)
    volts = pp.vref[j] * total / (ns * amax)  # eq. 1
    nz = volts != 0.0
    dist = (1.0 / (volts if nz else 1.0) - k1) / k2  # eq. 2
    ok = nz & (dist >= pp.d_min[j]) & (dist <= pp.d_max[j])
    return total, dist if ok else np.nan




def _held_cov_impl(su):  # pragma: no cover
    # numba twin of model.ir_sensor.held_rounding_cov for one own-noise std su [counts]: the
    # covariance of two held samples' rounding errors [counts^2], the closed form
    # E[B2(|W|)] / 2 for small su, else the first HELD_TERMS terms of the Fourier series
    if su <= HELD_SMALL_STD:
        return 1.0 / 12.0 - su / np.sqrt(np.pi) + su * su
    total = 0.0
    for m in range(1, HELD_TERMS + 1):
        total = total + np.exp(-4.0 * np.pi ** 2 * m * m * (su * su)) / (2.0 * np.pi ** 2 * m * m)
    return total


def _plant_row_impl(r, g, state, refs, has_slip, mode, noise, pp, walls, cand,
                    out):  # pragma: no cover
    """The whole plant step of robot r in wall group g with its PLANT record pp: motion (steps
    1-3 of the module docstring), encoders (step 4), sensor rays, ray cast (eq. 6-8) and the ADC
    chain (eq. 1-2). The arguments come in groups (a call of more than 30 arguments compiles to
    a ``*args`` call, which numba cannot inline):

    - state ``(pose, wheel, enc_rem, seq, t, ir_delay, pose_hist)`` (N, ...) views, updated; refs (N, 3)
      [m/s]; has_slip: slip on this period; mode: ADC noise as in _adc_one;
    - noise ``(slip, slip_key, adc_key, fault_key, faults)``: with has_slip the slip factors of
      robot r are written into slip[:, r] (its own slice) from slip_key first; the ADC noise
      comes from adc_key, with ``faults`` the dropouts and outliers from fault_key;
    - walls ``(lines, sel, nsel, c, lo, hi, idx, off)`` (sweep selection, cast sets);
    - cand: (L,) int64 scratch for the candidate lines;
    - out ``(counts, ir_true, ir_adc, ir, collision, clearance)``, written for robot r.
    """
    pose, wheel, enc_rem, seq, t, ir_delay, hist = state
    lagged = pp.latency > 0.0
    if lagged:  # the pose history of the sample latency (model.plant.plant_step)
        for q in range(3):
            hist[r, 1, q] = hist[r, 0, q]
            hist[r, 0, q] = pose[r, q]
    slip, slip_key, adc_key, fault_key, faults = noise
    lines, sel, nsel, c, lo, hi, idx, off = walls
    counts, ir_true, ir_adc, ir, collision, clearance = out
    if has_slip:
        _slip_row(slip, r, pp.ticks, slip_key, pp.slip_std)
    tr0, tr1, tr2, hit, clear = _motion_row(r, g, pose, wheel, refs, slip, has_slip, pp,
                                            lines, sel, nsel, cand)
    collision[r] = hit
    clearance[r] = clear
    mpc = pp.metres_per_count
    for j in range(3):  # model.motors.encoder_counts
        tr = tr0 if j == 0 else (tr1 if j == 1 else tr2)
        acc = tr / mpc + enc_rem[r, j]
        whole = np.floor(acc)
        counts[r, j] = np.int64(whole)
        enc_rem[r, j] = acc - whole
    seq[r] += 1
    t[r] = seq[r] * pp.period  # after seq += 1: no drift from summing T
    coned = pp.cone_rays > 1
    if lagged or coned:  # what the ADC reads into ir_delay: the sample pose's beams or cones
        if lagged:
            qx, qy, qth = _past_pose(r, pose, hist, pp.latency / pp.period)
        else:
            qx, qy, qth = pose[r, 0], pose[r, 1], pose[r, 2]
        if coned:
            _cone_row(r, g, qx, qy, qth, pp, (c, lo, hi, idx, off), ir_delay)
        else:
            _cast_row(r, g, qx, qy, qth, pp, (c, lo, hi, idx, off), ir_delay)
    _readings_row(r, g, pose, pp, (c, lo, hi, idx, off), mode, adc_key, 0, ir_true, ir_delay,
                  ir_adc, ir, faults, fault_key, lagged or coned)


def _past_pose_impl(r, pose, hist, k):  # pragma: no cover
    # numba twin of model.plant.past_pose: the pose k periods ago (k >= 0) by linear
    # interpolation of (two periods ago, one period ago, now), the heading along the shorter
    # arc, clamped at two periods
    if k >= 2.0:
        return hist[r, 1, 0], hist[r, 1, 1], hist[r, 1, 2]
    if k >= 1.0:
        ax, ay, ath = hist[r, 1, 0], hist[r, 1, 1], hist[r, 1, 2]
        bx, by, bth = hist[r, 0, 0], hist[r, 0, 1], hist[r, 0, 2]
        f = 2.0 - k
    else:
        ax, ay, ath = hist[r, 0, 0], hist[r, 0, 1], hist[r, 0, 2]
        bx, by, bth = pose[r, 0], pose[r, 1], pose[r, 2]
        f = 1.0 - k
    dth = _wrap(bth - ath)
    return ax + f * (bx - ax), ay + f * (by - ay), _wrap(ath + f * dth)


def _beam_impl(x, y, ct, st, pp, j):  # pragma: no cover
    # sensor j's beam origin (world) and direction (cos, sin)(theta + mount angle) at pose
    # (x, y) with heading cos, sin (ct, st) (model.geometry.sensor_rays), the direction by the
    # angle sum from the mount's cos and sin: no trigonometry per beam
    mx, my = pp.mount_x[j], pp.mount_y[j]
    ux = ct * pp.mount_cos[j] - st * pp.mount_sin[j]
    uy = st * pp.mount_cos[j] + ct * pp.mount_sin[j]
    return x + ct * mx - st * my, y + st * mx + ct * my, ux, uy


def _cast_row_impl(r, g, x, y, th, pp, cast, dist):  # pragma: no cover
    # the exact beam distances of robot r at pose (x, y, th) into dist[r] (model.geometry
    # sensor_rays + cast_rays): the beam (cos, sin)(theta + mount angle) by the angle sum
    c, lo, hi, idx, off = cast
    ct = np.cos(th)
    st = np.sin(th)
    for j in range(dist.shape[1]):
        ox, oy, ux, uy = _beam(x, y, ct, st, pp, j)
        best, _bi = _cast_one(ox, oy, ux, uy, c, lo, hi, idx, off, g)
        dist[r, j] = best


def _cone_row_impl(r, g, x, y, th, pp, cast, dist):  # pragma: no cover
    # numba twin of model.plant._cone_distances: each sensor's beam cone at pose (x, y, th),
    # its rays' distances mixed as a triangulation sensor reads them (effects.mix_cone: the
    # power-weighted harmonic mean, inf when no ray returns), into dist[r]. The rays of a cone
    # share its origin: they are cast three at a time (geometry._cast_three; the last three
    # repeat the last ray when the count is not a multiple of three) and mixed in their order.
    c, lo, hi, idx, off = cast
    ct = np.cos(th)
    st = np.sin(th)
    m = pp.cone_rays
    w = 1.0 / m
    for j in range(dist.shape[1]):
        ox, oy, ux, uy = _beam(x, y, ct, st, pp, j)
        total = 0.0
        centroid = 0.0
        for q in range(0, m, 3):
            q1 = min(q + 1, m - 1)
            q2 = min(q + 2, m - 1)
            rx0, ry0 = _cone_ray(ux, uy, pp, q)
            rx1, ry1 = _cone_ray(ux, uy, pp, q1)
            rx2, ry2 = _cone_ray(ux, uy, pp, q2)
            d0, d1, d2 = _cast_three(ox, oy, rx0, ry0, rx1, ry1, rx2, ry2, c, lo, hi, idx,
                                     off, g)
            total, centroid = _cone_power(d0, w, total, centroid)
            if q + 1 < m:
                total, centroid = _cone_power(d1, w, total, centroid)
            if q + 2 < m:
                total, centroid = _cone_power(d2, w, total, centroid)
        dist[r, j] = total / centroid if total > 0.0 else np.inf


def _cone_ray_impl(ux, uy, pp, q):  # pragma: no cover
    # the direction of a cone's ray q at offset o_q: the axis (ux, uy) turned by (cos, sin)(o_q)
    return ux * pp.cone_cos[q] - uy * pp.cone_sin[q], uy * pp.cone_cos[q] + ux * pp.cone_sin[q]


def _cone_power_impl(d, w, total, centroid):  # pragma: no cover
    # a ray at distance d [m] of weight w added to a cone's sums (effects.mix_cone): its power
    # w / d^2 (none when it hits nothing) and the power over d
    if np.isfinite(d) and d > 0.0:
        power = w / (d * d)
        total += power
        centroid += power / d
    return total, centroid


def _readings_row_impl(r, g, pose, pp, cast, mode, adc_key, shift, ir_true, ir_delay, ir_adc,
                       ir, faults, fault_key, lagged):  # pragma: no cover
    """Robot r's IR readings at its pose: the ray cast (eq. 6-8) against cast sets
    ``(c, lo, hi, idx, off)`` of group g, then the ADC chain (eq. 1-2; mode as in _adc_one) on
    those distances, or with ``pp.ir_latency`` on the previous period's (ir_delay, then set to
    these), or with ``lagged`` on ir_delay as it is (the sample pose's, cast by the caller). Reading j takes the ADC-stream normals from ``(r n + j) stride + shift`` on
    (shift != 0: robot r numbered as another row). With ``faults`` the distance the ADC sees
    first has its dropout (no return) or outlier (uniform over [d_min, d_max]): the twin of
    model.effects.dropouts_and_outliers with uniforms (r n + j) 3 + c of the fault stream."""
    ns = ir_true.shape[1]
    stride = pp.adc_stride
    latency = pp.ir_latency != 0
    _cast_row(r, g, pose[r, 0], pose[r, 1], pose[r, 2], pp, cast, ir_true)
    for j in range(ns):
        d = ir_true[r, j]
        if lagged:
            d = ir_delay[r, j]
        elif latency:
            d = ir_delay[r, j]
            ir_delay[r, j] = ir_true[r, j]
        if faults:
            f = (r * ns + j) * 3
            drop = _uniform(fault_key, STREAM_FAULTS, f) < pp.dropout_rate
            if drop:
                d = np.inf
            elif _uniform(fault_key, STREAM_FAULTS, f + 1) < pp.outlier_rate:
                d = pp.d_min[j] + _uniform(fault_key, STREAM_FAULTS, f + 2) * (pp.d_max[j]
                                                                                 - pp.d_min[j])
        total, dist = _adc_one(d, pp, j, adc_key, (r * ns + j) * stride + shift, mode,
                               r * ns + j + shift // max(stride, 1))
        ir_adc[r, j] = np.int64(total)
        ir[r, j] = dist


# the row functions are inlined into their callers (numba IR inlining): as calls, each one
# re-read its ~40 array arguments and counted references on them (docs/benchmarks.md)
_inline = numba.njit(cache=True, inline="always")
_wrap = numba.njit(cache=True, error_model="numpy")(wrap_angle_scalar)  # the one angle wrap
_wheel_tick = _inline(_wheel_tick_impl)
_motion_row = _inline(_motion_row_impl)
_adc_one = _inline(_adc_one_impl)
_slip_row = _inline(_slip_row_impl)
_held_cov = _inline(_held_cov_impl)
_readings_row = _inline(_readings_row_impl)
_past_pose = _inline(_past_pose_impl)
_beam = _inline(_beam_impl)
_cast_row = _inline(_cast_row_impl)
_cone_ray = _inline(_cone_ray_impl)
_cone_power = _inline(_cone_power_impl)
_cone_row = _inline(_cone_row_impl)
_plant_row = _inline(_plant_row_impl)
