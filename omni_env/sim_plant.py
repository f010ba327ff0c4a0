"""The in-process simulator: motors, encoders, ground motion, collisions and IR sensors.

``SimPlant`` produces, every control period (40 ms), exactly what the real robot sends: a
``RobotFrame`` with encoder increments, IR ADC sums and distances, a timestamp, the collision flag
and the ground-truth pose beside it. It is the N = 1 case of the batched plant below, whose
per-robot row function (``_plant_row``) the envs' fused kernel (``omni_env.core``) runs too, so
there is one copy of the physics.

Batched core (for the vector env)
---------------------------------
- :class:`PlantParams` (frozen): everything the step needs, derived once from a ``RobotParams``
  (``PlantParams.from_robot(robot, slip_std=None, pose_substeps=1, slide=False,
  fast_adc=False)``; ``fast_adc=True`` draws one normal per reading instead of ten, see
  ``ir_sensor.adc_sums_fast``).
- :class:`PlantState` (mutable arrays, N robots): ``pose (N, 3)`` true (x, y, theta) world frame
  [m, m, rad]; ``wheel (N, 3)`` actual rim speeds [m/s]; ``enc_rem (N, 3)`` fractional encoder
  counts carried [0, 1); ``t (N,)`` time [s]; ``seq (N,)`` frame counters; ``ir_delay (N, n)``
  true distances of the previous frame (used only with ``ir_latency``). ``PlantState.zeros(N, n)``.
- :func:`reset_rows(state, rows, poses, walls, params)`: put robots ``rows`` at ``poses``, wheels
  stopped, counters zeroed; only those robots are touched and ray-cast (with a WallBatch too).
- :func:`plant_step_batch(state, refs (N, 3), walls, params, slip_rng, sensor_rng, ir_latency)`:
  advances every robot by one period **in place** and returns a :class:`PlantOutput`
  (``encoders (N, 3)``, ``ir_true``, ``ir_adc``, ``ir (N, n)``, ``collision (N,)``). ``slip_rng``
  / ``sensor_rng`` = None switch slip / sensor noise off.
- :func:`advance_motion(state, refs, walls, params, slip)`: only the motion part (steps 1-5
  below), returning the period's rim travel (N, 3) and collision flags.
- :func:`sense(pose, walls, params, rng)`: the IR readings at poses (ray cast + sensor model).
- ``walls`` is a ``WallMap`` shared by all robots or a ``raycast.WallBatch`` of N maps (one per
  robot, padded); everything else is identical.
- ``backend="auto"`` runs the whole period as one fused numba kernel when numba is importable:
  per robot the motion ticks with their swept collisions, the encoder counts, the sensor rays,
  the ray cast and the ADC chain with its distances, in one pass (one range of robots per core
  in threads from 256 robots, ``omni_env.threads``). ``sense``
  and ``reset_rows`` use the same kernel without the motion. ``backend="numpy"`` is the
  reference path (``advance_motion``, ``raycast.cast_rays``, ``ir_sensor.adc_sums``); the two
  are tested equal, noise included (tests/test_sim_plant.py).
- Random numbers per period: one 64-bit key per stream (``draw_key``: one ``rng.integers``
  call), first from ``slip_rng`` (only when slip is on), then from ``sensor_rng``; every normal
  of the period is then a pure function of (key, stream, index): :func:`counter_normals`
  (splitmix64 hash of the counter, Marsaglia-Tsang ziggurat), which the fused kernel computes in
  place (no noise buffers, no Generator call in the hot path; results independent of the thread
  count). The ADC noise of robot r, sensor j, sample k is normal (r n + j) S + k of
  ``STREAM_ADC`` (S = samples, 1 with ``fast_adc``); the slip factor of tick k, wheel j is
  ``1 + slip_std z`` with z normal (r loop_steps + k) 3 + j of ``STREAM_SLIP``. The numpy path
  passes the same normals to ``motors.slip_factors`` / ``ir_sensor.adc_sums`` (``normals=``),
  so both backends give the same frames for the same streams.

One period, per robot (``loop_steps`` = period / loop_dt = 4 speed-loop ticks of 10 ms):

1. ``motors.motor_step``: lag, acceleration limit, saturation (per wheel, the reference is not
   rescaled: that is the controller's ``kinematics.clip_wheels``).
2. Rim travel of the tick ``speed * loop_dt``: what the encoders count.
3. Ground travel = rim travel * slip factor (``1 + slip_std N(0, 1)`` per wheel and tick, keyed
   from ``slip_rng``): slip makes the ground motion deviate from what the encoders report.
4. Robot-frame displacement by the inverse of eq. 13, integrated with the midpoint heading
   (``kinematics.motion_model``) in ``pose_substeps`` substeps per tick.
5. Collisions: the robot is a circle of ``body_radius``; each substep's translation is swept
   against the wall lines (``raycast.sweep_circle``, continuous, so nothing tunnels through a
   wall at any speed). On contact the robot stops touching the wall: the rest of that substep's
   translation is removed (``slide=False``, the default), or its component along the wall is kept
   (``slide=True``, one extra sweep). Rotation is never blocked (the body is a circle). The wheels
   keep turning against the floor while the robot is blocked, so the encoders go on counting:
   odometry drifts at a wall, as on the real robot, and the frame's ``collision`` flag is set.

After the ticks: encoder increments (``motors.encoder_counts``, remainder carried), ``seq += 1``,
``t = seq * period``, then the IR: exact distances by ``raycast.cast_rays`` from the true pose,
ADC sums by ``ir_sensor.adc_sums`` (noise keyed from ``sensor_rng``), distances by
``ir_sensor.adc_to_distance``.
With ``ir_latency`` the reading is of the previous frame's distances (the GP2D120 needs ~38 ms per
measurement, about one period).

Single robot
------------
``SimPlant(world, rng, sensor_noise=True, slip=True, ir_latency=False)`` spawns two independent
streams from ``rng`` (sensor noise, slip): the same seed gives the same frames. ``slip`` uses
``robot.wheels.slip_std`` (0 by default: pass ``slip_std=`` to set it).
"""

from __future__ import annotations

import math
import threading
import weakref
from dataclasses import dataclass

import numpy as np

from .arena import uncounted as _nc
from .frames import RobotFrame
from .ir_sensor import IRModel, adc_sums, adc_sums_fast, adc_to_distance
from .kinematics import motion_model, wheel_matrix_robot, wrap_angle_scalar
from .motors import encoder_counts, lag_gain, motor_step, slip_factors
from .raycast import (
    CONTACT_SKIN,
    HAVE_NUMBA,
    WallBatch,
    _cast_one,
    _line_selection,
    _prepared,
    _resolve_backend,
    _sweep_sel,
    cast_rays,
    sensor_rays,
    sweep_circle,
)
from .robot import RobotParams, WheelParams
from .threads import run_ranges, split
from .wallmap import WallMap
from .world import World

# From this many robots the plant kernels run one range of robots per core in threads
PARALLEL_MIN_ROBOTS = 256

