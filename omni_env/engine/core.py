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

The stages are the row functions of the engine's modules, inlined (``plant._plant_row``,
``localizer._predict_row`` / ``_absolute_row``, ``geometry._cast_one``, ``task.task_row``,
``observation.observation_row``). This module codes three things itself: the action scaling
(eq. 13 in body mode, ``model.action`` / ``env.action_to_wheels``), the choice of the sensors
whose expected readings are cast (those of pairs with two valid readings) and the
dead-reckoning pose kept for diagnostics (``model.kinematics.motion_model``). A reset of some
rows is one kernel too (the plant's reset and first frame, the estimator and task fields, the
observation), and so is the copy of the outputs the vector env's info hands out. The kernels
read the per-robot records of ``engine.schema`` by field name. The fused step is tested equal
to the numba-free model tier (``SimPlant`` + the filterpy ``Localizer`` + ``model.task`` and
``model.observation``, tests/test_core.py).

Arrays (row i = robot i; read them, do not resize them; the env copies what it hands out):
``pose`` (N, 3) true pose [m, m, rad] world frame; ``x``, ``P`` EKF mean and covariance;
``ir`` (N, n) measured distances [m] (NaN invalid); ``ir_true`` exact ones (inf = nothing
hit); ``ir_adc`` ADC sums; with ``diagnostics`` (default for N = 1) also ``odo``, the
dead-reckoning pose (without, it stays at the start pose), and the localizer's intermediates:
``expected`` distances from the prior (NaN where not cast: a sensor whose pairs all have an
invalid reading), the pair estimates and the fused fix; ``encoders`` (N, 3) increments
[counts]; ``collision`` (N,); ``route`` (N, M, 2) padded with NaN, ``count``, ``index`` (N,);
``clearance`` (N,) the true body's clearance [m] (body edge to the nearest wall, negative:
overlap); ``obs`` (N, 11 + n) float32; ``reward`` (N,); ``terms`` (N, 7) weighted terms in
``model.task.TERMS`` order; ``done`` (N,) terminated.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
from collections.abc import Iterator
from typing import Any

import numba
import numpy as np

from ..frames import RobotFrame
from ..localization.localizer import Estimate, LocalizerConfig, LocalizerModel
from ..model import observation as obs_lib
from ..model.geometry import WallBatch
from ..model.noise import draw_key
from ..model.plant import PlantParams, PlantState
from ..model.task import TaskParams
from ..robot import RobotParams
from ..wallmap import WallMap
from . import localizer as lk
from . import schema
from .arena import bare as _bare
from .arena import repeat_row
from .geometry import _cast_one, _nearest2, line_selection, prepared, readonly
from .observation import observation_row
from .plant import _plant_row, _readings_row
from .task import task_row
from .threads import pool, split, workers

__all__ = ["PARALLEL_MIN_ROBOTS", "SimCore"]

# From this many robots a step runs as one chunk of robots per core, in threads (the kernel
# releases the GIL; engine.threads). numba's prange twin of the same loop ran a robot 1.6x
# slower than the serial kernel on one thread (its outlined loop body optimizes worse), so the
# chunks are the serial kernel itself.
PARALLEL_MIN_ROBOTS = 256


def _locals_impl(L, n):  # pragma: no cover - numba
    # the LOCAL record views for n robots: L's own rows (one per robot, with diagnostics) or
    # its one record repeated (a zero row stride: the thread's robots reuse it, it stays in L1)
    if L.shape[0] == n:
        return (_bare(L.xp), _bare(L.Pp), _bare(L.delta), _bare(L.Q), _bare(L.origins),
                _bare(L.angles), _bare(L.expected), _bare(L.eline), _bare(L.pz), _bare(L.pvar),
                _bare(L.pcross), _bare(L.pline), _bare(L.pacc), _bare(L.fz), _bare(L.fvar),
                _bare(L.fcov))
    return (repeat_row(L.xp, n), repeat_row(L.Pp, n), repeat_row(L.delta, n),
            repeat_row(L.Q, n), repeat_row(L.origins, n), repeat_row(L.angles, n),
            repeat_row(L.expected, n), repeat_row(L.eline, n), repeat_row(L.pz, n),
            repeat_row(L.pvar, n), repeat_row(L.pcross, n), repeat_row(L.pline, n),
            repeat_row(L.pacc, n), repeat_row(L.fz, n), repeat_row(L.fvar, n),
            repeat_row(L.fcov, n))


