"""The simulated plant as a numba-free reference: motors, encoders, motion, collisions, IR.

Everything one control period (40 ms) does to N robots, over numpy arrays; ``SimPlant`` (the sim
server, the robot emulator) runs on it, and the fused engine (``omni_env.engine``) is held equal
to it (tests/test_engine_equality.py).

- :class:`PlantParams` (frozen): everything the step needs, derived once from a ``RobotParams``
  (``PlantParams.from_robot(robot, slip_std=None, pose_substeps=1, slide=False,
  fast_adc=False)``; ``fast_adc=True`` draws one normal per reading instead of ten, see
  ``ir_sensor.adc_sums_fast``), or ``PlantParams.from_truth(true_robot)`` for a true robot of
  ``omni_env.randomization`` (true per-wheel kinematics, motors, sensor fits and mounts).
- :class:`PlantState` (mutable arrays, N robots): ``pose (N, 3)`` true (x, y, theta) world frame
  [m, m, rad]; ``wheel (N, 3)`` actual rim speeds [m/s]; ``enc_rem (N, 3)`` fractional encoder
  counts carried [0, 1); ``t (N,)`` time [s]; ``seq (N,)`` frame counters; ``ir_delay (N, n)``
  true distances of the previous frame (used only with ``ir_latency``). ``PlantState.zeros(N, n)``.
- :func:`reset_rows(state, rows, poses, walls, params)`: put robots ``rows`` at ``poses``, wheels
  stopped, counters zeroed; only those robots are touched and ray-cast (with a WallBatch too).
- :func:`plant_step(state, refs (N, 3), walls, params, slip_rng, sensor_rng, ir_latency)`:
  advances every robot by one period **in place** and returns a :class:`PlantOutput`
  (``encoders (N, 3)``, ``ir_true``, ``ir_adc``, ``ir (N, n)``, ``collision (N,)``). ``slip_rng``
  / ``sensor_rng`` = None switch slip / sensor noise off.
- :func:`advance_motion(state, refs, walls, params, slip)`: only the motion part (steps 1-5
  below), returning the period's rim travel (N, 3) and collision flags.
- :func:`sense(pose, walls, params, rng)`: the IR readings at poses (ray cast + sensor model).
- ``walls`` is a ``WallMap`` shared by all robots or a ``geometry.WallBatch`` of N maps.
- Random numbers per period: one 64-bit key per stream (``noise.draw_key``), first from
  ``slip_rng`` (only when slip is on), then from ``sensor_rng``; every normal of the period is
  then ``noise.counter_normals(key, ...)``. The ADC noise of robot r, sensor j, sample k is
  normal (r n + j) S + k of ``STREAM_ADC`` (S = samples, 1 with ``fast_adc``); the slip factor of
  tick k, wheel j is ``1 + slip_std z`` with z normal (r loop_steps + k) 3 + j of
  ``STREAM_SLIP``. The engine draws the same numbers in place, so both tiers give the same frames.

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
   With ``stall_on_contact`` a blocked substep's wheels roll only as far as the body moved: the
   encoders count ``wheel_fwd`` times the achieved robot-frame displacement (midpoint heading)
   instead of the free rim travel (``effects.stalled_rim_travel``).

After the ticks: encoder increments (``motors.encoder_counts``, remainder carried), ``seq += 1``,
``t = seq * period``, then the IR: exact distances by ``raycast.cast_rays`` from the true pose,
ADC sums by ``ir_sensor.adc_sums`` (noise keyed from ``sensor_rng``), distances by
``ir_sensor.adc_to_distance``.
With ``dropout_rate`` / ``outlier_rate`` (and sensor noise on) each reading's distance is first
replaced by no return (inf) or a spurious one uniform over [d_min, d_max]
(``effects.dropouts_and_outliers``) from uniforms (r n + j) 3 + c of ``STREAM_FAULTS`` under a key
drawn from ``sensor_rng`` after the ADC key (only when a rate is positive).
With ``ir_latency`` the reading is of the previous frame's distances (the GP2D120 needs ~38 ms per
measurement, about one period).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..robot import RobotParams, WheelParams
from ..wallmap import WallMap
from .effects import cone_rays, dropouts_and_outliers, mix_cone, true_wheel_matrix
from .geometry import WallBatch, cast_rays, sensor_rays, sweep_circle
from .ir_sensor import IRModel, adc_sums, adc_sums_fast, adc_to_distance
from .kinematics import motion_model, wheel_matrix_robot, wrap_angle_scalar
from .motors import encoder_counts, motor_step, slip_factors
from .noise import (
    STREAM_ADC,
    STREAM_FAULTS,
    STREAM_HOLD,
    STREAM_SLIP,
    counter_normals,
    counter_uniforms,
    draw_key,
)

__all__ = [
    "PlantOutput",
    "PlantParams",
    "PlantState",
    "advance_motion",
    "move_robots",
    "past_pose",
    "plant_step",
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
        dropout_rate: probability that a reading has no return (its ADC sees no wall) [-].
        outlier_rate: probability that a reading is of a spurious return, uniform over the
            sensor's valid range [-] (``effects.dropouts_and_outliers``; with sensor noise on).
        adc_hold: correlation of two ADC samples of one period in [0, 1] (the GP2D120 holds its
            output between measurements): sample k's normal is g (sqrt(h) z_r + sqrt(1 - h)
            z_k), z_r one normal per reading, g = 1 / sqrt(S h + 1 - h) keeping the variance of
            the period's mean (``effects.adc_sample_noise``); with ``fast_adc`` the one normal
            has the variance of that chain's sum (``ir_sensor.adc_sums_fast``, ``hold``).
        sample_latency: age of the IR output at the ADC sample [s]: the ADC reads the beams of
            the true pose that long ago, interpolated over the last two periods
            (:func:`past_pose`; clamped at two periods). 0 = none; it takes the place of
            ``plant_step``'s one-period ``ir_latency`` switch.
        cone_half_angle, cone_rays: the beam cone [rad] and the rays across it: the ADC reads
            the distance a triangulation sensor gives for the rays' mix
            (``effects.cone_rays``, ``effects.mix_cone``); 1 ray = the beam axis. At most
            ``MAX_CONE_RAYS``.
        stall_on_contact: while the body is blocked, the wheels roll only as far as it moved,
            so the encoders count that (``effects.stalled_rim_travel``) instead of free turning.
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
    dropout_rate: float = 0.0
    outlier_rate: float = 0.0
    stall_on_contact: bool = False
    adc_hold: float = 0.0
    sample_latency: float = 0.0
    cone_half_angle: float = 0.0
    cone_rays: int = 1

    @property
    def coned(self) -> bool:
        """The ADC reads a cone of rays, not the beam axis."""
        return self.cone_rays > 1

    @property
    def wheel_fwd(self) -> np.ndarray:
        """(3, 3) rim travel (nominal radius) of a robot-frame displacement: inv(wheel_inv),
        i.e. diag(radius / radius_i) M_true (``effects.stalled_rim_travel``)."""
        return np.linalg.inv(self.wheel_inv)

    @property
    def read_faults(self) -> bool:
        """Dropouts or outliers are on."""
        return self.dropout_rate > 0.0 or self.outlier_rate > 0.0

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

    @classmethod
    def from_truth(
        cls,
        truth: Any,
        pose_substeps: int = 1,
        slide: bool = False,
        fast_adc: bool = False,
    ) -> PlantParams:
        """The plant of a true robot (``randomization.TrueRobot``) drawn around its nominal file.

        - Ground motion by the true kinematics: wheel i rolls ``radius_i / radius`` times the
          nominal rim travel its encoder counts, and the body moves by the inverse of eq. 13
          with each wheel's true axis angle b_i and contact distance L_i
          (``effects.true_wheel_matrix``): ``wheel_inv = inv(M_true) diag(radius_i / radius)``.
        - The speed loop regulates the nominal rim speed (it reads the encoders) with the true
          motor lag and acceleration limit; the encoders count nominal rim travel.
        - The sensors are mounted and fitted as they really are (true mounts, k1, k2, var_k,
          var_d); the slip std is the true one.
        """
        nominal = truth.nominal
        w = nominal.wheels
        wheels = dataclasses.replace(w, motor_tau=truth.motor_tau, max_accel=truth.max_accel,
                                     slip_std=truth.slip_std)
        p = cls.from_robot(dataclasses.replace(truth.as_robot(), wheels=wheels),
                           pose_substeps=pose_substeps, slide=slide, fast_adc=fast_adc)
        scale = np.asarray(truth.wheel_radius, dtype=np.float64) / w.radius
        inv = np.linalg.inv(true_wheel_matrix(truth.wheel_angles, truth.center_dist))
        inv = inv * scale[None, :]  # column i: wheel i's rim travel, nominal radius
        inv.setflags(write=False)
        return dataclasses.replace(p, wheel_inv=inv, dropout_rate=float(truth.dropout_rate),
                                   outlier_rate=float(truth.outlier_rate),
                                   stall_on_contact=bool(truth.stall_on_contact),
                                   adc_hold=float(truth.adc_hold),
                                   sample_latency=float(truth.ir_latency),
                                   cone_half_angle=float(truth.cone_half_angle),
                                   cone_rays=_cone_count(truth.cone_rays))


@dataclass(eq=False)
class PlantState:
    """Mutable state of N simulated robots (see the module docstring)."""

    pose: np.ndarray  # (N, 3) [m, m, rad] world frame
    wheel: np.ndarray  # (N, 3) [m/s] actual rim speeds
    enc_rem: np.ndarray  # (N, 3) [counts] fractional encoder counts in [0, 1)
    t: np.ndarray  # (N,) [s]
    seq: np.ndarray  # (N,) int64 frame counter
    ir_delay: np.ndarray  # (N, n) [m] true distances of the previous frame (ir_latency)
    pose_hist: np.ndarray | None = None  # (N, 2, 3) true pose 1 and 2 periods ago (latency)

    def __post_init__(self) -> None:
        if self.pose_hist is None:
            self.pose_hist = np.repeat(self.pose[:, None, :], 2, axis=1)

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


MAX_CONE_RAYS = 8  # rays of a beam cone (the PLANT table's room)


def _cone_count(n: int) -> int:
    if not 1 <= int(n) <= MAX_CONE_RAYS:
        raise ValueError(f"cone_rays must be in [1, {MAX_CONE_RAYS}], got {n}")
    return int(n)


def _true_distances(
    pose: np.ndarray, walls: WallMap | WallBatch, params: PlantParams
) -> np.ndarray:
    origins, angles = sensor_rays(pose, params.mounts)
    return cast_rays(origins, angles, walls)[0]


def _cone_distances(
    pose: np.ndarray, walls: WallMap | WallBatch, params: PlantParams
) -> np.ndarray:
    """The distances (N, n) [m] the sensors read for their beam cones at poses (N, 3)."""
    offsets, weights = cone_rays(params.cone_half_angle, params.cone_rays)
    origins, angles = sensor_rays(pose, params.mounts)
    m = len(offsets)
    o = np.repeat(origins[..., None, :], m, axis=-2).reshape(len(pose), -1, 2)
    a = (angles[..., None] + offsets).reshape(len(pose), -1)
    d = cast_rays(o, a, walls)[0]
    return mix_cone(d.reshape(angles.shape + (m,)), weights)


def sense(
    pose: np.ndarray,
    walls: WallMap | WallBatch,
    params: PlantParams,
    rng: np.random.Generator | None,
    true_dist: np.ndarray | None = None,
    key: np.uint64 | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IR readings at poses (N, 3): (exact distances, ADC sums, distances) each (N, n).

    ``true_dist`` replaces the ray cast (used for the delayed reading); rng None = noise-free;
    ``key``: the ADC noise key already drawn from ``rng``.
    The noise: one key from ``rng``, then ``counter_normals(key, (N, n, samples), STREAM_ADC)``
    (``(N, n)`` with ``fast_adc``) into ``ir_sensor.adc_sums``; the engine computes the same
    normals inside the fused kernel that casts and runs the ADC chain.
    """
    d = _true_distances(pose, walls, params) if true_dist is None else true_dist
    z = None
    if rng is not None:  # the kernel's normals: (N, n, samples), (N, n) with fast_adc
        shape = d.shape if params.fast_adc else d.shape + (int(params.ir.samples.max(initial=1)),)
        key = draw_key(rng) if key is None else key
        z = counter_normals(key, shape, STREAM_ADC)
        h = params.adc_hold
        if h > 0.0 and not params.fast_adc:  # the held output: one more normal per reading
            zc = counter_normals(key, d.shape, STREAM_HOLD)
            g = 1.0 / np.sqrt(params.ir.samples * h + 1.0 - h)
            z = g[:, None] * (np.sqrt(h) * zc[..., None] + np.sqrt(1.0 - h) * z)
    if params.fast_adc:
        sums = adc_sums_fast(d, params.ir, None, normals=z, hold=params.adc_hold)
    else:
        sums = adc_sums(d, params.ir, None, normals=z)
    return d, sums, adc_to_distance(sums, params.ir)