__all__ = [
    "STREAM_ADC",
    "STREAM_SLIP",
    "PlantOutput",
    "PlantParams",
    "PlantState",
    "SimPlant",
    "advance_motion",
    "counter_normals",
    "draw_key",
    "move_robots",
    "plant_step_batch",
    "reset_rows",
    "sense",
]


@dataclass(frozen=True, eq=False)
class PlantParams:
    """Constants of the simulated robot, derived from RobotParams.

    Attributes:
        wheels: motors and encoders (lag, limits, loop period).
        wheel_inv: (3, 3) robot-frame inverse of eq. 13: body (vx, vy, w) = wheel_inv @ rims.
        metres_per_count: rim travel per encoder count [m].
        period: control period T [s].
        loop_steps: speed-loop ticks per period.
        pose_substeps: pose/collision substeps per tick.
        body_radius: collision circle [m].
        mounts: (n, 3) sensor mounts (x, y, angle) in the robot frame [m, m, rad].
        ir: the sensor model.
        slip_std: relative std of the per-tick wheel slip [-].
        slide: keep the motion along a wall after contact instead of stopping.
        fast_adc: draw the ADC noise with ``ir_sensor.adc_sums_fast`` (one normal per reading,
            moment-matched) instead of the exact 10-sample chain.
    """

    wheels: WheelParams
    wheel_inv: np.ndarray
    metres_per_count: float
    period: float
    loop_steps: int
    pose_substeps: int
    body_radius: float
    mounts: np.ndarray
    ir: IRModel
    slip_std: float
    slide: bool = False
    fast_adc: bool = False

    @property
    def n_sensors(self) -> int:
        return len(self.mounts)

    @classmethod
    def from_robot(
        cls,
        robot: RobotParams,
        slip_std: float | None = None,
        pose_substeps: int = 1,
        slide: bool = False,
        fast_adc: bool = False,
    ) -> PlantParams:
        w = robot.wheels
        steps = robot.period / w.loop_dt
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ValueError(f"period {robot.period} s is not a multiple of loop_dt {w.loop_dt} s")
        if pose_substeps < 1:
            raise ValueError(f"pose_substeps must be >= 1, got {pose_substeps}")
        inv = np.linalg.inv(wheel_matrix_robot(w.angles_array, w.center_dist))
        inv.setflags(write=False)
        mounts = robot.sensor_array()
        mounts.setflags(write=False)
        return cls(
            wheels=w,
            wheel_inv=inv,
            metres_per_count=w.metres_per_count,
            period=robot.period,
            loop_steps=round(steps),
            pose_substeps=int(pose_substeps),
            body_radius=robot.body_radius,
            mounts=mounts,
            ir=IRModel.from_params(robot.sensors),
            slip_std=w.slip_std if slip_std is None else float(slip_std),
            slide=slide,
            fast_adc=fast_adc,
        )


@dataclass(eq=False)
class PlantState:
    """Mutable state of N simulated robots (see the module docstring)."""

    pose: np.ndarray  # (N, 3) [m, m, rad] world frame
    wheel: np.ndarray  # (N, 3) [m/s] actual rim speeds
    enc_rem: np.ndarray  # (N, 3) [counts] fractional encoder counts in [0, 1)
    t: np.ndarray  # (N,) [s]
    seq: np.ndarray  # (N,) int64 frame counter
    ir_delay: np.ndarray  # (N, n) [m] true distances of the previous frame (ir_latency)

    @classmethod
    def zeros(cls, n_envs: int, n_sensors: int) -> PlantState:
        return cls(
            pose=np.zeros((n_envs, 3)),
            wheel=np.zeros((n_envs, 3)),
            enc_rem=np.zeros((n_envs, 3)),
            t=np.zeros(n_envs),
            seq=np.zeros(n_envs, dtype=np.int64),
            ir_delay=np.full((n_envs, n_sensors), np.inf),
        )

    @property
    def n_envs(self) -> int:
        return len(self.pose)


@dataclass(eq=False)
class PlantOutput:
    """What one period produced for N robots."""

    encoders: np.ndarray  # (N, 3) int64 increments [counts]
    ir_true: np.ndarray  # (N, n) exact distances at the new pose [m] (inf = no wall)
    ir_adc: np.ndarray  # (N, n) int64 ADC sums
    ir: np.ndarray  # (N, n) distances from the sums [m], NaN = invalid
    collision: np.ndarray  # (N,) bool, touched a wall during the period


def _true_distances(
    pose: np.ndarray, walls: WallMap | WallBatch, params: PlantParams, backend: str = "auto"
) -> np.ndarray:
    origins, angles = sensor_rays(pose, params.mounts)
    return cast_rays(origins, angles, walls, backend=backend)[0]