def _period_impl(r0, r1, actions, skip, S, L, PP, NP, T, collision, done, obs, lines, sel, nsel,
                 c, lo, hi, idx, off, wl, wv, route, scratch, slip, keys, has_slip, noisy,
                 faults, gather, outs):  # pragma: no cover - numba
    # One period of robots r0..r1-1. S: STATE records (N,), L: LOCAL, PP / NP: the PLANT and
    # NOMINAL tables, T: the TASK record (engine.schema). Every array the robots share is
    # viewed without a reference count: with one, each inlined row would count references on
    # it from both threads (contended atomics).
    n = S.shape[0]
    actions, skip, collision = _bare(actions), _bare(skip), _bare(collision)
    done, obs, route, scratch, slip = _bare(done), _bare(obs), _bare(route), _bare(scratch), \
        _bare(slip)
    lines, sel, nsel, c, lo = _bare(lines), _bare(sel), _bare(nsel), _bare(c), _bare(lo)
    hi, idx, off, wl, wv, keys = _bare(hi), _bare(idx), _bare(off), _bare(wl), _bare(wv), \
        _bare(keys)
    outs = _bare_outs(outs)
    pose, wheel, enc_rem, t, seq = _bare(S.pose), _bare(S.wheel), _bare(S.enc_rem), \
        _bare(S.t), _bare(S.seq)
    refs, counts, ir_true, ir_delay = _bare(S.refs), _bare(S.encoders), _bare(S.ir_true), \
        _bare(S.ir_delay)
    ir_adc, ir, prev, x, P = _bare(S.ir_adc), _bare(S.ir), _bare(S.prev_xy), _bare(S.x), \
        _bare(S.P)
    odo, count, index, reward, terms = _bare(S.odo), _bare(S.count), _bare(S.index), \
        _bare(S.reward), _bare(S.terms)
    grp, prow, nrow = _bare(S.group), _bare(S.plant), _bare(S.nominal)
    odo_steps, shift = _bare(S.odo_steps), _bare(S.shift)
    kap, Pxk, Pkk = _bare(S.kappa), _bare(S.P_xk), _bare(S.P_kk)
    (xp, Pp, delta, Q, origins, angles, expected, eline, pz, pvar, pcross, pline, pacc, fz,
     fvar, fcov) = _locals(L, n)
    # the records hold up to the layout's capacity of sensors and pairs (schema.capacity);
    # every robot of a core has the robot's own counts: the views are cut to them once
    ns, npair = PP[0].n_sensors, NP[0].n_pairs
    ir_true, ir_delay, ir_adc, ir = ir_true[:, :ns], ir_delay[:, :ns], ir_adc[:, :ns], ir[:, :ns]
    origins, angles, expected, eline = origins[:, :ns], angles[:, :ns], expected[:, :ns], \
        eline[:, :ns]
    pz, pvar, pcross, pline, pacc = pz[:, :npair], pvar[:, :npair], pcross[:, :npair], \
        pline[:, :npair], pacc[:, :npair]
    diagnostics = L.shape[0] == n
    tk = T[0]
    weights, low, high = tk.weights, tk.obs_low, tk.obs_high
    body = tk.action_mode == 1
    tolerance, near_distance, clear_margin = tk.tolerance, tk.near_distance, tk.clear_margin
    loc_scale = tk.loc_scale  # [m] the ``loc`` term's cap (EKF position error)
    term_on_collision = tk.terminate_on_collision != 0
    slip_key, adc_key, fault_key = keys[0], keys[1], keys[2]  # the period's keys (draw_key)
    p_state = (pose, wheel, enc_rem, seq, t, ir_delay, _bare(S.pose_hist))
    p_noise = (slip, slip_key, adc_key, fault_key, noisy and faults)
    p_walls = (lines, sel, nsel, c, lo, hi, idx, off)
    clear = _bare(S.clearance)
    p_out = (counts, ir_true, ir_adc, ir, collision, clear)
    bad = 0
    for r in range(r0, r1):
        if skip[r]:  # not advanced this period (reset before the call, SimCore.step)
            continue
        pp, npp = PP[prow[r]], NP[nrow[r]]
        # the action: clipped to [-1, 1], scaled by the controller (the robot file's values)
        a0 = min(max(actions[r, 0], -1.0), 1.0)
        a1 = min(max(actions[r, 1], -1.0), 1.0)
        a2 = min(max(actions[r, 2], -1.0), 1.0)
        scale_a, mat = npp.act_scale, npp.act_matrix
        if not body:
            refs[r, 0] = a0 * scale_a[0]
            refs[r, 1] = a1 * scale_a[1]
            refs[r, 2] = a2 * scale_a[2]
        else:  # body velocities -> rim speeds (eq. 13), scaled down together (clip_wheels)
            b0, b1, b2 = a0 * scale_a[0], a1 * scale_a[1], a2 * scale_a[2]
            peak = 0.0
            for j in range(3):
                refs[r, j] = b0 * mat[j, 0] + b1 * mat[j, 1] + b2 * mat[j, 2]
                peak = max(peak, abs(refs[r, j]))
            vmax = npp.max_speed
            if peak > vmax:
                scale = vmax / max(peak, 1e-300)
                for j in range(3):
                    refs[r, j] = refs[r, j] * scale
        prev[r, 0], prev[r, 1] = pose[r, 0], pose[r, 1]
        mode = pp.adc_mode if noisy else 0
        _plant_row(r, grp[r], p_state, refs, has_slip, mode, p_noise, pp, p_walls, scratch[r],
                   p_out)
    # second pass: the localizer, task and observation (two loops over the chunk ran 3-4 %
    # faster than one loop with both bodies in alternating benchmark runs: smaller loop bodies)
    for r in range(r0, r1):
        if skip[r]:
            if gather:
                _gather_row(r, pose, x, P, ir_true, ir, terms, index, collision, clear, outs)
            continue
        g = grp[r]
        npp = NP[nrow[r]]
        px, py = prev[r, 0], prev[r, 1]
        cn, sn = lk._predict_row(r, x, P, counts, npp, xp, Pp, delta, Q, origins, angles,
                                 odo_steps, shift, kap, Pxk, Pkk)  # the rays' cos, sin
        # expected readings from the prior (eq. 6-8), for the sensors of the pairs whose two
        # readings are valid: a pair with an invalid reading is rejected whatever it expects
        need = 0
        for p in range(npair):
            a, b = npp.pair_first[p], npp.pair_second[p]
            if np.isfinite(ir[r, a]) and np.isfinite(ir[r, b]):
                need |= (1 << a) | (1 << b)
        for j in range(ir.shape[1]):
            if not (need >> j) & 1:
                expected[r, j] = np.nan  # not cast
                eline[r, j] = -1
                continue
            # (cos, sin)(angles[r, j]) by the angle sum
            ux = cn * npp.mount_cos[j] - sn * npp.mount_sin[j]
            uy = sn * npp.mount_cos[j] + cn * npp.mount_sin[j]
            best, bi = _cast_one(origins[r, j, 0], origins[r, j, 1], ux, uy, c, lo, hi, idx,
                                 off, g)
            expected[r, j] = best if bi >= 0 else np.inf
            eline[r, j] = bi
        bad += lk._absolute_row(r, g, xp, Pp, ir, expected, eline, wl, wv, npp, pz, pvar, pacc,
                                pline, pcross, fz, fvar, fcov, x, P, shift, Q, odo_steps,
                                kap, Pxk, Pkk)
        if diagnostics:  # dead reckoning alone (model.kinematics.motion_model)
            mid = odo[r, 2] + 0.5 * delta[r, 2]
            cm, sm = np.cos(mid), np.sin(mid)
            odo[r, 0] = odo[r, 0] + cm * delta[r, 0] - sm * delta[r, 1]
            odo[r, 1] = odo[r, 1] + sm * delta[r, 0] + cm * delta[r, 1]
            odo[r, 2] = lk._wrap(odo[r, 2] + delta[r, 2])
        task_row(r, px, py, pose, route, count, index, tolerance, collision, ir_true, clear,
                 weights, near_distance, clear_margin, term_on_collision, terms, reward, done,
                 x, loc_scale)
        observation_row(r, x, P, ir, npp.d_max, route, count, index, low, high, obs)
        if gather:  # the info's fresh copies while the robot's records are in cache
            _gather_row(r, pose, x, P, ir_true, ir, terms, index, collision, clear, outs)
    return bad