def reset_rows(
    state: PlantState,
    rows: np.ndarray | slice,
    poses: np.ndarray,
    walls: WallMap | WallBatch,
    params: PlantParams,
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
    if batch and len(idx) != state.n_envs:
        walls = WallBatch(walls.lines[idx], walls.visible_from_low[idx], walls.valid[idx])
    state.ir_delay[idx] = _true_distances(state.pose[idx], walls, params)
    state.pose_hist[idx] = state.pose[idx, None, :]  # at rest since ever


def past_pose(pose: np.ndarray, hist: np.ndarray, k: float) -> np.ndarray:
    """The true poses (N, 3) ``k`` periods ago (k >= 0) from the poses now (N, 3) and one and
    two periods ago (``hist`` (N, 2, 3)): linear in x, y, the heading along the shorter arc
    (``effects.pose_at`` on that history), clamped at two periods."""
    if k >= 2.0:
        return hist[:, 1].copy()
    a, b, f = (hist[:, 1], hist[:, 0], 2.0 - k) if k >= 1.0 else (hist[:, 0], pose, 1.0 - k)
    out = np.empty_like(pose)
    out[:, :2] = a[:, :2] + f * (b[:, :2] - a[:, :2])
    for i in range(len(pose)):  # the scalar wrap, as the kernel's
        dth = wrap_angle_scalar(b[i, 2] - a[i, 2])
        out[i, 2] = wrap_angle_scalar(a[i, 2] + f * dth)
    return out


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
    dt = params.wheels.loop_dt
    travel = np.zeros((n, 3))
    collision = np.zeros(n, dtype=bool)
    inv_t = (params.wheel_inv / params.pose_substeps).T
    stall = params.stall_on_contact
    fwd = params.wheel_fwd if stall else None
    for k in range(params.loop_steps):
        motor_step(state.wheel, refs, params.wheels, out=state.wheel)
        rim = state.wheel * dt
        if not stall:
            travel += rim  # what the encoders see
        ground = rim * slip[k] if slip is not None else rim
        delta = ground @ inv_t  # inverse of eq. 13, robot frame, per substep
        for _ in range(params.pose_substeps):
            before, th = state.pose[:, :2].copy(), state.pose[:, 2].copy()
            hit = move_robots(state.pose, delta, walls, params.body_radius, params.slide)
            collision |= hit
            if stall:  # blocked: the wheels roll as far as the body moved (robot frame)
                ax, ay = (state.pose[:, :2] - before).T
                mid = th + 0.5 * delta[:, 2]
                c, s = np.cos(mid), np.sin(mid)
                done = (c * ax + s * ay, -s * ax + c * ay, delta[:, 2])
                moved = np.stack([fwd[j, 0] * done[0] + fwd[j, 1] * done[1]
                                  + fwd[j, 2] * done[2] for j in range(3)], axis=1)
                travel += np.where(hit[:, None], moved, rim / params.pose_substeps)
    return travel, collision




def plant_step(
    state: PlantState,
    refs: np.ndarray,
    walls: WallMap | WallBatch,
    params: PlantParams,
    slip_rng: np.random.Generator | None = None,
    sensor_rng: np.random.Generator | None = None,
    ir_latency: bool = False,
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
    """
    refs = np.asarray(refs, dtype=np.float64)
    n = state.n_envs
    if refs.shape != (n, 3):
        raise ValueError(f"refs must be ({n}, 3) wheel speeds [m/s], got {refs.shape}")
    if not np.all(np.isfinite(refs)):
        raise ValueError("wheel speed references must be finite")
    slipping = slip_rng is not None and params.slip_std > 0.0
    slip = None
    if slipping:  # normal (r * loop_steps + k) * 3 + j of the slip stream for slip[k, r, j]
        z = counter_normals(draw_key(slip_rng), (n, params.loop_steps, 3), STREAM_SLIP)
        slip = slip_factors(None, (params.loop_steps, n, 3), params.slip_std,
                            normals=z.transpose(1, 0, 2))
    lagged = params.sample_latency > 0.0
    if lagged:
        state.pose_hist[:, 1] = state.pose_hist[:, 0]
        state.pose_hist[:, 0] = state.pose
    travel, collision = advance_motion(state, refs, walls, params, slip)
    counts, state.enc_rem[:] = encoder_counts(travel, state.enc_rem, params.metres_per_count)
    state.seq += 1
    state.t[:] = state.seq * params.period  # after seq += 1: no drift from summing T
    d_now = _true_distances(state.pose, walls, params)
    if lagged or params.coned:  # the beams of the pose at the sample time, or their cones
        past = (past_pose(state.pose, state.pose_hist, params.sample_latency / params.period)
                if lagged else state.pose)
        d_read = (_cone_distances if params.coned else _true_distances)(past, walls, params)
        state.ir_delay[:] = d_read
    elif ir_latency:
        d_read = state.ir_delay.copy()
        state.ir_delay[:] = d_now
    else:
        d_read = d_now
    adc_key = None if sensor_rng is None else draw_key(sensor_rng)
    if sensor_rng is not None and params.read_faults:  # their key after the ADC's
        u = counter_uniforms(draw_key(sensor_rng), d_read.shape + (3,), STREAM_FAULTS)
        d_read = dropouts_and_outliers(d_read, u, params.dropout_rate, params.outlier_rate,
                                       params.ir.d_min, params.ir.d_max)
    _, sums, dist = sense(state.pose, walls, params, sensor_rng, true_dist=d_read, key=adc_key)
    return PlantOutput(counts, d_now, sums, dist, collision)