def sense(
    pose: np.ndarray,
    walls: WallMap | WallBatch,
    params: PlantParams,
    rng: np.random.Generator | None,
    true_dist: np.ndarray | None = None,
    backend: str = "auto",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IR readings at poses (N, 3): (exact distances, ADC sums, distances) each (N, n).

    ``true_dist`` replaces the ray cast (used for the delayed reading); rng None = noise-free.
    The noise: one key from ``rng``, then ``counter_normals(key, (N, n, samples), STREAM_ADC)``
    (``(N, n)`` with ``fast_adc``) into ``ir_sensor.adc_sums``; the numba backend computes the
    same normals inside the fused kernel that casts and runs the ADC chain.
    """
    if _resolve_backend(backend) == "numba":
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        if not pose.flags.writeable:  # one numba type signature for every launch
            pose = pose.copy()
        if pose.ndim != 2 or pose.shape[1] != 3:
            raise ValueError(f"pose must be (N, 3), got {pose.shape}")
        n = len(pose)
        d = np.empty((n, params.n_sensors))
        if true_dist is not None:
            d[:] = true_dist
        elif isinstance(walls, WallBatch) and walls.n_envs != n:
            raise ValueError(f"a WallBatch of {walls.n_envs} maps for {n} robots")
        out = _run_plant(None, pose, None, walls, params, None, rng, False, d,
                         do_motion=False, do_cast=true_dist is None)
        return d, out.ir_adc, out.ir
    d = _true_distances(pose, walls, params, "numpy") if true_dist is None else true_dist
    z = None
    if rng is not None:  # the kernel's normals: (N, n, samples), (N, n) with fast_adc
        shape = d.shape if params.fast_adc else d.shape + (int(params.ir.samples.max()),)
        z = counter_normals(draw_key(rng), shape, STREAM_ADC)
    sums = (adc_sums_fast if params.fast_adc else adc_sums)(d, params.ir, None, normals=z)
    return d, sums, adc_to_distance(sums, params.ir)


def reset_rows(
    state: PlantState,
    rows: np.ndarray | slice,
    poses: np.ndarray,
    walls: WallMap | WallBatch,
    params: PlantParams,
    backend: str = "auto",
) -> None:
    """Place robots ``rows`` at ``poses`` (k, 3) at rest, with counters and time zeroed.

    Only those robots are touched (and ray-cast for ``ir_delay``), also with a WallBatch of N
    maps (robot i is always cast against map i).
    """
    idx = np.arange(state.n_envs)[rows]
    state.pose[idx] = poses
    state.wheel[idx] = 0.0
    state.enc_rem[idx] = 0.0
    state.t[idx] = 0.0
    state.seq[idx] = 0
    if len(idx) == 0:
        return
    batch = isinstance(walls, WallBatch)
    if batch and walls.n_envs != state.n_envs:
        raise ValueError(f"a WallBatch of {walls.n_envs} maps for {state.n_envs} robots")
    if _resolve_backend(backend) == "numba":
        d = np.empty((len(idx), params.n_sensors))
        pose = np.ascontiguousarray(state.pose[idx])
        _run_plant(None, pose, None, walls, params, None, None, False, d, do_motion=False,
                   do_cast=True, groups=idx if batch else None, adc=False)
        state.ir_delay[idx] = d
        return
    if batch and len(idx) != state.n_envs:
        walls = WallBatch(walls.lines[idx], walls.visible_from_low[idx], walls.valid[idx])
    state.ir_delay[idx] = _true_distances(state.pose[idx], walls, params, "numpy")


def move_robots(
    pose: np.ndarray,
    delta_robot: np.ndarray,
    walls: WallMap | WallBatch,
    radius: float,
    slide: bool = False,
) -> np.ndarray:
    """Move robots (N, 3) in place by robot-frame displacements (N, 3) with collisions.

    The displacement is integrated with the midpoint heading (``kinematics.motion_model``); the
    translation is swept against the walls and stops at contact (or slides along the wall).
    Returns (N,) bool: contact happened.
    """
    target = motion_model(pose, delta_robot)
    dp = target[:, :2] - pose[:, :2]
    t, normal = sweep_circle(pose[:, :2], dp, radius, walls)
    hit = t < 1.0
    pose[:, :2] += t[:, None] * dp
    if slide and hit.any():
        rest = (1.0 - t)[:, None] * dp
        into = np.minimum(np.sum(rest * normal, axis=1), 0.0)
        rest -= into[:, None] * normal
        t2, _ = sweep_circle(pose[:, :2], rest, radius, walls)
        pose[:, :2] += t2[:, None] * rest
    pose[:, 2] = target[:, 2]
    return hit


def advance_motion(
    state: PlantState,
    refs: np.ndarray,
    walls: WallMap | WallBatch,
    params: PlantParams,
    slip: np.ndarray | None = None,
    backend: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """The ``loop_steps`` speed-loop ticks of one period, in place on ``state.pose`` and
    ``state.wheel`` (steps 1-5 of the module docstring).

    Args:
        refs: (N, 3) rim speed references [m/s].
        slip: (loop_steps, N, 3) ground-slip factors, or None for no slip.

    Returns:
        rim travel (N, 3) over the period [m] (what the encoders count) and collision (N,) bool.
    """
    n = state.n_envs
    if np.shape(refs) != (n, 3):
        raise ValueError(f"refs must be ({n}, 3) wheel speeds [m/s], got {np.shape(refs)}")
    if slip is not None and np.shape(slip) != (params.loop_steps, n, 3):
        raise ValueError(f"slip must be ({params.loop_steps}, {n}, 3), got {np.shape(slip)}")
    if isinstance(walls, WallBatch) and walls.n_envs != n:
        raise ValueError(f"a WallBatch of {walls.n_envs} maps for {n} robots")
    if _resolve_backend(backend) == "numba":
        lines, sel, nsel = _line_selection(walls)
        travel = np.empty((n, 3))
        collision = np.empty(n, dtype=bool)
        w = params.wheels
        run_ranges(
            _motion_nb, split(n, PARALLEL_MIN_ROBOTS), state.pose, state.wheel,
            np.ascontiguousarray(refs, dtype=np.float64),
            np.ones((1, 1, 3)) if slip is None else np.ascontiguousarray(slip), slip is not None,
            params.loop_steps, w.max_speed, w.max_accel * w.loop_dt,
            lag_gain(w.loop_dt, w.motor_tau), w.loop_dt,
            np.ascontiguousarray(params.wheel_inv / params.pose_substeps), params.pose_substeps,
            params.body_radius, params.slide, lines, sel, nsel, int(isinstance(walls, WallBatch)),
            np.empty((n, max(lines.shape[1], 1)), dtype=np.int64), travel, collision,
        )
        return travel, collision
    dt = params.wheels.loop_dt
    travel = np.zeros((n, 3))
    collision = np.zeros(n, dtype=bool)
    inv_t = (params.wheel_inv / params.pose_substeps).T
    for k in range(params.loop_steps):
        motor_step(state.wheel, refs, params.wheels, out=state.wheel)
        rim = state.wheel * dt
        travel += rim  # what the encoders see
        ground = rim * slip[k] if slip is not None else rim
        delta = ground @ inv_t  # inverse of eq. 13, robot frame, per substep
        for _ in range(params.pose_substeps):
            collision |= move_robots(state.pose, delta, walls, params.body_radius, params.slide)
    return travel, collision


def _wheel_tick_impl(wheel, refs, r, j, vmax, dv_max, gain):  # pragma: no cover
    # numba twin of motors.motor_step for one wheel; updates wheel[r, j], returns the new speed
    target = min(max(refs[r, j], -vmax), vmax)
    dv = (target - wheel[r, j]) * gain
    dv = min(max(dv, -dv_max), dv_max)
    v = min(max(wheel[r, j] + dv, -vmax), vmax)
    wheel[r, j] = v
    return v


def _motion_row_impl(r, g, pose, wheel, refs, slip, has_slip, ticks, vmax, dv_max, gain, dt,
                     inv_s, substeps, radius, slide, lines, sel, nsel, cand):  # pragma: no cover
    # numba twin of the numpy loop in advance_motion for robot r against wall group g (same
    # arithmetic); updates pose[r] and wheel[r], returns the rim travel and the contact flag
    x = pose[r, 0]
    y = pose[r, 1]
    th = pose[r, 2]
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
    for k in range(ticks):
        u0 = _wheel_tick(wheel, refs, r, 0, vmax, dv_max, gain) * dt
        u1 = _wheel_tick(wheel, refs, r, 1, vmax, dv_max, gain) * dt
        u2 = _wheel_tick(wheel, refs, r, 2, vmax, dv_max, gain) * dt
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
            a = th + d2
            th = _wrap(a)  # wrap_angle, bit for bit, without fmod on (-3 pi, 3 pi)
    pose[r, 0] = x
    pose[r, 1] = y
    pose[r, 2] = th
    return tr0, tr1, tr2, hit


def _motion_impl(r0, r1, pose, wheel, refs, slip, has_slip, ticks, vmax, dv_max, gain, dt,
                 inv_s, substeps, radius, slide, lines, sel, nsel, per_env, scratch, travel,
                 collision):  # pragma: no cover
    # numba twin of the numpy loop in advance_motion for robots r0..r1-1, one per iteration
    # (views without a reference count, as in _plant_impl)
    pose, wheel, refs, slip, inv_s = _nc(pose), _nc(wheel), _nc(refs), _nc(slip), \
        _nc(inv_s)
    lines, sel, nsel, scratch = _nc(lines), _nc(sel), _nc(nsel), _nc(scratch)
    travel, collision = _nc(travel), _nc(collision)
    for r in range(r0, r1):
        g = r * per_env  # per_env: 1 with one map per robot, 0 with a shared map
        tr0, tr1, tr2, hit = _motion_row(r, g, pose, wheel, refs, slip, has_slip, ticks, vmax,
                                         dv_max, gain, dt, inv_s, substeps, radius, slide,
                                         lines, sel, nsel, scratch[r])
        travel[r, 0] = tr0
        travel[r, 1] = tr1
        travel[r, 2] = tr2
        collision[r] = hit


# --- counter-based normals (ADC and slip noise, generated inside the kernel) -----------------
# Normal number f of a stream (f = flat C-order index into the period's (N, n, S) ADC noise or
# (N, loop_steps, 3) slip noise, S = the largest sample count, 1 with fast_adc) is a pure
# function of (key, stream, f): no state is carried from one number to the next, so the values
# do not depend on the thread count or on the order the robots run in. The key is one
# ``rng.integers`` draw per period and stream (``draw_key``).
#
# Uniform bits: h(c) = mix(key ^ mix((c + 1) * GAMMA)) on the 64-bit counter c = stream << 58 |
# f << 6 | s (s = 0, 1, ... the draws one normal uses), mix = splitmix64's finalizer (a
# bijection of uint64 with full avalanche). Hashing the counter before the key enters keeps two
# keys from giving shifted copies of one sequence (as key + c * GAMMA would).
# Normal: Marsaglia & Tsang's ziggurat (J. Stat. Softw. 5(8), 2000; 128 layers, exact by
# rejection): layer iz = h & 127, signed value hz = h >> 8 (56 bits, arithmetic shift); return
# hz * w[iz] when |hz| < k[iz] (98.8 % of draws, integer compare and one multiply), else the
# wedge test or the tail beyond r = 3.44 with further draws s = 1, 2, ...

STREAM_ADC = 0  # counter stream of the ADC sample noise
STREAM_SLIP = 1  # counter stream of the wheel-slip noise
_GAMMA = np.uint64(0x9E3779B97F4A7C15)  # splitmix64 increment (golden ratio)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)  # splitmix64 finalizer multipliers (Stafford mix 13)
_MIX2 = np.uint64(0x94D049BB133111EB)
_U53 = 2.0 ** -53
_ZIG_R = 3.442619855899  # start of the ziggurat's tail
_ZIG_V = 9.91256303526217e-3  # area of each of the 128 layers


def _zig_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ziggurat tables (Marsaglia & Tsang's zigset, with 2^55 in place of 2^31): k (int64
    thresholds on |hz|), w (hz -> x scale), f (exp(-x^2 / 2) at the layer edges)."""
    m1 = 2.0 ** 55
    k = np.zeros(128, dtype=np.int64)
    w = np.zeros(128)
    f = np.zeros(128)
    dn = tn = _ZIG_R
    q = _ZIG_V / math.exp(-0.5 * dn * dn)
    k[0] = int(dn / q * m1)
    w[0] = q / m1
    w[127] = dn / m1
    f[0] = 1.0
    f[127] = math.exp(-0.5 * dn * dn)
    for i in range(126, 0, -1):
        dn = math.sqrt(-2.0 * math.log(_ZIG_V / dn + math.exp(-0.5 * dn * dn)))
        k[i + 1] = int(dn / tn * m1)
        tn = dn
        f[i] = math.exp(-0.5 * dn * dn)
        w[i] = dn / m1
    for a in (k, w, f):
        a.setflags(write=False)
    return k, w, f


_ZIG_K, _ZIG_W, _ZIG_F = _zig_tables()


def _mix_impl(z):  # pragma: no cover - numba twin of _mix_np (uint64 in, uint64 out)
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def _bits_impl(key, c):  # pragma: no cover - numba twin of _bits_np
    return _mix(key ^ _mix((c + np.uint64(1)) * _GAMMA))


def _normal_impl(key, stream, f):  # pragma: no cover
    # numba twin of counter_normals: normal number f of the stream (int) under key (uint64).
    # Inlined at every draw is only the ziggurat's common case (98.8 %); the rare rest is a
    # call (_normal_slow): inlined too, its loops and libm calls made the fused kernel's ADC
    # loop ~9 % slower (measured alone, 548 vs 500 ns for a robot's 60 samples)
    base = (np.uint64(stream) << np.uint64(58)) | (np.uint64(f) << np.uint64(6))
    h = _bits(key, base)
    iz = np.int64(h & np.uint64(127))
    hz = np.int64(h) >> np.int64(8)
    if abs(hz) < _ZIG_K[iz]:
        return hz * _ZIG_W[iz]
    return _normal_slow(key, base, h)


def _normal_slow_impl(key, base, h):  # pragma: no cover
    # the ziggurat from draw s = 0 (bits h of counter base) on, when its common case failed
    s = np.uint64(0)
    while True:
        iz = np.int64(h & np.uint64(127))
        hz = np.int64(h) >> np.int64(8)
        x = hz * _ZIG_W[iz]
        if abs(hz) < _ZIG_K[iz]:
            return x
        if iz == 0:  # the tail beyond r
            while True:
                s += np.uint64(1)
                u1 = (np.float64(_bits(key, base | s) >> np.uint64(11)) + 1.0) * _U53
                s += np.uint64(1)
                u2 = (np.float64(_bits(key, base | s) >> np.uint64(11)) + 1.0) * _U53
                xt = -np.log(u1) / _ZIG_R
                y = -np.log(u2)
                if y + y >= xt * xt:
                    return _ZIG_R + xt if hz > 0 else -_ZIG_R - xt
        s += np.uint64(1)
        u = np.float64(_bits(key, base | s) >> np.uint64(11)) * _U53
        if _ZIG_F[iz] + u * (_ZIG_F[iz - 1] - _ZIG_F[iz]) < np.exp(-0.5 * x * x):
            return x
        s += np.uint64(1)
        h = _bits(key, base | s)


def _mix_np(z: np.ndarray) -> np.ndarray:
    """splitmix64's finalizer on a uint64 array (wrapping arithmetic)."""
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def _bits_np(key: np.uint64, c: np.ndarray) -> np.ndarray:
    """The 64 uniform bits of counters c (uint64 array)."""
    return _mix_np(key ^ _mix_np((c + np.uint64(1)) * _GAMMA))


def draw_key(rng: np.random.Generator) -> np.uint64:
    """One period's 64-bit noise key from ``rng``: its next raw 64-bit output, the value
    ``rng.integers(0, 2**64, dtype=np.uint64)`` returns, at a fifth of the cost."""
    return np.uint64(rng.bit_generator.random_raw())


def counter_normals(key: int | np.uint64, shape: tuple[int, ...], stream: int) -> np.ndarray:
    """Standard normals of ``shape`` from the counter-based generator (numpy reference).

    Element f (flat C-order index) is a function of (key, stream, f) only; the fused kernel
    computes the same numbers in place (see the comment above ``_zig_tables``). Vectorized: the
    ziggurat's rare slow cases are redone on the shrinking set of pending elements.
    """
    if not 0 <= stream < 64:
        raise ValueError(f"stream must be in [0, 64), got {stream}")
    key = np.uint64(key)
    size = math.prod(shape)
    if size >= 2**52:
        raise ValueError(f"too many normals for the counter: {size}")
    z = np.empty(size)
    pend = np.arange(size)
    base = (np.uint64(stream) << np.uint64(58)) | (pend.astype(np.uint64) << np.uint64(6))
    s = np.zeros(size, dtype=np.uint64)
    h = _bits_np(key, base)
    while pend.size:
        iz = (h & np.uint64(127)).astype(np.intp)
        hz = h.view(np.int64) >> np.int64(8)
        x = hz * _ZIG_W[iz]
        fast = np.abs(hz) < _ZIG_K[iz]
        z[pend[fast]] = x[fast]
        tail = ~fast & (iz == 0)
        if tail.any():
            z[pend[tail]] = _tail_np(key, base[tail], s[tail], hz[tail] > 0)
        wedge = ~fast & (iz != 0)
        pend, base, s, iz, x = pend[wedge], base[wedge], s[wedge] + np.uint64(1), iz[wedge], \
            x[wedge]
        u = (_bits_np(key, base | s) >> np.uint64(11)).astype(np.float64) * _U53
        ok = _ZIG_F[iz] + u * (_ZIG_F[iz - 1] - _ZIG_F[iz]) < np.exp(-0.5 * x * x)
        z[pend[ok]] = x[ok]
        pend, base, s = pend[~ok], base[~ok], s[~ok] + np.uint64(1)
        h = _bits_np(key, base | s)
    return z.reshape(shape)


def _tail_np(key: np.uint64, base: np.ndarray, s: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """The ziggurat's tail beyond r for the pending elements (counters base | s, s going on)."""
    out = np.empty(len(base))
    todo = np.arange(len(base))
    while todo.size:
        s = s + np.uint64(1)
        u1 = ((_bits_np(key, base | s) >> np.uint64(11)).astype(np.float64) + 1.0) * _U53
        s = s + np.uint64(1)
        u2 = ((_bits_np(key, base | s) >> np.uint64(11)).astype(np.float64) + 1.0) * _U53
        xt = -np.log(u1) / _ZIG_R
        y = -np.log(u2)
        ok = y + y >= xt * xt
        out[todo[ok]] = np.where(pos[ok], _ZIG_R + xt[ok], -_ZIG_R - xt[ok])
        todo, base, s, pos = todo[~ok], base[~ok], s[~ok], pos[~ok]
    return out


def _slip_row_impl(slip, r, ticks, key, slip_std):  # pragma: no cover
    # numba twin of the slip factors of robot r: slip[k, r, j] = 1 + slip_std z, z = normal
    # (r * ticks + k) * 3 + j of the slip stream (motors.slip_factors with those normals)
    base = r * ticks * 3
    for k in range(ticks):
        for j in range(3):
            slip[k, r, j] = 1.0 + slip_std * _normal(key, STREAM_SLIP, base + 3 * k + j)


# columns of the packed sensor constants (_plant_consts)
_K1, _K2, _VK, _VD, _VREF, _AMAX, _NS, _DMIN, _DMAX, _DPEAK, _FV, _FW = range(12)


def _adc_one_impl(d, irc, j, key, base, mode):  # pragma: no cover
    """numba twin of ir_sensor.adc_sums (mode 1: exact chain, sample k with the ADC-stream
    normal base + k), adc_sums_fast (mode 2: the one normal base) and the noise-free chain
    (mode 0) for one reading of sensor j at true distance d [m]; returns (sum, distance [m] or
    NaN). The normals are counter_normals(key, ..., STREAM_ADC) computed in place. Same
    arithmetic in the same order; only the fold-back exp (below d_min) is libm's where numpy
    may differ by an ulp, which moves a sum only on an exact rounding tie."""
    k1 = irc[j, _K1]
    k2 = irc[j, _K2]
    amax = irc[j, _AMAX]
    ns = irc[j, _NS]
    # voltage(): negative -> 0, NaN -> inf (no wall)
    if d >= 0.0:
        dd = d
    elif np.isnan(d):
        dd = np.inf
    else:
        dd = 0.0
    if dd < irc[j, _DMIN]:
        z = (dd - irc[j, _DPEAK]) / irc[j, _FW]
        v = irc[j, _FV] * np.exp(-0.5 * z * z)  # fold-back
    else:
        v = 1.0 / (k2 * dd + k1)  # eq. 2 inverted
    scale = amax / irc[j, _VREF]  # counts per volt
    if mode == 0:
        cnt = min(max(np.rint(v * scale), 0.0), amax)
        total = cnt * ns
    else:
        df = d if np.isfinite(d) else 0.0
        var_v = irc[j, _VD] * df + irc[j, _VK]  # voltage_variance
        if mode == 1:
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
            x = _normal(key, STREAM_ADC, base) * np.sqrt(ns * var_s + (ns - 1.0) / 12.0) + ns * scale * v
            total = min(max(np.rint(x), 0.0), ns * amax)
    # adc_to_distance: eq. 1 then eq. 2, NaN outside [d_min, d_max]. Selects, not branches:
    # whether a reading is valid is data (~80 % are), and the mispredicted branches cost a
    # robot-step ~60 ns (measured alone, 217 vs 159 ns for six readings; the whole step 1.8 %)
    volts = irc[j, _VREF] * total / (ns * amax)  # eq. 1
    nz = volts != 0.0
    dist = (1.0 / (volts if nz else 1.0) - k1) / k2  # eq. 2
    ok = nz & (dist >= irc[j, _DMIN]) & (dist <= irc[j, _DMAX])
    return total, dist if ok else np.nan


def _plant_impl(r0, r1, pose, wheel, enc_rem, seq, t, ir_delay, refs, slip, has_slip, slip_key,
                slip_std, do_motion, ticks, vmax, dv_max, gain, dt, inv_s, substeps, radius,
                slide, lines, sel, nsel, grp, scratch, mpc, period, do_cast, c, lo, hi, idx,
                off, mounts, irc, adc_key, stride, mode, latency, counts, ir_true, ir_adc, ir,
                collision):  # pragma: no cover
    # the plant step of robots r0..r1-1, one per iteration (_plant_row, its arguments grouped),
    # on views without a reference count (arena.uncounted: else the grouped arrays' counts are
    # touched per robot, contended between threads; 0.92 -> 1.36-1.56 M robot-steps/s on two)
    pose, wheel, enc_rem, seq, t, ir_delay = (_nc(pose), _nc(wheel), _nc(enc_rem),
                                              _nc(seq), _nc(t), _nc(ir_delay))
    refs, slip, lines, sel, nsel, grp = (_nc(refs), _nc(slip), _nc(lines), _nc(sel),
                                         _nc(nsel), _nc(grp))
    scratch, c, lo, hi, idx, off = (_nc(scratch), _nc(c), _nc(lo), _nc(hi), _nc(idx),
                                    _nc(off))
    inv_s, mounts, irc = _nc(inv_s), _nc(mounts), _nc(irc)
    counts, ir_true, ir_adc, ir, collision = (_nc(counts), _nc(ir_true), _nc(ir_adc),
                                              _nc(ir), _nc(collision))
    state = (pose, wheel, enc_rem, seq, t, ir_delay)
    flags = (do_motion, do_cast, latency, has_slip, mode)
    noise = (slip, slip_key, slip_std, adc_key, stride)
    motor = (ticks, vmax, dv_max, gain, dt, inv_s, substeps, radius, slide, mpc, period)
    walls = (lines, sel, nsel, grp, c, lo, hi, idx, off)
    out = (counts, ir_true, ir_adc, ir, collision)
    for r in range(r0, r1):
        _plant_row(r, state, refs, flags, noise, motor, walls, scratch, mounts, irc, out)


def _plant_row_impl(r, state, refs, flags, noise, motor, walls, scratch, mounts, irc,
                    out):  # pragma: no cover
    """The whole plant step of robot r: motion (steps 1-5), encoders, sensor rays, ray cast
    (eq. 6-8) and the ADC chain (eq. 1-2). The arguments come in groups (a call of more than 30
    arguments compiles to a ``*args`` call, which numba cannot inline):

    - state ``(pose, wheel, enc_rem, seq, t, ir_delay)``, updated; refs (N, 3) [m/s];
    - flags ``(do_motion, do_cast, latency, has_slip, mode)``: with do_motion False only the
      readings at the current pose (sense); with do_cast False ir_true holds the distances;
      mode as in _adc_one (-1: distances only);
    - noise ``(slip, slip_key, slip_std, adc_key, stride)``: with has_slip the slip factors of
      robot r are written into slip[:, r] (its own slice) from slip_key first; the ADC noise
      comes from adc_key (stride normals per reading, _readings_row);
    - motor ``(ticks, vmax, dv_max, gain, dt, inv_s, substeps, radius, slide, mpc, period)``;
    - walls ``(lines, sel, nsel, grp, c, lo, hi, idx, off)`` (sweep selection, cast sets);
    - scratch (N, L) int64 candidate lines; mounts (n, 5), irc: the sensor constants;
    - out ``(counts, ir_true, ir_adc, ir, collision)``, written for robot r.
    """
    pose, wheel, enc_rem, seq, t, ir_delay = state
    do_motion, do_cast, latency, has_slip, mode = flags
    slip, slip_key, slip_std, adc_key, stride = noise
    ticks, vmax, dv_max, gain, dt, inv_s, substeps, radius, slide, mpc, period = motor
    lines, sel, nsel, grp, c, lo, hi, idx, off = walls
    counts, ir_true, ir_adc, ir, collision = out
    g = grp[r]
    if do_motion:
        if has_slip:
            _slip_row(slip, r, ticks, slip_key, slip_std)
        tr0, tr1, tr2, hit = _motion_row(r, g, pose, wheel, refs, slip, has_slip, ticks,
                                         vmax, dv_max, gain, dt, inv_s, substeps, radius,
                                         slide, lines, sel, nsel, scratch[r])
        collision[r] = hit
        for j in range(3):  # motors.encoder_counts
            tr = tr0 if j == 0 else (tr1 if j == 1 else tr2)
            acc = tr / mpc + enc_rem[r, j]
            whole = np.floor(acc)
            counts[r, j] = np.int64(whole)
            enc_rem[r, j] = acc - whole
        seq[r] += 1
        t[r] = seq[r] * period  # after seq += 1: no drift from summing T
    _readings_row(r, g, pose, mounts, irc, (c, lo, hi, idx, off), do_cast, latency, mode,
                  adc_key, stride, 0, ir_true, ir_delay, ir_adc, ir)


def _readings_row_impl(r, g, pose, mounts, irc, cast, do_cast, latency, mode, adc_key, stride,
                       shift, ir_true, ir_delay, ir_adc, ir):  # pragma: no cover
    """Robot r's IR readings at its pose: the ray cast (eq. 6-8, with do_cast; else ir_true
    holds the distances) against cast sets ``(c, lo, hi, idx, off)`` of group g, then the ADC
    chain (eq. 1-2; mode as in _adc_one, -1: distances only) on them, or with latency on the
    previous period's distances (ir_delay, then set to these). Reading j takes the ADC-stream
    normals from ``(r n + j) stride + shift`` on (shift != 0: robot r numbered as another row)."""
    c, lo, hi, idx, off = cast
    ns = mounts.shape[0]
    if do_cast:  # raycast.sensor_rays + cast_rays
        x = pose[r, 0]
        y = pose[r, 1]
        th = pose[r, 2]
        ct = np.cos(th)
        st = np.sin(th)
        for j in range(ns):
            ox = x + ct * mounts[j, 0] - st * mounts[j, 1]
            oy = y + st * mounts[j, 0] + ct * mounts[j, 1]
            # the beam (cos, sin)(theta + mount angle) by the angle sum, from the mount's
            # precomputed cos and sin (columns 3, 4): no trigonometry per beam
            ux = ct * mounts[j, 3] - st * mounts[j, 4]
            uy = st * mounts[j, 3] + ct * mounts[j, 4]
            best, _bi = _cast_one(ox, oy, ux, uy, c, lo, hi, idx, off, g)
            ir_true[r, j] = best
    for j in range(ns if mode >= 0 else 0):  # mode -1: distances only
        d = ir_true[r, j]
        if latency:
            d = ir_delay[r, j]
            ir_delay[r, j] = ir_true[r, j]
        total, dist = _adc_one(d, irc, j, adc_key, (r * ns + j) * stride + shift, mode)
        ir_adc[r, j] = np.int64(total)
        ir[r, j] = dist


if HAVE_NUMBA:
    import numba as _numba

    # the row functions are inlined into their callers (numba IR inlining): as calls, each one
    # re-read its ~40 array arguments and counted references on them; inlined, the fused core
    # ran ~30 % faster (A/B in one process, docs/benchmarks.md)
    _inline = _numba.njit(cache=True, inline="always")
    _wheel_tick = _inline(_wheel_tick_impl)
    _motion_row = _inline(_motion_row_impl)
    _adc_one = _inline(_adc_one_impl)
    _wrap = _numba.njit(cache=True, error_model="numpy")(wrap_angle_scalar)
    # the hash inlined at each draw: left to LLVM, the fused kernel's ten draw sites stayed
    # calls (its assembly), and a call spills the caller's live floating-point values, all of
    # which the x86-64 calling convention clobbers (one thread, N = 4096: 7.65-7.89 vs
    # 7.79-8.17 ms a step, alternating runs)
    _mix = _inline(_mix_impl)
    _bits = _inline(_bits_impl)
    _normal_slow = _numba.njit(cache=True)(_normal_slow_impl)
    _normal = _inline(_normal_impl)
    _slip_row = _inline(_slip_row_impl)
    _readings_row = _inline(_readings_row_impl)
    _plant_row = _inline(_plant_row_impl)
    _motion_nb = _numba.njit(cache=True, nogil=True)(_motion_impl)
    _plant_nb = _numba.njit(cache=True, nogil=True)(_plant_impl)
else:  # pragma: no cover
    _wheel_tick = _motion_row = _adc_one = _motion_nb = _plant_nb = None
    _wrap = _mix = _bits = _normal = _normal_slow = _slip_row = _readings_row = _plant_row = None


def plant_step_batch(
    state: PlantState,
    refs: np.ndarray,
    walls: WallMap | WallBatch,
    params: PlantParams,
    slip_rng: np.random.Generator | None = None,
    sensor_rng: np.random.Generator | None = None,
    ir_latency: bool = False,
    backend: str = "auto",
) -> PlantOutput:
    """Advance N robots by one control period in place (see the module docstring).

    Args:
        state: the robots; modified in place.
        refs: (N, 3) rim speed references [m/s].
        walls: WallMap or WallBatch of N maps.
        params: the robot constants.
        slip_rng: slip noise stream (None or ``params.slip_std == 0``: no slip).
        sensor_rng: IR noise stream (None: noise-free readings).
        ir_latency: report the previous frame's distances (one-period sensor delay).
        backend: "auto" (numba when importable), "numpy" or "numba", for the motion and the
            ray cast.
    """
    refs = np.asarray(refs, dtype=np.float64)
    n = state.n_envs
    if refs.shape != (n, 3):
        raise ValueError(f"refs must be ({n}, 3) wheel speeds [m/s], got {refs.shape}")
    if not np.all(np.isfinite(refs)):
        raise ValueError("wheel speed references must be finite")
    slipping = slip_rng is not None and params.slip_std > 0.0
    if _resolve_backend(backend) == "numba":
        if isinstance(walls, WallBatch) and walls.n_envs != n:
            raise ValueError(f"a WallBatch of {walls.n_envs} maps for {n} robots")
        slip_key = draw_key(slip_rng) if slipping else None  # slip first, then the ADC key
        if not refs.flags.writeable or not refs.flags.c_contiguous:  # one numba signature
            refs = refs.copy()
        return _run_plant(state, state.pose, refs, walls, params, slip_key,
                          sensor_rng, ir_latency, np.empty((n, params.n_sensors)),
                          do_motion=True, do_cast=True)
    slip = None
    if slipping:  # normal (r * loop_steps + k) * 3 + j of the slip stream for slip[k, r, j]
        z = counter_normals(draw_key(slip_rng), (n, params.loop_steps, 3), STREAM_SLIP)
        slip = slip_factors(None, (params.loop_steps, n, 3), params.slip_std,
                            normals=z.transpose(1, 0, 2))
    travel, collision = advance_motion(state, refs, walls, params, slip, backend)
    counts, state.enc_rem[:] = encoder_counts(travel, state.enc_rem, params.metres_per_count)
    state.seq += 1
    state.t[:] = state.seq * params.period  # after seq += 1: no drift from summing T
    d_now = _true_distances(state.pose, walls, params, backend)
    if ir_latency:
        d_read = state.ir_delay.copy()
        state.ir_delay[:] = d_now
    else:
        d_read = d_now
    _, sums, dist = sense(state.pose, walls, params, sensor_rng, true_dist=d_read,
                          backend="numpy")
    return PlantOutput(counts, d_now, sums, dist, collision)


# --- the fused numba plant step: constants, buffers, launch ------------------------------------

_CONSTS: weakref.WeakKeyDictionary[PlantParams, tuple] = weakref.WeakKeyDictionary()
_LOCAL = threading.local()  # scratch buffers per thread: plants in two threads never share one


def _buffers() -> dict[tuple, np.ndarray]:
    bufs = getattr(_LOCAL, "buffers", None)
    if bufs is None:
        bufs = _LOCAL.buffers = {}
    return bufs


def _buffer(name: str, shape: tuple[int, ...], dtype: type = np.float64) -> np.ndarray:
    """A reused scratch array (noise draws, candidate lists): never returned to callers."""
    bufs = _buffers()
    key = (name, shape, dtype)
    buf = bufs.get(key)
    if buf is None:
        if len(bufs) > 16:  # many shapes in one process (tests): start over
            bufs.clear()
        buf = bufs[key] = np.empty(shape, dtype=dtype)
    return buf


def _index(name: str, n: int, per_env: bool) -> np.ndarray:
    """Wall group of each robot: 0..n-1 with one map per robot, zeros with a shared map."""
    bufs = _buffers()
    key = (name, (n,), per_env)
    g = bufs.get(key)
    if g is None:
        # writable like every other index array passed: one numba type signature
        g = bufs[key] = np.arange(n, dtype=np.int64) if per_env else np.zeros(n, dtype=np.int64)
    return g


def _plant_consts(params: PlantParams) -> tuple:
    """The kernel's constants of ``params`` (computed once per PlantParams object)."""
    k = _CONSTS.get(params)
    if k is None:
        w, m = params.wheels, params.ir
        irc = np.column_stack([m.k1, m.k2, m.var_k, m.var_d, m.vref, m.adc_max, m.samples,
                               m.d_min, m.d_max, m.d_peak, m.fold_v, m.fold_w]).astype(np.float64)
        k = (float(w.max_speed), float(w.max_accel * w.loop_dt),
             float(lag_gain(w.loop_dt, w.motor_tau)), float(w.loop_dt),
             np.ascontiguousarray(params.wheel_inv / params.pose_substeps),
             _mounts_with_directions(params.mounts), np.ascontiguousarray(irc),
             int(m.samples.max()))
        _CONSTS[params] = k
    return k


def _mounts_with_directions(mounts: np.ndarray) -> np.ndarray:
    """(n, 5) sensor mounts x, y, angle [m, m, rad] (robot frame) with cos and sin of the angle
    (the kernel turns beams by the angle-sum formula instead of a cos and a sin per beam)."""
    m = np.asarray(mounts, dtype=np.float64)
    return np.ascontiguousarray(np.column_stack([m, np.cos(m[:, 2]), np.sin(m[:, 2])]))


def _run_plant(
    state: PlantState | None,
    pose: np.ndarray,
    refs: np.ndarray | None,
    walls: WallMap | WallBatch,
    params: PlantParams,
    slip_key: np.uint64 | None,
    sensor_rng: np.random.Generator | None,
    ir_latency: bool,
    ir_true: np.ndarray,
    do_motion: bool,
    do_cast: bool,
    groups: np.ndarray | None = None,
    adc: bool = True,
) -> PlantOutput:
    """Launch the fused kernel on ``pose`` (N, 3): the plant step (``do_motion``, on ``state``)
    or only the readings (``ir_true`` holds the distances when not ``do_cast``; ``adc`` False:
    only the distances, the other outputs are left unset). ``slip_key`` None: no slip; the ADC
    key is drawn here from ``sensor_rng``."""
    n = len(pose)
    ns = params.n_sensors
    vmax, dv_max, gain, dt, inv_s, mounts, irc, s_max = _plant_consts(params)
    per_env = isinstance(walls, WallBatch)
    if groups is None:
        groups = _index("groups", n, per_env)
    if do_motion or do_cast:
        lines, sel, nsel = _line_selection(walls)
        c, lo, hi, idx, off = _prepared(walls)
    else:
        lines, sel, nsel, c, lo, hi, idx, off = _NO_WALLS
    if do_motion:
        scratch = _buffer("cand", (n, max(lines.shape[1], 1)), np.int64)
        st = state
    else:
        scratch = np.zeros((1, 1), dtype=np.int64)
        st = _DUMMY
    adc_key = np.uint64(0)
    if not adc:
        mode = -1
    elif sensor_rng is None:
        mode = 0
    else:
        mode = 2 if params.fast_adc else 1
        adc_key = draw_key(sensor_rng)  # all of the period's ADC noise from one key
    stride = 1 if params.fast_adc else s_max
    has_slip = slip_key is not None and do_motion
    # filled by the kernel, row r by the thread that moves robot r
    slip = _buffer("slip", (params.loop_steps, n, 3)) if has_slip else np.ones((1, 1, 3))
    out = PlantOutput(np.zeros((n, 3), dtype=np.int64), ir_true,
                      np.empty((n, ns), dtype=np.int64), np.empty((n, ns)),
                      np.zeros(n, dtype=bool))
    run_ranges(
        _plant_nb, split(n, PARALLEL_MIN_ROBOTS), pose, st.wheel, st.enc_rem, st.seq, st.t,
        st.ir_delay, _DUMMY.wheel if refs is None else refs,
        slip, has_slip, np.uint64(0) if slip_key is None else np.uint64(slip_key),
        float(params.slip_std), do_motion, params.loop_steps, vmax, dv_max, gain, dt, inv_s,
        params.pose_substeps, params.body_radius, params.slide, lines, sel, nsel, groups, scratch,
        params.metres_per_count, params.period, do_cast, c, lo, hi, idx, off, mounts, irc,
        adc_key, stride, mode, bool(ir_latency and do_motion), out.encoders, out.ir_true,
        out.ir_adc, out.ir, out.collision,
    )
    return out


_DUMMY = PlantState.zeros(1, 1)  # placeholder state arrays for the readings-only launches
# placeholder walls of the same numba types as the real ones (read-only lines, as WallMap's)
_NO_WALLS = (np.zeros((1, 1, 4)), np.zeros((1, 1), dtype=np.int64), np.zeros(1, dtype=np.int64),
             np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1), dtype=np.int64),
             np.zeros((1, 1), dtype=np.int64))