def _reset_impl(rows, poses, est, S, L, PP, NP, T, collision, done, obs, lines, sel, nsel, c,
                lo, hi, idx, off, route, adc_key, noisy):  # pragma: no cover - numba
    # SimCore.reset_rows for robots rows[k] at poses[k]: at rest, the first frame (cast at the
    # pose, the ADC on those distances; its noise numbers the robots by k), the estimator (at
    # est[k]) and task fields, the observation.
    n = S.shape[0]
    ns, npair = PP[0].n_sensors, NP[0].n_pairs  # the counts within the layout (as _period)
    pose, wheel, enc_rem, t, seq = S.pose, S.wheel, S.enc_rem, S.t, S.seq
    ir_true, ir_delay, ir_adc, ir = S.ir_true[:, :ns], S.ir_delay[:, :ns], S.ir_adc[:, :ns], \
        S.ir[:, :ns]
    counts = S.encoders
    x, P, odo, count, index, reward, terms = S.x, S.P, S.odo, S.count, S.index, S.reward, S.terms
    (_, _, _, _, _, _, expected, _, pz, pvar, _, _, pacc, fz, fvar, _) = _locals(L, n)
    expected, pz, pvar, pacc = expected[:, :ns], pz[:, :npair], pvar[:, :npair], \
        pacc[:, :npair]
    diagnostics = L.shape[0] == n
    tk = T[0]
    cast = (c, lo, hi, idx, off)
    for k in range(rows.shape[0]):
        r = rows[k]
        pp, npp = PP[S[r].plant], NP[S[r].nominal]
        for j in range(3):
            pose[r, j] = poses[k, j]
            wheel[r, j] = 0.0
            enc_rem[r, j] = 0.0
        t[r] = 0.0
        seq[r] = 0
        mode = pp.adc_mode if noisy else 0
        _readings_row(r, S[r].group, pose, pp, cast, mode, adc_key,
                      (k - r) * ns * pp.adc_stride, ir_true, ir_delay, ir_adc, ir, False,
                      adc_key, False)  # no dropouts or latency in the first frame
        for j in range(ns):
            ir_delay[r, j] = ir_true[r, j]  # the first frame reads what reset cast
        g = S[r].group
        S.clearance[r] = np.sqrt(_nearest2(pose[r, 0], pose[r, 1], lines, g, sel[g], nsel[g])) \
            - pp.body_radius
        for q in range(3):  # at rest since ever: the sample latency's history
            S.pose_hist[r, 0, q] = S.pose_hist[r, 1, q] = pose[r, q]
        for j in range(3):
            counts[r, j] = 0
            S.shift[r, j] = 0.0
            for q in range(S.odo_steps.shape[1]):
                S.odo_steps[r, q, j] = 0.0  # no odometry before the reset
        collision[r] = False
        th = lk._wrap(est[k, 2])
        for q in range(2):
            x[r, q] = odo[r, q] = est[k, q]
        x[r, 2] = odo[r, 2] = th
        for a in range(3):
            for b in range(3):
                P[r, a, b] = npp.init_cov[a, b]
        for a in range(S.kappa.shape[1]):  # the drift calibration's prior (zeros without it)
            S.kappa[r, a] = 0.0
            for b in range(3):
                S.P_xk[r, b, a] = 0.0
            for b in range(S.kappa.shape[1]):
                S.P_kk[r, a, b] = npp.drift_cov[a, b]
        index[r] = 0
        if diagnostics:  # no absolute fix yet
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
        observation_row(r, x, P, ir, npp.d_max, route, count, index, tk.obs_low, tk.obs_high,
                        obs)


