"""``SimCore``: N simulated robots, their localizers and their tasks, one fused kernel per period.

Both environments run on a core: ``OmniNavVectorEnv`` on ``SimCore(N)``, ``OmniNavEnv`` on
``SimCore(1)`` (or, with an external plant such as the serial gate, on ``PlantCore``, the same
arrays filled by ``plant.step`` and the filterpy ``Localizer``). One call of the kernel is the
whole data flow of DESIGN section 1 for every robot, one robot per loop iteration (``prange``
from ``PARALLEL_MIN_ROBOTS`` robots)::

    action -> wheel references (eq. 13 in body mode) -> plant (motors, motion, collisions, IR
    ray cast eq. 6-8, ADC chain eq. 1-2) -> odometry + EKF predict (eq. 13-18) -> expected
    readings (eq. 6-8 from the prior) -> pairs (eq. 9, 10, 12) -> fusion (eq. 11) -> EKF update
    (eq. 19-21) -> route progress, reward terms, termination -> observation

Each stage is the row function of its own module (``sim_plant._plant_row``,
``localization.kernels._predict_row`` / ``_absolute_row``, ``raycast._cast_one``,
``task.task_row``, ``observation.observation_row``): this module holds no equation of its own
except the dead-reckoning pose (``kinematics.motion_model``) kept for diagnostics. Every stage
is tested equal to its numpy reference, and the fused step to the component path (``SimPlant`` +
filterpy ``Localizer``, tests/test_core.py).

Arrays (row i = robot i; read them, do not resize them; the env copies what it hands out):
``pose`` (N, 3) true pose [m, m, rad] world frame; ``x``, ``P`` EKF mean and covariance;
``odo`` dead-reckoning pose; ``ir`` (N, 6) measured distances [m] (NaN invalid); ``ir_true``
exact ones (inf = nothing hit); ``ir_adc`` ADC sums; ``encoders`` (N, 3) increments [counts];
``collision`` (N,); ``route`` (N, M, 2) padded with NaN, ``count``, ``index`` (N,); ``obs``
(N, 17) float32; ``reward`` (N,); ``terms`` (N, 5) weighted terms in ``task.TERMS`` order;
``done`` (N,) terminated.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from . import observation as obs_lib
from .frames import RobotFrame
from .kinematics import wheel_matrix_robot, wrap_angle
from .localization import Estimate, Localizer, LocalizerModel
from .localization import kernels as lk
from .raycast import (
    HAVE_NUMBA,
    WallBatch,
    _cast_one,
    _line_selection,
    _prepared,
    jit_pair,
    use_parallel,
)
from .robot import RobotParams
from .sim_plant import (
    PlantParams,
    PlantState,
    _plant_consts,
    _plant_row,
    draw_key,
    reset_rows,
    sense,
)
from .task import TERMS, TaskParams, task_row
from .wallmap import WallMap

__all__ = ["PARALLEL_MIN_ROBOTS", "PlantCore", "SimCore"]

# One parallel region per period pays from a few hundred robots (the plant kernel alone paid
# from 256); below, the serial twin avoids the thread pool's wake-up.
PARALLEL_MIN_ROBOTS = 256

_MODE_WHEELS, _MODE_BODY = 0, 1


def _period_impl(
    actions, act_mode, act_scale, act_matrix, vmax_ref, refs,
    # plant (sim_plant._plant_row)
    pose, wheel, enc_rem, seq, t, ir_delay, slip, has_slip, slip_key, slip_std, ticks, vmax,
    dv_max, gain, dt, inv_s, substeps, radius, slide, lines, sel, nsel, grp, scratch, mpc,
    period, c, lo, hi, idx, off, mounts, irc, adc_key, stride, mode, latency, counts, ir_true,
    ir_adc, ir, collision,
    # localizer (kernels._predict_row, _absolute_row)
    x, P, odo, l_odo, l_minv, l_mounts, xp, Pp, delta, Q, F, origins, angles, expected, eline,
    wl, wv, sens, pidx, geo, par, pz, pvar, pacc, pline, pcross, fz, fvar, fcov,
    # task and observation
    route, count, index, tolerance, weights, near_distance, term_on_collision, terms, reward,
    done, d_max, low, high, obs,
):  # pragma: no cover - compiled by numba
    bad = 0
    for r in _prange(pose.shape[0]):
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
            if peak > vmax_ref:
                scale = vmax_ref / max(peak, 1e-300)
                for j in range(3):
                    refs[r, j] = refs[r, j] * scale
        px, py = pose[r, 0], pose[r, 1]
        g = grp[r]
        _plant_row(r, pose, wheel, enc_rem, seq, t, ir_delay, refs, slip, has_slip, slip_key,
                   slip_std, True, ticks, vmax, dv_max, gain, dt, inv_s, substeps, radius,
                   slide, lines, sel, nsel, grp, scratch, mpc, period, True, c, lo, hi, idx,
                   off, mounts, irc, adc_key, stride, mode, latency, counts, ir_true, ir_adc,
                   ir, collision)
        lk._predict_row(r, x, P, counts, l_odo, l_minv, l_mounts, xp, Pp, delta, Q, F,
                        origins, angles)
        for j in range(l_mounts.shape[0]):  # expected readings from the prior (eq. 6-8)
            best, bi = _cast_one(origins[r, j, 0], origins[r, j, 1], np.cos(angles[r, j]),
                                 np.sin(angles[r, j]), c, lo, hi, idx, off, g)
            expected[r, j] = best if bi >= 0 else np.inf
            eline[r, j] = bi
        bad += lk._absolute_row(r, xp, Pp, ir, expected, eline, wl, wv, sens, pidx, geo, par,
                                True, pz, pvar, pacc, pline, pcross, fz, fvar, fcov, x, P)
        # dead reckoning alone (kinematics.motion_model), for diagnostics
        mid = odo[r, 2] + 0.5 * delta[r, 2]
        cm, sm = np.cos(mid), np.sin(mid)
        odo[r, 0] = odo[r, 0] + cm * delta[r, 0] - sm * delta[r, 1]
        odo[r, 1] = odo[r, 1] + sm * delta[r, 0] + cm * delta[r, 1]
        odo[r, 2] = lk._wrap(odo[r, 2] + delta[r, 2])
        task_row(r, px, py, pose, route, count, index, tolerance, collision, ir_true, weights,
                 near_distance, term_on_collision, terms, reward, done)
        obs_lib.observation_row(r, x, P, ir, d_max, route, count, index, low, high, obs)
    return bad


def _observe_impl(rows, x, P, ir, d_max, route, count, index, low, high, obs):
    # the observations of robots ``rows`` (after a reset)
    for k in range(rows.shape[0]):
        obs_lib.observation_row(rows[k], x, P, ir, d_max, route, count, index, low, high, obs)


def _task_obs_impl(prev_xy, pose, collision, ir_true, route, count, index, tolerance, weights,
                   near_distance, term_on_collision, terms, reward, done, x, P, ir, d_max, low,
                   high, obs):
    # the task and observation stages alone (PlantCore: the plant and localizer ran outside)
    for r in range(pose.shape[0]):
        task_row(r, prev_xy[r, 0], prev_xy[r, 1], pose, route, count, index, tolerance,
                 collision, ir_true, weights, near_distance, term_on_collision, terms, reward,
                 done)
        obs_lib.observation_row(r, x, P, ir, d_max, route, count, index, low, high, obs)


if HAVE_NUMBA:
    import numba as _numba

    _prange = _numba.prange
    _period_ser, _period_par = jit_pair(_period_impl, error_model="numpy")
    _observe = _numba.njit(cache=True, error_model="numpy")(_observe_impl)
    _task_obs = _numba.njit(cache=True, error_model="numpy")(_task_obs_impl)
else:  # pragma: no cover - the envs need numba for the fused step
    _prange = range
    _period_ser = _period_par = _observe = _task_obs = None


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
        return cls(walls, _line_selection(walls), _prepared(walls), np.ascontiguousarray(wl),
                   np.ascontiguousarray(wv), groups)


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
    ) -> None:
        if not HAVE_NUMBA:  # pragma: no cover
            raise RuntimeError("the simulated envs need numba (pip install numba)")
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
        self.kconsts = self.model.kernel_consts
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
        e, z = np.empty, np.zeros
        self.state = PlantState.zeros(n, ns)
        self.x, self.P, self.odo = z((n, 3)), np.tile(self.model.init_cov, (n, 1, 1)), z((n, 3))
        self.refs = z((n, 3))
        self.encoders = z((n, 3), dtype=np.int64)
        self.ir, self.ir_true = np.full((n, ns), np.nan), np.full((n, ns), np.inf)
        self.ir_adc = z((n, ns), dtype=np.int64)
        self.collision = z(n, dtype=bool)
        self.route = np.full((n, 1, 2), np.nan)
        self.count, self.index = np.ones(n, dtype=np.int64), z(n, dtype=np.int64)
        self.obs = z((n, obs_lib.OBS_DIM), dtype=np.float32)
        self.reward, self.terms, self.done = z(n), z((n, len(TERMS))), z(n, dtype=bool)
        # the localizer's intermediates (kept: Estimate diagnostics of the single env)
        self.xp, self.Pp, self.delta, self.Q = e((n, 3)), e((n, 3, 3)), z((n, 3)), e((n, 3, 3))
        self.origins, self.angles = e((n, ns, 2)), e((n, ns))
        self.expected, self.eline = np.full((n, ns), np.inf), np.full((n, ns), -1, np.int64)
        self.pz, self.pvar = np.full((n, npair, 3), np.nan), np.full((n, npair, 3), np.inf)
        self.pacc = z((n, npair, 2), dtype=bool)
        self.pline, self.pcross = np.full((n, npair), -1, np.int64), z((n, npair))
        self.fz, self.fvar = np.full((n, 3), np.nan), np.full((n, 3), np.inf)
        self.fcov = z((n, 3, 3))
        self._slip = (e((p.loop_steps, n, 3)) if self.slipping else np.ones((1, 1, 3)))
        self._walls: _Walls | None = None
        self._scratch = z((n, 1), dtype=np.int64)
        self._consts = _plant_consts(p)
        self._kernel = _period_par if use_parallel(n, PARALLEL_MIN_ROBOTS) else _period_ser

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
        others = np.ones(self.n, dtype=bool)
        others[rows] = False
        m = max(max(lens, default=1), int(self.count[others].max(initial=1)))
        if m != self.route.shape[1]:
            keep = min(m, self.route.shape[1])
            route = np.full((self.n, m, 2), np.nan)
            route[:, :keep] = self.route[:, :keep]
            self.route = route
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
        rows = np.asarray(rows, dtype=np.int64)
        poses = np.asarray(poses, dtype=np.float64).reshape(len(rows), 3)
        walls = self._walls.walls
        st = self.state
        reset_rows(st, rows, poses, walls, self.params)
        rng = sensor_rng if self.sensor_noise else None
        # the first frame reads the distances reset_rows cast (no second cast)
        d, sums, dist = sense(st.pose[rows], walls, self.params, rng,
                              true_dist=st.ir_delay[rows])
        self.ir_true[rows], self.ir_adc[rows], self.ir[rows] = d, sums, dist
        self.encoders[rows] = 0
        self.collision[rows] = False
        start = poses.copy()
        start[:, 2] = wrap_angle(start[:, 2])
        self.x[rows] = start
        self.odo[rows] = start
        self.P[rows] = self.model.init_cov
        self.index[rows] = 0
        self.fz[rows], self.fvar[rows], self.pacc[rows] = np.nan, np.inf, False
        self.pz[rows], self.pvar[rows], self.expected[rows] = np.nan, np.inf, np.inf
        self.reward[rows] = 0.0
        self.terms[rows] = 0.0
        self.done[rows] = False
        _observe(rows, self.x, self.P, self.ir, self.d_max, self.route, self.count, self.index,
                 self._low, self._high, self.obs)

    def step(
        self,
        actions: np.ndarray,
        slip_rng: np.random.Generator | None,
        sensor_rng: np.random.Generator | None,
    ) -> None:
        """Advance every robot one period with ``actions`` (N, 3) in [-1, 1] (clipped; the
        caller checks they are finite). Noise keys: slip first, then the ADC (as
        ``plant_step_batch``)."""
        p, w, k = self.params, self._walls, self.kconsts
        st = self.state
        vmax, dv_max, gain, dt, inv_s, mounts, irc, s_max = self._consts
        slip_key = np.uint64(0)
        if self.slipping and slip_rng is not None:
            slip_key, has_slip = draw_key(slip_rng), True
        else:
            has_slip = False
        adc_key, mode = np.uint64(0), 0
        if self.sensor_noise and sensor_rng is not None:
            adc_key, mode = draw_key(sensor_rng), (2 if p.fast_adc else 1)
        act_mode, act_scale, act_matrix = self._act
        lines, sel, nsel = w.sweep
        c, lo, hi, idx, off = w.cast
        bad = self._kernel(
            actions, act_mode, act_scale, act_matrix, vmax, self.refs,
            st.pose, st.wheel, st.enc_rem, st.seq, st.t, st.ir_delay, self._slip, has_slip,
            slip_key, float(p.slip_std), p.loop_steps, vmax, dv_max, gain, dt, inv_s,
            p.pose_substeps, p.body_radius, p.slide, lines, sel, nsel, w.groups, self._scratch,
            p.metres_per_count, p.period, c, lo, hi, idx, off, mounts, irc, adc_key,
            1 if p.fast_adc else s_max, mode, False, self.encoders, self.ir_true, self.ir_adc,
            self.ir, self.collision,
            self.x, self.P, self.odo, k.odo, k.inv_wheel, k.mounts, self.xp, self.Pp,
            self.delta, self.Q, _NO_F, self.origins, self.angles, self.expected, self.eline,
            w.lines, w.visible, k.sens, k.pidx, k.geo, k.par, self.pz, self.pvar, self.pacc,
            self.pline, self.pcross, self.fz, self.fvar, self.fcov,
            self.route, self.count, self.index, self.task.waypoint_tolerance, self._weights,
            self.task.near_distance, self.task.terminate_on_collision, self.terms, self.reward,
            self.done, self.d_max, self._low, self._high, self.obs,
        )
        if bad:
            raise ValueError(
                "variances must be positive (inf for a rejected estimate), got <= 0 or NaN"
            )

    # -- views for one robot (fresh objects) ----------------------------------------------------
    @property
    def pose(self) -> np.ndarray:
        """(N, 3) true poses (the plant state, live)."""
        return self.state.pose

    def frame(self, i: int = 0) -> RobotFrame:
        """Robot i's last RobotFrame (what the real robot would have sent), fresh arrays."""
        st = self.state
        return RobotFrame(t=float(st.t[i]), seq=int(st.seq[i]),
                          encoders=self.encoders[i].copy(), ir_adc=self.ir_adc[i].copy(),
                          ir=self.ir[i].copy(), collision=bool(self.collision[i]),
                          true_pose=st.pose[i].copy())

    def estimate(self, i: int = 0) -> Estimate:
        """Robot i's last localizer output (after a reset: the start, no absolute fix)."""
        return Estimate(pose=self.x[i].copy(), cov=self.P[i].copy(), abs_pose=self.fz[i].copy(),
                        abs_var=self.fvar[i].copy(), pair_accept=self.pacc[i].copy(),
                        odometry=self.odo[i].copy(), pair_pose=self.pz[i].copy(),
                        pair_var=self.pvar[i].copy(), expected=self.expected[i].copy())

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_kernel"] = None  # numba dispatchers are found again on unpickling
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._kernel = _period_par if use_parallel(self.n, PARALLEL_MIN_ROBOTS) else _period_ser