_NO_WALLS[0].setflags(write=False)


class SimPlant:
    """The simulated robot as a plant: ``reset(pose) -> RobotFrame``, ``step(refs) -> RobotFrame``.

    Args:
        world: walls, robot and default start pose.
        rng: the only source of randomness; two child streams (sensor noise, slip) are spawned.
        sensor_noise: add the GP2D120 noise (quantization always applies).
        slip: apply wheel slip with ``slip_std`` (default ``robot.wheels.slip_std``).
        ir_latency: IR readings one period late.
        robot: overrides ``world.robot``.
        slip_std: overrides the robot's slip std [-].
        pose_substeps: pose/collision substeps per 10 ms speed-loop tick.
        slide: slide along walls on contact instead of stopping.
        backend: "auto", "numpy" or "numba" for the physics kernels.
    """

    def __init__(
        self,
        world: World,
        rng: np.random.Generator,
        sensor_noise: bool = True,
        slip: bool = True,
        ir_latency: bool = False,
        *,
        robot: RobotParams | None = None,
        slip_std: float | None = None,
        pose_substeps: int = 1,
        slide: bool = False,
        backend: str = "auto",
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        self.world = world
        self.robot = world.robot if robot is None else robot
        self.params = PlantParams.from_robot(self.robot, slip_std, pose_substeps, slide)
        self.walls = world.walls
        self.sensor_noise = sensor_noise
        self.slip = slip
        self.ir_latency = ir_latency
        self.backend = _resolve_backend(backend)
        self._sensor_rng, self._slip_rng = rng.spawn(2)
        self._state = PlantState.zeros(1, self.params.n_sensors)
        self._ir_true = np.full(self.params.n_sensors, np.inf)
        self._started = False

    @property
    def period(self) -> float:
        return self.params.period

    @property
    def pose(self) -> np.ndarray:
        """(3,) true pose (x, y, theta) [m, m, rad], a copy."""
        return self._state.pose[0].copy()

    @property
    def ir_true(self) -> np.ndarray:
        """(n,) exact distances [m] at the last frame's pose (inf = no wall within range)."""
        return self._ir_true.copy()

    @property
    def wheel_speeds(self) -> np.ndarray:
        """(3,) actual rim speeds [m/s], a copy."""
        return self._state.wheel[0].copy()

    @property
    def state(self) -> PlantState:
        """The N = 1 batched state (live, not a copy)."""
        return self._state

    def reset(self, pose: np.ndarray | None = None) -> RobotFrame:
        """Put the robot at ``pose`` (default ``world.start``) at rest; return the first frame
        (zero encoder increments, readings at that pose, t = 0, seq = 0)."""
        p = self.world.start if pose is None else np.asarray(pose, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"pose must be a finite (3,) (x, y, theta), got {p!r}")
        reset_rows(self._state, slice(None), p[None], self.walls, self.params, self.backend)
        rng = self._sensor_rng if self.sensor_noise else None
        d, sums, dist = sense(self._state.pose, self.walls, self.params, rng,
                              true_dist=self._state.ir_delay.copy(), backend=self.backend)
        self._started = True
        return self._frame(np.zeros(3, dtype=np.int64), d[0], sums[0], dist[0], False)

    def step(self, wheel_refs: np.ndarray) -> RobotFrame:
        """Advance one period (``robot.period``) with rim speed references (3,) [m/s]."""
        if not self._started:
            raise RuntimeError("SimPlant.step() before reset()")
        refs = np.asarray(wheel_refs, dtype=np.float64)
        if refs.shape != (3,):
            raise ValueError(f"wheel_refs must be (3,) rim speeds [m/s], got shape {refs.shape}")
        out = plant_step_batch(
            self._state,
            refs[None],
            self.walls,
            self.params,
            slip_rng=self._slip_rng if self.slip else None,
            sensor_rng=self._sensor_rng if self.sensor_noise else None,
            ir_latency=self.ir_latency,
            backend=self.backend,
        )
        return self._frame(out.encoders[0], out.ir_true[0], out.ir_adc[0], out.ir[0],
                           bool(out.collision[0]))

    def close(self) -> None:
        """Nothing to release (plant interface)."""

    def _frame(self, enc, d_true, sums, dist, collision) -> RobotFrame:
        self._ir_true = np.array(d_true, dtype=np.float64)
        s = self._state
        return RobotFrame(
            t=float(s.t[0]),
            seq=int(s.seq[0]),
            encoders=np.array(enc, dtype=np.int64),
            ir_adc=np.array(sums, dtype=np.int64),
            ir=np.array(dist, dtype=np.float64),
            collision=collision,
            true_pose=s.pose[0].copy(),
        )