def _bare_outs_impl(outs):  # pragma: no cover - numba
    # the output arrays (pose, x, P, ir_true, ir, terms, index, collision, clearance) without
    # reference counts, like every other array of the kernels
    return (_bare(outs[0]), _bare(outs[1]), _bare(outs[2]), _bare(outs[3]), _bare(outs[4]),
            _bare(outs[5]), _bare(outs[6]), _bare(outs[7]), _bare(outs[8]))


def _gather_row_impl(r, pose, x, P, ir_true, ir, terms, index, collision, clearance,
                     outs):  # pragma: no cover - numba
    # robot r's outputs into the fresh arrays outs (SimCore.outputs); ir: NaN (invalid) as inf
    o_pose, o_x, o_P, o_ir_true, o_ir, o_terms, o_index, o_collision, o_clearance = outs
    for j in range(3):
        o_pose[r, j] = pose[r, j]
        o_x[r, j] = x[r, j]
        for k in range(3):
            o_P[r, j, k] = P[r, j, k]
    for j in range(o_ir.shape[1]):  # the robot's sensors (the records may hold more)
        o_ir_true[r, j] = ir_true[r, j]
        v = ir[r, j]
        o_ir[r, j] = np.inf if np.isnan(v) else v
    for j in range(terms.shape[1]):
        o_terms[j, r] = terms[r, j]
    o_index[r] = index[r]
    o_collision[r] = collision[r]
    o_clearance[r] = clearance[r]