_NO_F = np.empty((0, 3, 3))  # _predict_row: do not store F


class PlantCore:
    """The arrays of ``SimCore(1)`` filled by an external plant and the filterpy ``Localizer``.

    The component path: ``plant.reset(pose) / plant.step(refs) -> RobotFrame`` (the simulator's
    ``SimPlant``, the UDP link, the serial gate of the hardware env), ``Localizer.update`` on
    filterpy's EKF, then the task and observation stages of the fused kernel. A plant without
    ground truth (``frame.true_pose`` None) is judged on the estimate; ``ir_true`` is the plant's
    ``ir_true`` attribute, NaN when it has none.
    """

    n = 1

    def __init__(self, plant: Any, robot: RobotParams, task: TaskParams,
                 action_mode: str = "wheels") -> None:
        from .env import action_to_wheels  # (env imports this module)

        self._to_wheels = action_to_wheels
        self.plant = plant
        self.robot = robot
        self.task = task
        self.action_mode = action_mode
        self.localizer: Localizer | None = None
        self._walls: Any = None
        ns = robot.n_sensors
        self.d_max = np.array([sn.d_max for sn in robot.sensors], dtype=np.float64)
        low, high = obs_lib.observation_bounds(self.d_max)
        self._low, self._high = low.astype(np.float64), high.astype(np.float64)
        self._weights = np.array([task.weights[k] for k in TERMS])
        z = np.zeros
        self.pose, self.x, self.P = z((1, 3)), z((1, 3)), np.eye(3)[None].copy()
        self.refs = z((1, 3))
        self.ir, self.ir_true = np.full((1, ns), np.nan), np.full((1, ns), np.nan)
        self.collision = z(1, dtype=bool)
        self.route = np.full((1, 1, 2), np.nan)
        self.count, self.index = np.ones(1, dtype=np.int64), z(1, dtype=np.int64)
        self.obs = z((1, obs_lib.OBS_DIM), dtype=np.float32)
        self.reward, self.terms, self.done = z(1), z((1, len(TERMS))), z(1, dtype=bool)
        self.last_frame: RobotFrame | None = None
        self.last_estimate: Estimate | None = None

    @property
    def walls(self) -> Any:
        return self._walls

    def set_walls(self, walls: WallMap) -> None:
        """The map the localizer matches readings against (builds the Localizer)."""
        if self.localizer is None or walls is not self._walls:
            self.localizer = Localizer(walls, self.robot)
            self._walls = walls

    set_routes = SimCore.set_routes

    def reset_rows(self, rows: np.ndarray, poses: np.ndarray, sensor_rng: Any = None) -> None:
        """Reset the plant and the localizer at ``poses[0]`` (the plant owns its noise)."""
        pose = np.asarray(poses, dtype=np.float64).reshape(3)
        frame = self.plant.reset(pose)
        self.localizer.reset(pose)
        npair, ns = self.localizer.model.geometry.n_pairs, self.robot.n_sensors
        est = Estimate(pose=self.localizer.pose.copy(), cov=self.localizer.cov.copy(),
                       abs_pose=np.full(3, np.nan), abs_var=np.full(3, np.inf),
                       pair_accept=np.zeros((npair, 2), dtype=bool), odometry=pose.copy(),
                       pair_pose=np.full((npair, 3), np.nan),
                       pair_var=np.full((npair, 3), np.inf), expected=np.full(ns, np.inf))
        self.index[0] = 0
        self.reward[0], self.terms[0], self.done[0] = 0.0, 0.0, False
        self._store(frame, est, pose)
        _observe(np.zeros(1, dtype=np.int64), self.x, self.P, self.ir, self.d_max, self.route,
                 self.count, self.index, self._low, self._high, self.obs)

    def step(self, actions: np.ndarray, slip_rng: Any = None, sensor_rng: Any = None) -> None:
        """One period: references to the plant, its frame through the localizer, the task."""
        refs = self._to_wheels(np.clip(actions[0], -1.0, 1.0), self.action_mode, self.robot)
        frame = self.plant.step(refs)
        self.refs[0] = refs
        est = self.localizer.update(frame)
        prev = self.pose.copy()
        self._store(frame, est, est.pose)
        _task_obs(prev, self.pose, self.collision, self.ir_true, self.route, self.count,
                  self.index, self.task.waypoint_tolerance, self._weights,
                  self.task.near_distance, self.task.terminate_on_collision, self.terms,
                  self.reward, self.done, self.x, self.P, self.ir, self.d_max, self._low,
                  self._high, self.obs)

    def _store(self, frame: RobotFrame, est: Estimate, fallback: np.ndarray) -> None:
        self.last_frame, self.last_estimate = frame, est
        self.pose[0] = fallback if frame.true_pose is None else frame.true_pose
        self.x[0], self.P[0] = est.pose, est.cov
        self.ir[0] = frame.ir
        self.collision[0] = bool(frame.collision)
        ir_true = getattr(self.plant, "ir_true", None)
        self.ir_true[0] = np.nan if ir_true is None else ir_true

    def frame(self, i: int = 0) -> RobotFrame | None:
        return self.last_frame

    def estimate(self, i: int = 0) -> Estimate | None:
        return self.last_estimate

    def close(self) -> None:
        if hasattr(self.plant, "close"):
            self.plant.close()
