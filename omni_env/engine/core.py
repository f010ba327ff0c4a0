"""``SimCore``: N simulated robots, their localizers and their tasks, one fused kernel per period.

Both environments run on a core: ``OmniNavVectorEnv`` on ``SimCore(N)``, ``OmniNavEnv`` on
``SimCore(1)`` (or, with an external plant such as the serial gate, on ``PlantCore``, the same
arrays filled by ``plant.step`` and the filterpy ``Localizer``). One call of the kernel is the
whole data flow of DESIGN section 1 for a range of robots, one robot per loop iteration (from
``PARALLEL_MIN_ROBOTS`` robots, one range per core in threads: the kernel releases the GIL)::

    action -> wheel references (eq. 13 in body mode) -> plant (motors, motion, collisions, IR
    ray cast eq. 6-8, ADC chain eq. 1-2) -> odometry + EKF predict (eq. 13-18) -> expected
    readings (eq. 6-8 from the prior) -> pairs (eq. 9, 10, 12) -> fusion (eq. 11) -> EKF update
    (eq. 19-21) -> route progress, reward terms, termination -> observation

Each stage is the row function of its own module (``sim_plant._plant_row``,
``localization.kernels._predict_row`` / ``_absolute_row``, ``raycast._cast_one``,
``task.task_row``, ``observation.observation_row``): this module holds no equation of its own
except the dead-reckoning pose (``kinematics.motion_model``) kept for diagnostics. A reset of
some rows is one kernel too (the plant's reset and first frame, the estimator and task fields,
the observation), and so is the copy of the outputs the vector env's info hands out. Every stage
is tested equal to its numpy reference, and the fused step to the component path (``SimPlant`` +
filterpy ``Localizer``, tests/test_core.py).

Arrays (row i = robot i; read them, do not resize them; the env copies what it hands out):
``pose`` (N, 3) true pose [m, m, rad] world frame; ``x``, ``P`` EKF mean and covariance;
``ir`` (N, 6) measured distances [m] (NaN invalid); ``ir_true`` exact ones (inf = nothing
hit); ``ir_adc`` ADC sums; with ``diagnostics`` (default for N = 1) also ``odo``, the
dead-reckoning pose (without, it stays at the start pose), and the localizer's intermediates:
``expected`` distances from the prior (NaN where not cast: a sensor whose pairs all have an
invalid reading), the pair estimates and the fused fix; ``encoders`` (N, 3) increments
[counts]; ``collision`` (N,); ``route`` (N, M, 2) padded with NaN, ``count``, ``index`` (N,);
``obs`` (N, 17) float32; ``reward`` (N,); ``terms`` (N, 5) weighted terms in ``task.TERMS``
order; ``done`` (N,) terminated.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

import numba as _numba

from ..frames import RobotFrame
from ..localization.localizer import Estimate, LocalizerModel
from ..model import observation as obs_lib
from ..model.geometry import WallBatch
from ..model.kinematics import wheel_matrix_robot
from ..model.noise import draw_key
from ..model.plant import PlantParams, PlantState
from ..model.task import TERMS, TaskParams
from ..robot import RobotParams
from ..wallmap import WallMap
from . import localizer as lk
from .arena import arena as _arena
from .arena import bare as _bare
from .arena import record_arena, record_views
from .arena import rview1 as _r1
from .arena import rview2 as _r2
from .arena import rview3 as _r3
from .arena import view1 as _v1
from .arena import view2 as _v2
from .geometry import _cast_one, line_selection, prepared, readonly
from .observation import observation_row
from .plant import _plant_row, _readings_row, plant_consts
from .task import task_row
from .threads import pool, split, workers

__all__ = ["PARALLEL_MIN_ROBOTS", "SimCore"]

# From this many robots a step runs as one chunk of robots per core, in threads (the kernel
# releases the GIL; omni_env.engine.threads). numba's prange twin of the same loop ran a robot 1.6x
# slower than the serial kernel on one thread (its outlined loop body optimizes worse), so the
# chunks are the serial kernel itself.
PARALLEL_MIN_ROBOTS = 256


_MODE_WHEELS, _MODE_BODY = 0, 1


# The core's ~70 arrays live in four arenas (omni_env.engine.arena: one kernel argument each, numba's
# dispatch costs ~0.15 us per array argument): mutable float64 state, in this order (the kernel
# unpacks by position)
_F_STATE = ("pose", "wheel", "enc_rem", "t", "ir_delay", "refs", "ir", "ir_true", "x", "P", "odo",
            "reward", "terms", "prev_xy")
_I_STATE = ("seq", "encoders", "ir_adc", "count", "index")
# the localizer's intermediates: per robot when the core keeps diagnostics (the single env's
# last_estimate), else one record per thread that every robot of the thread reuses (a zero row
# stride: they stay in L1 and halve the memory a step streams)
_F_LOCAL = ("xp", "Pp", "delta", "Q", "origins", "angles", "expected", "pz", "pvar", "pcross",
            "fz", "fvar", "fcov")
_I_LOCAL = ("eline", "pline", "pacc")
_F_CONST = ("act_scale", "act_matrix", "inv_s", "mounts", "irc", "l_odo", "l_minv", "l_mounts",
            "sens", "geo", "par", "weights", "d_max", "low", "high", "scalars")
# scalars: vmax, dv_max, gain, dt, radius, metres_per_count, period, slip_std, tolerance,
# near_distance; int scalars (in the int constants): action mode, loop ticks, pose substeps,
# slide, terminate_on_collision, ADC normals per reading
_I_CONST = ("pidx", "iscalars")


def _f_state_impl(F, FL, FW):  # pragma: no cover - numba: the _F_STATE views, in that order
    return (_r2(F, FL, 0, FW), _r2(F, FL, 1, FW), _r2(F, FL, 2, FW), _r1(F, FL, 3, FW),
            _r2(F, FL, 4, FW), _r2(F, FL, 5, FW), _r2(F, FL, 6, FW), _r2(F, FL, 7, FW),
            _r2(F, FL, 8, FW), _r3(F, FL, 9, FW), _r2(F, FL, 10, FW), _r1(F, FL, 11, FW),
            _r2(F, FL, 12, FW), _r2(F, FL, 13, FW))


def _i_state_impl(I, IL, IW):  # pragma: no cover - numba: the _I_STATE views, in that order
    return (_r1(I, IL, 0, IW), _r2(I, IL, 1, IW), _r2(I, IL, 2, IW), _r1(I, IL, 3, IW),
            _r1(I, IL, 4, IW))


def _period_impl(r0, r1, actions, skip, F, FL, FW, L, LL, LW, I, IL, IW, J, JL, JW, C, CL, K,
                 KL, collision, done, obs, lines, sel, nsel, grp, c, lo, hi, idx, off, wl, wv,
                 route, scratch, slip, no_f, keys, has_slip, mode, gather, o_pose, o_x, o_P,
                 o_ir_true, o_ir, o_terms, o_index, o_collision):  # pragma: no cover - numba
    # every array the robots share, as views without a reference count: with one, each call of
    # a row function would count references on it from both threads (contended atomics)
    actions, skip, collision = _bare(actions), _bare(skip), _bare(collision)
    done, obs = _bare(done), _bare(obs)
    lines, sel, nsel, grp, c, lo = (_bare(lines), _bare(sel), _bare(nsel), _bare(grp), _bare(c),
                                    _bare(lo))
    hi, idx, off, wl, wv, route = (_bare(hi), _bare(idx), _bare(off), _bare(wl), _bare(wv),
                                   _bare(route))
    scratch, slip, keys, no_f = _bare(scratch), _bare(slip), _bare(keys), _bare(no_f)
    o_pose, o_x, o_P, o_ir_true = _bare(o_pose), _bare(o_x), _bare(o_P), _bare(o_ir_true)
    o_ir, o_terms, o_index, o_collision = (_bare(o_ir), _bare(o_terms), _bare(o_index),
                                           _bare(o_collision))
    # the views of the arenas (orders: _F_STATE, _F_LOCAL, _I_STATE, _I_LOCAL, _F_CONST,
    # _I_CONST); LW = JW = 0 gives the local fields a zero row stride (one record for all)
    pose, wheel, enc_rem, t, ir_delay, refs, ir, ir_true, x, P, odo, reward, terms, prev = \
        _f_state(F, FL, FW)
    xp, Pp, delta = _r2(L, LL, 0, LW), _r3(L, LL, 1, LW), _r2(L, LL, 2, LW)
    Q, origins, angles = _r3(L, LL, 3, LW), _r3(L, LL, 4, LW), _r2(L, LL, 5, LW)
    expected, pz, pvar = _r2(L, LL, 6, LW), _r3(L, LL, 7, LW), _r3(L, LL, 8, LW)
    pcross, fz, fvar, fcov = _r2(L, LL, 9, LW), _r2(L, LL, 10, LW), _r2(L, LL, 11, LW), \
        _r3(L, LL, 12, LW)
    seq, counts, ir_adc, count, index = _i_state(I, IL, IW)
    eline, pline, pacc = _r2(J, JL, 0, JW), _r2(J, JL, 1, JW), _r3(J, JL, 2, JW)
    act_scale, act_matrix, inv_s = _v1(C, CL, 0), _v2(C, CL, 1), _v2(C, CL, 2)
    mounts, irc, l_odo, l_minv = _v2(C, CL, 3), _v2(C, CL, 4), _v1(C, CL, 5), _v2(C, CL, 6)
    l_mounts, sens, geo, par = _v2(C, CL, 7), _v2(C, CL, 8), _v2(C, CL, 9), _v1(C, CL, 10)
    weights, d_max, low, high = _v1(C, CL, 11), _v1(C, CL, 12), _v1(C, CL, 13), _v1(C, CL, 14)
    sc = _v1(C, CL, 15)
    vmax, dv_max, gain, dt, radius = sc[0], sc[1], sc[2], sc[3], sc[4]
    mpc, period, slip_std, tolerance, near_distance = sc[5], sc[6], sc[7], sc[8], sc[9]
    pidx, isc = _v2(K, KL, 0), _v1(K, KL, 1)
    act_mode, ticks, substeps = isc[0], isc[1], isc[2]
    slide, term_on_collision, stride = isc[3] != 0, isc[4] != 0, isc[5]
    slip_key, adc_key = keys[0], keys[1]  # this period's noise keys (draw_key)
    l_dir = np.empty((l_mounts.shape[0], 2))  # the localizer's beam directions, robot frame
    for j in range(l_mounts.shape[0]):
        l_dir[j, 0], l_dir[j, 1] = np.cos(l_mounts[j, 2]), np.sin(l_mounts[j, 2])
    # the plant row's argument groups (sim_plant._plant_row_impl): motion, cast, no latency
    p_state = (pose, wheel, enc_rem, seq, t, ir_delay)
    p_flags = (True, True, False, has_slip, mode)
    p_noise = (slip, slip_key, slip_std, adc_key, stride)
    p_motor = (ticks, vmax, dv_max, gain, dt, inv_s, substeps, radius, slide, mpc, period)
    p_walls = (lines, sel, nsel, grp, c, lo, hi, idx, off)
    p_out = (counts, ir_true, ir_adc, ir, collision)
    bad = 0
    for r in range(r0, r1):
        if skip[r]:  # not advanced this period (reset before the call, SimCore.step)
            continue
        # the action: clipped to [-1, 1], scaled (env.action_to_wheels)
        a0 = min(max(actions[r, 0], -1.0), 1.0)
        a1 = min(max(actions[r, 1], -1.0), 1.0)
        a2 = min(max(actions[r, 2], -1.0), 1.0)
        if act_mode == _MODE_WHEELS:
            refs[r, 0] = a0 * act_scale[0]
            refs[r, 1] = a1 * act_scale[1]
            refs[r, 2] = a2 * act_scale[2]
        else:  # body velocities -> rim speeds (eq. 13), scaled down together (clip_wheels)
            b0, b1, b2 = a0 * act_scale[0], a1 * act_scale[1], a2 * act_scale[2]
            peak = 0.0
            for j in range(3):
                refs[r, j] = b0 * act_matrix[j, 0] + b1 * act_matrix[j, 1] + b2 * act_matrix[j, 2]
                peak = max(peak, abs(refs[r, j]))
            if peak > vmax:
                scale = vmax / max(peak, 1e-300)
                for j in range(3):
                    refs[r, j] = refs[r, j] * scale
        prev[r, 0], prev[r, 1] = pose[r, 0], pose[r, 1]
        _plant_row(r, p_state, refs, p_flags, p_noise, p_motor, p_walls, scratch, mounts, irc,
                   p_out)
    # second pass: the localizer, task and observation (two loops over the chunk ran 3-4 %
    # faster than one loop with both bodies in alternating benchmark runs: smaller loop bodies)
    outs = (o_pose, o_x, o_P, o_ir_true, o_ir, o_terms, o_index, o_collision)
    for r in range(r0, r1):
        if skip[r]:
            if gather:
                _gather_row(r, pose, x, P, ir_true, ir, terms, index, collision, outs)
            continue
        g = grp[r]
        px, py = prev[r, 0], prev[r, 1]
        cn, sn = lk._predict_row(r, x, P, counts, l_odo, l_minv, l_mounts, xp, Pp, delta, Q,
                                 no_f, origins, angles)  # cos, sin of the predicted heading
        # expected readings from the prior (eq. 6-8), for the sensors of the pairs whose two
        # readings are valid: a pair with an invalid reading is rejected whatever it expects
        need = 0
        for p in range(pidx.shape[1]):
            a, b = pidx[0, p], pidx[1, p]
            if np.isfinite(ir[r, a]) and np.isfinite(ir[r, b]):
                need |= (1 << a) | (1 << b)
        for j in range(l_mounts.shape[0]):
            if not (need >> j) & 1:
                expected[r, j] = np.nan  # not cast
                eline[r, j] = -1
                continue
            ux = cn * l_dir[j, 0] - sn * l_dir[j, 1]  # (cos, sin)(angles[r, j]), angle sum
            uy = sn * l_dir[j, 0] + cn * l_dir[j, 1]
            best, bi = _cast_one(origins[r, j, 0], origins[r, j, 1], ux, uy, c, lo, hi, idx,
                                 off, g)
            expected[r, j] = best if bi >= 0 else np.inf
            eline[r, j] = bi
        bad += lk._absolute_row(r, xp, Pp, ir, expected, eline, wl, wv, sens, pidx, geo, par,
                                True, pz, pvar, pacc, pline, pcross, fz, fvar, fcov, x, P)
        if LW != 0:  # with diagnostics: dead reckoning alone (kinematics.motion_model)
            mid = odo[r, 2] + 0.5 * delta[r, 2]
            cm, sm = np.cos(mid), np.sin(mid)
            odo[r, 0] = odo[r, 0] + cm * delta[r, 0] - sm * delta[r, 1]
            odo[r, 1] = odo[r, 1] + sm * delta[r, 0] + cm * delta[r, 1]
            odo[r, 2] = lk._wrap(odo[r, 2] + delta[r, 2])
        task_row(r, px, py, pose, route, count, index, tolerance, collision, ir_true, weights,
                 near_distance, term_on_collision, terms, reward, done)
        observation_row(r, x, P, ir, d_max, route, count, index, low, high, obs)
        if gather:  # the info's fresh copies while the robot's records are in cache
            _gather_row(r, pose, x, P, ir_true, ir, terms, index, collision, outs)
    return bad


def _reset_impl(rows, poses, F, FL, FW, L, LL, LW, I, IL, IW, J, JL, JW, C, CL, K, KL, collision,
                done, obs, grp, c, lo, hi, idx, off, route, init_cov, adc_key,
                mode):  # pragma: no cover - numba
    # SimCore.reset_rows for robots rows[k] at poses[k]: sim_plant.reset_rows, then sense (the
    # first frame's ADC on the distances just cast; its noise numbers the robots by k), the
    # estimator and task fields, the observation. Views as in _period_impl.
    pose, wheel, enc_rem, t, ir_delay, _, ir, ir_true, x, P, odo, reward, terms, _ = \
        _f_state(F, FL, FW)
    expected, pz, pvar = _r2(L, LL, 6, LW), _r3(L, LL, 7, LW), _r3(L, LL, 8, LW)
    fz, fvar = _r2(L, LL, 10, LW), _r2(L, LL, 11, LW)
    seq, counts, ir_adc, count, index = _i_state(I, IL, IW)
    pacc = _r3(J, JL, 2, JW)
    mounts, irc = _v2(C, CL, 3), _v2(C, CL, 4)
    d_max, low, high = _v1(C, CL, 12), _v1(C, CL, 13), _v1(C, CL, 14)
    stride = _v1(K, KL, 1)[5]
    ns = mounts.shape[0]
    cast = (c, lo, hi, idx, off)
    for k in range(rows.shape[0]):
        r = rows[k]
        for j in range(3):
            pose[r, j] = poses[k, j]
            wheel[r, j] = 0.0
            enc_rem[r, j] = 0.0
        t[r] = 0.0
        seq[r] = 0
        # the first frame: cast at the pose, the ADC on those distances (no latency)
        _readings_row(r, grp[r], pose, mounts, irc, cast, True, False, mode, adc_key, stride,
                      (k - r) * ns * stride, ir_true, ir_delay, ir_adc, ir)
        for j in range(ns):
            ir_delay[r, j] = ir_true[r, j]  # the first frame reads what reset cast
        for j in range(3):
            counts[r, j] = 0
        collision[r] = False
        th = lk._wrap(poses[k, 2])
        for q in range(2):
            x[r, q] = odo[r, q] = poses[k, q]
        x[r, 2] = odo[r, 2] = th
        for a in range(3):
            for b in range(3):
                P[r, a, b] = init_cov[a, b]
        index[r] = 0
        if LW != 0:  # diagnostics: no absolute fix yet
            for q in range(3):
                fz[r, q] = np.nan
                fvar[r, q] = np.inf
            for p in range(pz.shape[1]):
                for q in range(3):
                    pz[r, p, q] = np.nan
                    pvar[r, p, q] = np.inf
                pacc[r, p, 0] = pacc[r, p, 1] = 0
            for j in range(ns):
                expected[r, j] = np.inf
        reward[r] = 0.0
        for q in range(terms.shape[1]):
            terms[r, q] = 0.0
        done[r] = False
        observation_row(r, x, P, ir, d_max, route, count, index, low, high, obs)


def _gather_row_impl(r, pose, x, P, ir_true, ir, terms, index, collision,
                     outs):  # pragma: no cover - numba
    # robot r's outputs into the fresh arrays outs (SimCore.outputs); ir: NaN (invalid) as inf
    o_pose, o_x, o_P, o_ir_true, o_ir, o_terms, o_index, o_collision = outs
    for j in range(3):
        o_pose[r, j] = pose[r, j]
        o_x[r, j] = x[r, j]
        for k in range(3):
            o_P[r, j, k] = P[r, j, k]
    for j in range(ir.shape[1]):
        o_ir_true[r, j] = ir_true[r, j]
        v = ir[r, j]
        o_ir[r, j] = np.inf if np.isnan(v) else v
    for j in range(terms.shape[1]):
        o_terms[j, r] = terms[r, j]
    o_index[r] = index[r]
    o_collision[r] = collision[r]


def _gather_impl(r0, r1, pose, x, P, ir_true, ir, terms, index, collision, o_pose, o_x, o_P,
                 o_ir_true, o_ir, o_terms, o_index, o_collision):  # pragma: no cover - numba
    # fresh contiguous copies of robots r0..r1-1's outputs, one pass over their records (numpy
    # copies of the strided arena views cost ~4 x as much)
    outs = (o_pose, o_x, o_P, o_ir_true, o_ir, o_terms, o_index, o_collision)
    for r in range(r0, r1):
        _gather_row(r, pose, x, P, ir_true, ir, terms, index, collision, outs)


_f_state = _numba.njit(cache=True, inline="always")(_f_state_impl)
_i_state = _numba.njit(cache=True, inline="always")(_i_state_impl)
_gather_row = _numba.njit(cache=True, inline="always")(_gather_row_impl)
_period = _numba.njit(cache=True, nogil=True, error_model="numpy")(_period_impl)
_gather = _numba.njit(cache=True, nogil=True, error_model="numpy")(_gather_impl)
_reset = _numba.njit(cache=True, error_model="numpy")(_reset_impl)


@dataclasses.dataclass(frozen=True, eq=False)
class _Walls:
    """A wall set prepared for the kernel (plant sweep selection, cast sets, localizer lines)."""

    walls: WallMap | WallBatch
    sweep: tuple[np.ndarray, np.ndarray, np.ndarray]  # lines, sel, nsel
    cast: tuple[np.ndarray, ...]  # c, lo, hi, idx, off
    lines: np.ndarray  # (B, L, 4)
    visible: np.ndarray  # (B, L)
    groups: np.ndarray  # (N,) wall group of each robot

    @classmethod
    def prepare(cls, walls: WallMap | WallBatch, n: int) -> _Walls:
        if isinstance(walls, WallBatch):
            if walls.n_envs != n:
                raise ValueError(f"a WallBatch of {walls.n_envs} maps for {n} robots")
            wl, wv, groups = walls.lines, walls.visible_from_low, np.arange(n, dtype=np.int64)
        else:
            wl, wv = walls.lines[None], walls.visible_from_low[None]
            groups = np.zeros(n, dtype=np.int64)
        return cls(walls, line_selection(walls), prepared(walls),
                   readonly(np.ascontiguousarray(wl)), readonly(np.ascontiguousarray(wv)), groups)


class SimCore:
    """N simulated robots with their EKFs and routes, stepped by one fused numba kernel.

    Args:
        n: number of robots N.
        robot: robot parameters (motors, wheels, sensors).
        task: reward weights and waypoint tolerance.
        action_mode: "wheels" (rim speeds, ``a * max_speed`` [m/s]) or "body" (robot-frame
            ``(vx, vy, w) = a * (max_speed, max_speed, max_speed / L)``, eq. 13, scaled down
            together when a wheel would exceed the limit).
        sensor_noise, slip: switch the IR noise / wheel slip off (``step``'s generators are then
            not drawn from).
        diagnostics: keep every robot's localizer intermediates (``expected``, the pair
            estimates, the fused fix: ``estimate(i)``); default only for N = 1.

    ``set_walls`` before the first ``reset_rows``; ``step`` advances every robot one period.
    """

    def __init__(
        self,
        n: int,
        robot: RobotParams,
        task: TaskParams,
        action_mode: str = "wheels",
        sensor_noise: bool = True,
        slip: bool = True,
        diagnostics: bool | None = None,
    ) -> None:
        if action_mode not in ("wheels", "body"):
            raise ValueError(f"action_mode must be 'wheels' or 'body', got {action_mode!r}")
        self.n = n = int(n)
        self.robot = robot
        self.task = task
        self.action_mode = action_mode
        self.sensor_noise = bool(sensor_noise)
        self.params = p = PlantParams.from_robot(robot)
        self.slipping = bool(slip) and p.slip_std > 0.0
        self.model = LocalizerModel.from_robot(robot)
        self.kconsts = lk.KernelConsts.from_model(self.model)
        ns, npair = p.n_sensors, self.model.geometry.n_pairs
        w = robot.wheels
        if action_mode == "wheels":
            self._act = (_MODE_WHEELS, np.full(3, float(w.max_speed)), np.eye(3))
        else:
            self._act = (_MODE_BODY,
                         np.array([w.max_speed, w.max_speed, w.max_speed / w.center_dist]),
                         np.ascontiguousarray(wheel_matrix_robot(w.angles_array, w.center_dist)))
        self.d_max = np.array([s.d_max for s in robot.sensors], dtype=np.float64)
        low, high = obs_lib.observation_bounds(self.d_max)
        self._low, self._high = low.astype(np.float64), high.astype(np.float64)
        self._weights = np.array([task.weights[k] for k in TERMS])
        shapes = {  # one robot's part of each field (the arenas add the leading N)
            "pose": (3,), "wheel": (3,), "enc_rem": (3,), "t": (), "ir_delay": (ns,),
            "refs": (3,), "ir": (ns,), "ir_true": (ns,), "x": (3,), "P": (3, 3),
            "odo": (3,), "xp": (3,), "Pp": (3, 3), "delta": (3,), "Q": (3, 3),
            "origins": (ns, 2), "angles": (ns,), "expected": (ns,), "pz": (npair, 3),
            "pvar": (npair, 3), "pcross": (npair,), "fz": (3,), "fvar": (3,),
            "fcov": (3, 3), "reward": (), "terms": (len(TERMS),), "prev_xy": (2,),
            "seq": (), "encoders": (3,), "ir_adc": (ns,), "eline": (ns,),
            "pline": (npair,), "pacc": (npair, 2), "count": (), "index": (),
        }
        # robot-major records: one robot's state is contiguous (arena.record_arena)
        self._F, self._FL, self._FW, _ = record_arena(np.float64, n,
                                                      [(k, shapes[k]) for k in _F_STATE])
        self._I, self._IL, self._IW, _ = record_arena(np.int64, n,
                                                      [(k, shapes[k]) for k in _I_STATE])
        # the localizer's intermediates: per robot with diagnostics, else one record per thread
        self.diagnostics = n == 1 if diagnostics is None else bool(diagnostics)
        rows = n if self.diagnostics else 1
        self._locals = []
        for _ in range(1 if self.diagnostics else workers()):
            fl = record_arena(np.float64, rows, [(k, shapes[k]) for k in _F_LOCAL])
            il = record_arena(np.int64, rows, [(k, shapes[k]) for k in _I_LOCAL])
            fl[1][:, 1], il[1][:, 1] = n, n  # the kernel's views span all N robots
            width = (fl[2], il[2]) if self.diagnostics else (0, 0)
            self._locals.append((fl[0], fl[1], width[0], il[0], il[1], width[1]))
        self._bind_views()
        self.ir_delay[:] = np.inf
        self.P[:] = self.model.init_cov
        self.ir[:], self.ir_true[:] = np.nan, np.inf
        self.count[:] = 1
        if self.diagnostics:
            self.expected[:], self.eline[:], self.pline[:] = np.inf, -1, -1
            self.pz[:], self.pvar[:], self.fz[:], self.fvar[:] = np.nan, np.inf, np.nan, np.inf
        z = np.zeros
        self.collision = z(n, dtype=bool)
        self.done = z(n, dtype=bool)
        self.obs = z((n, obs_lib.OBS_DIM), dtype=np.float32)
        self.route = np.full((n, 1, 2), np.nan)
        vmax, dv_max, gain, dt, inv_s, mounts, irc, s_max = plant_consts(p)
        k = self.kconsts
        mode_code, scale, matrix = self._act
        t = self.task
        consts = {
            "act_scale": scale, "act_matrix": matrix, "inv_s": inv_s, "mounts": mounts,
            "irc": irc, "l_odo": k.odo, "l_minv": k.inv_wheel, "l_mounts": k.mounts,
            "sens": k.sens, "geo": k.geo, "par": k.par, "weights": self._weights,
            "d_max": self.d_max, "low": self._low, "high": self._high,
            "scalars": np.array([vmax, dv_max, gain, dt, p.body_radius, p.metres_per_count,
                                 p.period, p.slip_std, t.waypoint_tolerance, t.near_distance]),
        }
        self._C, self._CL, cv = _arena(np.float64, [(k_, np.shape(consts[k_]))
                                                    for k_ in _F_CONST])
        for name, view in cv.items():
            view[...] = consts[name]
        iconsts = {"pidx": k.pidx, "iscalars": np.array([
            mode_code, p.loop_steps, p.pose_substeps, int(p.slide),
            int(t.terminate_on_collision), 1 if p.fast_adc else s_max])}
        self._K, self._KL, kv = _arena(np.int64, [(k_, np.shape(iconsts[k_]))
                                                  for k_ in _I_CONST])
        for name, view in kv.items():
            view[...] = iconsts[name]
        self._slip = (np.empty((p.loop_steps, n, 3)) if self.slipping else np.ones((1, 1, 3)))
        self._walls: _Walls | None = None
        self._chunk_cache: tuple | None = None
        self._scratch = z((n, 1), dtype=np.int64)
        self._keys = np.zeros(2, dtype=np.uint64)  # slip, ADC keys of the period
        self._no_skip = z(n, dtype=bool)  # step's default: every robot advances
        self._no_outputs = self._new_outputs(0)  # step without gather: nothing to fill
        self._pending: dict[str, np.ndarray] | None = None  # filled by step(gather=True)
        self._noise_mode = 2 if p.fast_adc else 1  # _adc_one: exact or one-normal ADC noise

    # -- setup --------------------------------------------------------------------------------
    @property
    def walls(self) -> WallMap | WallBatch | None:
        return None if self._walls is None else self._walls.walls

    def set_walls(self, walls: WallMap | WallBatch) -> None:
        """The walls of every robot: one ``WallMap`` for all or a ``WallBatch`` of N maps."""
        if self._walls is not None and self._walls.walls is walls:
            return
        self._walls = _Walls.prepare(walls, self.n)
        n_lines = max(self._walls.sweep[0].shape[1], 1)
        if self._scratch.shape[1] < n_lines:
            self._scratch = np.zeros((self.n, n_lines), dtype=np.int64)

    def set_routes(self, rows: np.ndarray, routes: list[np.ndarray]) -> None:
        """Routes (k_i, 2) [m] of robots ``rows``; the padding grows and shrinks as needed."""
        lens = [len(r) for r in routes]
        if min(lens, default=1) < 1:
            raise ValueError("the route must have at least one waypoint")
        m = max(lens, default=1)
        if m < self.route.shape[1]:  # shrink to the longest route still in use
            others = np.ones(self.n, dtype=bool)
            others[rows] = False
            m = max(m, int(self.count[others].max(initial=1)))
        if m != self.route.shape[1]:
            keep = min(m, self.route.shape[1])
            route = np.full((self.n, m, 2), np.nan)
            route[:, :keep] = self.route[:, :keep]
            self.route = route
        if len(routes) and all(r is routes[0] for r in routes):  # one route for all rows
            padded = np.full((m, 2), np.nan)
            padded[: len(routes[0])] = routes[0]
            self.route[rows] = padded
            self.count[rows] = len(routes[0])
            return
        for i, r in zip(rows, routes):
            self.route[i] = np.nan
            self.route[i, : len(r)] = r
            self.count[i] = len(r)

    # -- episodes -----------------------------------------------------------------------------
    def reset_rows(
        self, rows: np.ndarray, poses: np.ndarray, sensor_rng: np.random.Generator | None
    ) -> None:
        """Start robots ``rows`` at ``poses`` (k, 3): at rest, EKF at the pose with the initial
        covariance, route index 0, the first frame's readings (noise from ``sensor_rng``) and
        observation. Routes are set before (``set_routes``)."""
        if self._walls is None:
            raise RuntimeError("set_walls before reset_rows")
        self._pending = None  # the step's outputs are out of date
        # writable copies: a read-only argument would compile the kernel a second time
        rows = np.array(rows, dtype=np.int64)
        poses = np.array(poses, dtype=np.float64, order="C").reshape(len(rows), 3)
        if len(rows) == 0:
            return
        if rows.min() < 0 or rows.max() >= self.n:
            raise IndexError(f"reset rows must be in [0, {self.n}), got {rows.min()}..{rows.max()}")
        mode, key = 0, np.uint64(0)
        if self.sensor_noise and sensor_rng is not None:  # sense's one key for the readings
            mode, key = self._noise_mode, draw_key(sensor_rng)
        w = self._walls
        fl, fll, flw, il, ill, ilw = self._locals[0]
        _reset(rows, poses, self._F, self._FL, self._FW, fl, fll, flw, self._I, self._IL,
               self._IW, il, ill, ilw, self._C, self._CL, self._K, self._KL, self.collision,
               self.done, self.obs, w.groups, *w.cast, self.route, self.model.init_cov, key,
               mode)

    def step(
        self,
        actions: np.ndarray,
        slip_rng: np.random.Generator | None,
        sensor_rng: np.random.Generator | None,
        skip: np.ndarray | None = None,
        gather: bool = False,
    ) -> None:
        """Advance every robot one period with ``actions`` (N, 3) in [-1, 1] (clipped; the
        caller checks they are finite). Noise keys: slip first, then the ADC (as
        ``plant_step_batch``). ``skip`` (N,) bool: robots left as they are (the vector env's
        envs that were just reset: their episode starts with this step's outputs); a robot's
        noise does not depend on which others run. ``gather``: the kernel also fills the fresh
        arrays the next :meth:`outputs` returns, each robot's while its records are in cache
        (unless ``reset_rows`` runs in between)."""
        if skip is None:
            skip = self._no_skip
        elif skip.shape != (self.n,) or skip.dtype != np.bool_:
            raise ValueError(f"skip must be a bool array of shape ({self.n},), got "
                             f"{skip.dtype} {skip.shape}")
        keys = self._keys
        has_slip = self.slipping and slip_rng is not None
        if has_slip:  # draw_key, into the keys array (one kernel argument)
            keys[0] = slip_rng.bit_generator.random_raw()
        mode = 0
        if self.sensor_noise and sensor_rng is not None:
            keys[1] = sensor_rng.bit_generator.random_raw()
            mode = self._noise_mode
        self._pending = None
        out = self._new_outputs() if gather else self._no_outputs
        tail = (has_slip, mode, gather, *out.values())
        chunks = self._chunks()
        if len(chunks) > 1:
            futures = [pool().submit(_period, r0, r1, actions, skip, *static, *tail)
                       for r0, r1, static in chunks[1:]]
            r0, r1, static = chunks[0]
            bad = _period(r0, r1, actions, skip, *static, *tail)  # in this thread
            bad += sum(f.result() for f in futures)
        else:
            r0, r1, static = chunks[0]
            bad = _period(r0, r1, actions, skip, *static, *tail)
        if bad:
            raise ValueError(
                "variances must be positive (inf for a rejected estimate), got <= 0 or NaN"
            )
        if gather:
            self._pending = out

    def _chunks(self) -> list[tuple[int, int, tuple]]:
        """(first robot, end, the kernel's other arguments) per chunk: one chunk, or one per
        thread from PARALLEL_MIN_ROBOTS robots (each with its own local records without
        diagnostics). Cached; rebuilt when the route array, the walls or the threads change."""
        w = self._walls
        ranges = split(self.n, PARALLEL_MIN_ROBOTS,
                       None if self.diagnostics else len(self._locals))
        cached = self._chunk_cache
        if cached is not None:  # the objects the arguments are made of, and the ranges
            route, walls, scratch, key = cached[0]
            if (route is self.route and walls is w and scratch is self._scratch
                    and key == ranges):
                return cached[1]
        chunks = []
        for i, (r0, r1) in enumerate(ranges):
            fl, fll, flw, il, ill, ilw = self._locals[0 if self.diagnostics else i]
            static = (self._F, self._FL, self._FW, fl, fll, flw, self._I, self._IL, self._IW,
                      il, ill, ilw, self._C, self._CL, self._K, self._KL, self.collision,
                      self.done, self.obs, *w.sweep, w.groups, *w.cast, w.lines, w.visible,
                      self.route, self._scratch, self._slip, _NO_F, self._keys)
            chunks.append((r0, r1, static))
        self._chunk_cache = ((self.route, w, self._scratch, ranges), chunks)
        return chunks

    def _bind_views(self) -> None:
        """The named arrays of the module docstring: views into the state arenas."""
        named = {**record_views(self._F, self._FL, self._FW, _F_STATE),
                 **record_views(self._I, self._IL, self._IW, _I_STATE)}
        if self.diagnostics:
            fl, fll, flw, il, ill, ilw = self._locals[0]
            named.update(record_views(fl, fll, flw, _F_LOCAL))
            named.update(record_views(il, ill, ilw, _I_LOCAL))
        for name, view in named.items():
            setattr(self, name, view)
        self.state = PlantState(pose=self.pose, wheel=self.wheel, enc_rem=self.enc_rem,
                                t=self.t, seq=self.seq, ir_delay=self.ir_delay)

    # -- views for one robot (fresh objects) ----------------------------------------------------
    def frame(self, i: int = 0) -> RobotFrame:
        """Robot i's last RobotFrame (what the real robot would have sent), fresh arrays."""
        st = self.state
        return RobotFrame(t=float(st.t[i]), seq=int(st.seq[i]),
                          encoders=self.encoders[i].copy(), ir_adc=self.ir_adc[i].copy(),
                          ir=self.ir[i].copy(), collision=bool(self.collision[i]),
                          true_pose=st.pose[i].copy())

    def estimate(self, i: int = 0) -> Estimate:
        """Robot i's last localizer output (after a reset: the start, no absolute fix); needs
        ``diagnostics``."""
        if not self.diagnostics:
            raise RuntimeError("SimCore(diagnostics=False) keeps no per-robot localizer output")
        return Estimate(pose=self.x[i].copy(), cov=self.P[i].copy(), abs_pose=self.fz[i].copy(),
                        abs_var=self.fvar[i].copy(), pair_accept=self.pacc[i].astype(bool),
                        odometry=self.odo[i].copy(), pair_pose=self.pz[i].copy(),
                        pair_var=self.pvar[i].copy(), expected=self.expected[i].copy())

    def outputs(self) -> dict[str, np.ndarray]:
        """Fresh contiguous copies of every robot's outputs (the vector env's info): ``pose``,
        ``x`` (N, 3), ``P`` (N, 3, 3), ``ir_true``, ``ir`` (N, n) with invalid readings as inf,
        ``terms`` (5, N) (one row per term), ``index``, ``collision`` (N,), ``route``. The arrays
        a ``step(gather=True)`` filled, once; else copied now."""
        out, self._pending = self._pending, None
        if out is None:  # not filled by step(gather=True): copy them now
            out = self._new_outputs()
            arrays = (self.pose, self.x, self.P, self.ir_true, self.ir, self.terms, self.index,
                      self.collision, *out.values())
            chunks = self._chunks()  # the step's ranges of robots, one per thread
            futures = [pool().submit(_gather, r0, r1, *arrays) for r0, r1, _ in chunks[1:]]
            _gather(chunks[0][0], chunks[0][1], *arrays)  # the first range in this thread
            for f in futures:
                f.result()
        out["route"] = self.route.copy()
        return out

    def _new_outputs(self, n: int | None = None) -> dict[str, np.ndarray]:
        """Uninitialized output arrays for n robots (default N), in the kernels' order."""
        n = self.n if n is None else n
        ns = self.ir.shape[1]
        return {"pose": np.empty((n, 3)), "x": np.empty((n, 3)), "P": np.empty((n, 3, 3)),
                "ir_true": np.empty((n, ns)), "ir": np.empty((n, ns)),
                "terms": np.empty((self.terms.shape[1], n)),
                "index": np.empty(n, dtype=self.index.dtype),
                "collision": np.empty(n, dtype=bool)}

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for name in (*_F_STATE, *_I_STATE, "state"):  # views: rebuilt on the unpickled arenas
            del state[name]
        for name in (*_F_LOCAL, *_I_LOCAL):
            state.pop(name, None)
        state["_chunk_cache"] = None  # holds the arrays themselves: rebuilt after unpickling
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._bind_views()
        if self._walls is not None:  # unpickled arrays are writable: read-only again, or the
            self._walls = _Walls.prepare(self._walls.walls, self.n)  # kernel compiles anew


_NO_F = np.empty((0, 3, 3))  # _predict_row: do not store F