def _gather_impl(r0, r1, S, collision, outs):  # pragma: no cover - numba
    # fresh contiguous copies of robots r0..r1-1's outputs, one pass over their records (numpy
    # copies of the strided views cost ~4 x as much)
    pose, x, P, ir_true, ir = _bare(S.pose), _bare(S.x), _bare(S.P), _bare(S.ir_true), \
        _bare(S.ir)
    terms, index, collision, clear = _bare(S.terms), _bare(S.index), _bare(collision), \
        _bare(S.clearance)
    outs = _bare_outs(outs)
    for r in range(r0, r1):
        _gather_row(r, pose, x, P, ir_true, ir, terms, index, collision, clear, outs)


_locals = numba.njit(cache=True, inline="always")(_locals_impl)
_gather_row = numba.njit(cache=True, inline="always")(_gather_row_impl)
_bare_outs = numba.njit(cache=True, inline="always")(_bare_outs_impl)
_period = numba.njit(cache=True, nogil=True, error_model="numpy")(_period_impl)
_gather = numba.njit(cache=True, nogil=True, error_model="numpy")(_gather_impl)
_reset = numba.njit(cache=True, error_model="numpy")(_reset_impl)


# A kernel's first call for a robot layout compiles it (about a minute on two cores) unless
# numba's disk cache has it (``python -m omni_env.engine.warm``, run by ``make install``).
_CALLED: set[tuple] = set()  # (kernel, layout) pairs called in this process


def _will_compile(kernel: Any, args: tuple) -> bool:
    """Whether calling ``kernel`` with ``args`` compiles: no overload for their types in this
    process and none in numba's disk cache (numba's own cache index, read as numba reads it;
    True when that cannot be told)."""
    try:
        sig = tuple(kernel.typeof_pyval(a) for a in args)
        if sig in kernel.overloads:
            return False
        cache = kernel._cache
        key = cache._index_key(sig, kernel.targetctx.codegen())
        return key not in cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 - numba's internals moved: say it may compile
        return True


@contextlib.contextmanager
def _first_call(kernel: Any, args: tuple, layout: np.dtype, what: str) -> Iterator[None]:
    """On the first call of ``kernel`` for a robot ``layout`` in this process, print one line
    to stderr when it is going to compile (LLVM holds the GIL while it compiles, so a timer
    could not say it during the compile)."""
    key = (kernel, layout)
    if key not in _CALLED and _will_compile(kernel, args):
        print(f"omni-nav: compiling the simulation engine's {what} for robots with up to "
              f"{layout['ir'].shape[0]} IR sensors (numba, once per robot layout, cached on "
              f"disk; `python -m omni_env.engine.warm` does it ahead)", file=sys.stderr,
              flush=True)
    yield
    _CALLED.add(key)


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
        localizer: the estimator's options (gates, Q's margins, R, IR latency, init_from_p0);
            default ``LocalizerConfig()``.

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
        localizer: LocalizerConfig | None = None,
    ) -> None:
        if action_mode not in ("wheels", "body"):
            raise ValueError(f"action_mode must be 'wheels' or 'body', got {action_mode!r}")
        self.n = n = int(n)
        self.robot = robot
        self.task = task
        self.action_mode = action_mode
        self.sensor_noise = bool(sensor_noise)
        self.params = p = PlantParams.from_robot(robot)
        self._slip_on = bool(slip)
        self.slipping = self._slip_on and p.slip_std > 0.0
        self.model = LocalizerModel.from_robot(robot, localizer)
        ns, npair = p.n_sensors, self.model.geometry.n_pairs
        self.d_max = np.array([s.d_max for s in robot.sensors], dtype=np.float64)
        low, high = obs_lib.observation_bounds(self.d_max)
        # the records of engine.schema: N robots' state, the true robot (PLANT) and the robot
        # the localizer believes (NOMINAL, the robot file: today the same robot), the task
        self._layout = cap = schema.capacity(ns, npair)  # one compiled kernel per layout
        self._S = schema.STATE.zeros(n, *cap)
        self._PP = schema.plant_table(p, ns, npair)
        self._NP = schema.nominal_table(self.model, robot, action_mode)
        self._T = schema.task_table(task, action_mode, low.astype(np.float64),
                                    high.astype(np.float64), ns, npair)
        # the localizer's intermediates: per robot with diagnostics, else one record per thread
        self.diagnostics = n == 1 if diagnostics is None else bool(diagnostics)
        self._locals = [schema.LOCAL.zeros(n if self.diagnostics else 1, *cap)
                        for _ in range(1 if self.diagnostics else workers())]
        self._bind_views()
        self.ir_delay[:] = np.inf
        self.P[:] = self.model.init_cov
        self.P_kk[:] = self._NP[0]["drift_cov"]  # the drift calibration's prior (zeros: off)
        self.ir[:], self.ir_true[:] = np.nan, np.inf
        self.clearance[:] = np.inf
        self.count[:] = 1
        if self.diagnostics:
            self.expected[:], self.eline[:], self.pline[:] = np.inf, -1, -1
            self.pz[:], self.pvar[:], self.fz[:], self.fvar[:] = np.nan, np.inf, np.nan, np.inf
        z = np.zeros
        self.collision = z(n, dtype=bool)
        self.done = z(n, dtype=bool)
        self.obs = z((n, obs_lib.obs_dim(ns)), dtype=np.float32)
        self.route = np.full((n, 1, 2), np.nan)
        self._slip = (np.empty((p.loop_steps, n, 3)) if self.slipping else np.ones((1, 1, 3)))
        self._walls: _Walls | None = None
        self._chunk_cache: tuple | None = None
        self._scratch = z((n, 1), dtype=np.int64)
        self._keys = np.zeros(3, dtype=np.uint64)  # slip, ADC, fault keys of the period
        self.faulty = False  # some robot's plant has dropouts or outliers
        self._no_skip = z(n, dtype=bool)  # step's default: every robot advances
        self._no_outputs = self._new_outputs(0)  # step without gather: nothing to fill
        self._pending: dict[str, np.ndarray] | None = None  # filled by step(gather=True)
        self._stepped = False  # the step kernel has run (been compiled or loaded) for this core

    # -- setup --------------------------------------------------------------------------------
    @property
    def walls(self) -> WallMap | WallBatch | None:
        return None if self._walls is None else self._walls.walls

    def set_walls(self, walls: WallMap | WallBatch) -> None:
        """The walls of every robot: one ``WallMap`` for all or a ``WallBatch`` of N maps."""
        if self._walls is not None and self._walls.walls is walls:
            return
        self._walls = _Walls.prepare(walls, self.n)
        self.group[:] = self._walls.groups
        n_lines = max(self._walls.sweep[0].shape[1], 1)
        if self._scratch.shape[1] < n_lines:
            self._scratch = np.zeros((self.n, n_lines), dtype=np.int64)

    def set_plant(self, rows: np.ndarray, plant: Any) -> None:
        """Robots ``rows`` move as ``plant`` from now on: a ``randomization.TrueRobot`` (true
        per-wheel kinematics, motors, slip, sensor fits and mounts), a ``RobotParams`` or a
        ``model.plant.PlantParams``. The localizer and the action scaling keep the core's robot
        (NOMINAL). The first call gives every robot its own row of the PLANT table (robot i:
        row i + 1, row 0 stays the file's); a later call refills the rows of ``rows`` in place.
        ``plant`` must have the core's sensor count and speed-loop ticks per period."""
        p = plant if isinstance(plant, PlantParams) else (
            PlantParams.from_robot(plant) if isinstance(plant, RobotParams)
            else PlantParams.from_truth(plant))
        if p.n_sensors != self.params.n_sensors or p.loop_steps != self.params.loop_steps:
            raise ValueError(f"set_plant needs {self.params.n_sensors} sensors and "
                             f"{self.params.loop_steps} speed-loop ticks per period, got "
                             f"{p.n_sensors} and {p.loop_steps}")
        row = schema.plant_table(p, p.n_sensors, self.model.geometry.n_pairs)[0]
        if len(self._PP) != self.n + 1:  # one row per robot, after the file's
            self._PP = np.concatenate([self._PP[:1], np.repeat(self._PP[:1], self.n)])
            self.plant[:] = np.arange(1, self.n + 1)
            self._chunk_cache = None  # the kernel's arguments hold the table
        self._PP[self.plant[np.asarray(rows, dtype=np.int64)]] = row
        self._set_slipping()
        self.faulty = bool(np.any(self._PP["dropout_rate"] > 0.0)
                           or np.any(self._PP["outlier_rate"] > 0.0))

    def _set_slipping(self) -> None:
        """Slip is drawn when switched on and some robot's true slip std is positive."""
        slipping = self._slip_on and bool(np.any(self._PP["slip_std"][1:] > 0.0)
                                          if len(self._PP) > 1 else self.params.slip_std > 0.0)
        if slipping and self._slip.shape != (self.params.loop_steps, self.n, 3):
            self._slip = np.empty((self.params.loop_steps, self.n, 3))
            self._chunk_cache = None
        self.slipping = slipping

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
        self, rows: np.ndarray, poses: np.ndarray, sensor_rng: np.random.Generator | None,
        init_rng: np.random.Generator | None = None,
    ) -> None:
        """Start robots ``rows`` at ``poses`` (k, 3): at rest, EKF at the pose with the initial
        covariance (with ``LocalizerConfig.init_from_p0``: at a draw from it, from ``init_rng``,
        else from ``sensor_rng`` after the first frame's key), route index 0, the first frame's
        readings (noise from ``sensor_rng``) and observation. Routes are set before
        (``set_routes``)."""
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
        noisy, key = False, np.uint64(0)
        if self.sensor_noise and sensor_rng is not None:  # the first frame's one ADC key
            noisy, key = True, draw_key(sensor_rng)
        est = self.model.initial_estimate(poses, sensor_rng if init_rng is None else init_rng)
        est = np.ascontiguousarray(est, dtype=np.float64)
        args = (rows, poses, est, self._S, self._locals[0], self._PP, self._NP, self._T,
                self.collision, self.done, self.obs, *self._walls.sweep, *self._walls.cast,
                self.route, key, noisy)
        with _first_call(_reset, args, self._S.dtype, "reset kernel (about 20 s)"):
            _reset(*args)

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
        ``model.plant.plant_step``). ``skip`` (N,) bool: robots left as they are (the vector env's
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
        noisy = self.sensor_noise and sensor_rng is not None
        if noisy:
            keys[1] = sensor_rng.bit_generator.random_raw()
        faults = noisy and self.faulty
        if faults:  # after the ADC key, as model.plant.plant_step
            keys[2] = sensor_rng.bit_generator.random_raw()
        self._pending = None
        out = self._new_outputs() if gather else self._no_outputs
        tail = (has_slip, noisy, faults, gather, tuple(out.values()))
        chunks = self._chunks()
        if not self._stepped:  # the first step compiles in this thread, not in the pool
            r0, r1, static = chunks[0]
            args = (r0, r0, actions, skip, *static, *tail)  # no robots: compile or load
            with _first_call(_period, args, self._S.dtype, "step kernel (about a minute)"):
                _period(*args)
            self._stepped = True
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
            local = self._locals[0 if self.diagnostics else i]
            static = (self._S, local, self._PP, self._NP, self._T, self.collision, self.done,
                      self.obs, *w.sweep, *w.cast, w.lines, w.visible, self.route,
                      self._scratch, self._slip, self._keys)
            chunks.append((r0, r1, static))
        self._chunk_cache = ((self.route, w, self._scratch, ranges), chunks)
        return chunks

    def _bind_views(self) -> None:
        """The named arrays of the module docstring: every STATE field (and with diagnostics
        every LOCAL field) as an attribute, a strided view into the records."""
        counts = {"sensors": self.params.n_sensors, "pairs": self.model.geometry.n_pairs}
        for record, array in ((schema.STATE, self._S),
                              (schema.LOCAL, self._locals[0] if self.diagnostics else None)):
            if array is None:
                continue
            for f in record.fields:  # cut to the robot's counts (the records may hold more)
                view = array[f.name]
                if f.shape and f.shape[0] in counts:
                    view = view[:, :counts[f.shape[0]]]
                setattr(self, f.name, view)
        self.state = PlantState(pose=self.pose, wheel=self.wheel, enc_rem=self.enc_rem,
                                t=self.t, seq=self.seq, ir_delay=self.ir_delay,
                                pose_hist=self.pose_hist)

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
        ``terms`` (7, N) (one row per term), ``index``, ``collision``, ``clearance`` (N,),
        ``route``. The arrays
        a ``step(gather=True)`` filled, once; else copied now."""
        out, self._pending = self._pending, None
        if out is None:  # not filled by step(gather=True): copy them now
            out = self._new_outputs()
            arrays = (self._S, self.collision, tuple(out.values()))
            with _first_call(_gather, (0, 0, *arrays), self._S.dtype, "output copy kernel"):
                _gather(0, 0, *arrays)  # no robots: compile or load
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
                "collision": np.empty(n, dtype=bool), "clearance": np.empty(n)}

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for name in (*schema.STATE.names, *schema.LOCAL.names, "state"):  # views: rebuilt
            state.pop(name, None)
        state["_chunk_cache"] = None  # holds the arrays themselves: rebuilt after unpickling
        state["_stepped"] = False  # another process may have to load or compile the kernel
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._bind_views()
        if self._walls is not None:  # unpickled arrays are writable: read-only again, or the
            self._walls = _Walls.prepare(self._walls.walls, self.n)  # kernel compiles anew


