"""The paper's "remote application" estimator: RobotFrames + map -> pose estimate and covariance.

Per control period (40 ms), from the frame's encoder increments and IR distances only (never its
``true_pose``):

1. odometry: increments * metres_per_count = wheel rim travel; the inverse of eq. 13 turns it
   into the robot-frame displacement ``delta``;
2. EKF predict with ``delta`` (eq. 14-18), Q from encoder quantization and slip;
3. expected distance and wall of every sensor from the predicted prior (eq. 6-8);
4. pair estimates with their gates (eq. 9, 10, 12), var(d) by eq. 5 at the measured distance;
5. fusion of the pairs (eq. 11);
6. EKF update with the finite components of the fused pose (eq. 19-21).

:class:`Localizer` runs this for one robot on filterpy (:class:`PoseEKF`, the hardware env, the
UDP plant, log replay); :func:`localize_step` is the same pipeline over a batch of robots with the
batched numpy EKF (:func:`odometry`, :func:`absolute_pose`, ``model.ekf``). Both are the
numba-free model tier (``omni_env.model``); the envs run the same equations in the fused engine
(``omni_env.engine``), tested equal to these.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..frames import RobotFrame
from ..model.effects import latency_shift
from ..model.ekf import (
    CALIBRATED_STATES,
    CALIBRATION_STATES,
    DRIFT_STATES,
    LATENCY_STATE,
    OdometryNoise,
    PoseEKF,
    drift_correction,
    ekf_predict,
    ekf_update,
    process_noise,
)
from ..model.expected import expected_readings
from ..model.fusion import fuse, fused_covariance
from ..model.geometry import Walls
from ..model.ir_sensor import IRModel, distance_for_std, distance_variance
from ..model.kinematics import motion_model, wheel_matrix_robot, wrap_angle
from ..model.pairs import PairEstimates, PairGates, PairGeometry, pair_estimates
from ..robot import RobotParams

# [sigma] the innovation gate from_tolerances states (PairGates.innovation): 3 standard deviations
# of the difference between a pair estimate and the prior, 0.27 % of consistent estimates out
INNOVATION_GATE = 3.0
# [periods] how long from_tolerances takes the stated margins to stay correlated
# (LocalizerConfig.bias_periods; docs/localization.md, "Stated margins")
BIAS_PERIODS = 4.0

# periods of odometry steps the localizer keeps to predict a late reading to its sample time (the
# engine's STATE.odo_steps capacity): IR latencies up to this many periods
MAX_LATENCY_PERIODS = 4

__all__ = [
    "BIAS_PERIODS",
    "INNOVATION_GATE",
    "MAX_LATENCY_PERIODS",
    "AbsoluteFix",
    "Estimate",
    "Localizer",
    "LocalizerConfig",
    "LocalizerModel",
    "absolute_pose",
    "drift_prior_std",
    "latency_periods_now",
    "latency_rate",
    "latency_weights",
    "localize_step",
    "odometry",
]


@dataclass(frozen=True)
class LocalizerConfig:
    """Tunable parts of the estimator: what the user states about the robot beyond its file.

    The localizer runs on the nominal robot file only (what a user calibrated) and these
    margins; it never reads a plant's true values, nor the file's ``wheels.slip_std`` (the
    simulator's slip, which a real robot does not report). Q (see :mod:`omni_env.model.ekf`):

    - ``slip``: the std of wheel slip relative to a wheel's travel over one period, as the user
      states it. The default 0.025 is the per-period slip of the simulator's 5 % per 10 ms tick
      (independent over the period's 4 ticks: 0.05 / sqrt(4)), the level docs/localization.md
      argues for a small omni robot on a hard floor;
    - encoder quantization: one count of the nominal file, uniform (count^2 / 12), always;
    - ``q_xy``, ``q_theta``: the model-error term per period (speed changes inside the period
      that the midpoint model leaves out, wheel geometry off its file by the tolerances of
      docs/localization.md).

    - ``wheel_rel``: the stated tolerance of the wheel geometry (radius, centre distance, axis
      angle) as a relative error of each wheel's travel [-] (a std); it enters W like slip,
      independent per wheel, so Q's slip term is ``hypot(slip, wheel_rel sqrt(bias_periods))``.

    R (eq. 5 plus margins): ``range_std`` [m] and ``range_rel`` [-] are the stated std of a
    reading's error that eq. 5's noise leaves out, a constant part (mount position along the
    beam, the fit's offset k1) and a part proportional to the distance (the fit's gain k2, the
    beam angle at an oblique wall); var(d) = eq. 5 + bias_periods (range_std^2 +
    (range_rel d)^2). ``bias_periods`` (default 1) is how many periods these systematic errors
    stay correlated (see :meth:`from_tolerances`).

    ``ir_latency`` [s] is the IR readings' age at the frame (0: none; one period = the
    GP2D120's ~38 ms refresh); the measurement is predicted to the sample time (see
    :func:`absolute_pose`). ``ir_latency_std`` [s] is the stated uncertainty of that age. With
    drift calibration on and ``latency_state`` (the default) the filter estimates the offset
    of the true age from ``ir_latency`` as a calibration state (``model.ekf``, ``d_tau``) with
    that prior std; otherwise R gains ``(ir_latency_std / period)^2 step step^T`` (``step``:
    this period's world-frame odometry step), the error of moving the fix forward by a wrong
    time. ``init_std`` is the
    initial standard deviation of
    (x, y, theta) [m, m, rad]; ``init_from_p0``: envs start the estimate at a pose drawn from
    that P0 around the true start (else at the true start, the paper's "correct initial
    estimate").

    ``drift_std``: the prior std of the odometry drift calibration states (``model.ekf``,
    ``DRIFT_NAMES``; docs/localization.md "Odometry drift calibration"): the heading row
    (k_x [rad/m], k_y [rad/m], k_th [-]: the heading error per metre driven forward and
    sideways and per radian turned) and the translation block (t_xx, t_xy, t_yx, t_yy [-]: the
    scale and skew errors of the displacement) that the wheel geometry's errors give. Seven
    stds, or three for the heading row alone (the translation block then stays 0). All zero
    (the default): no calibration, the 3-state filter. :meth:`from_tolerances` derives it from
    the wheel tolerances.
    """

    gates: PairGates = field(default_factory=PairGates)
    slip: float = 0.025  # [-] per period, stated by the user (see above)
    q_xy: float = 5e-5  # [m] per period
    q_theta: float = 1e-4  # [rad] per period
    quantization_in_r: bool = True  # add the ADC quantization variance to eq. 5's var_v
    cross_terms: bool = True  # R with each pair's position-angle covariance (else diagonal)
    init_std: tuple[float, float, float] = (0.005, 0.005, 0.01)  # [m, m, rad]
    ir_latency: float = 0.0  # [s] age of the IR readings at the frame
    init_from_p0: bool = False  # envs: start the estimate at a draw from P0 around the start
    wheel_rel: float = 0.0  # [-] wheel geometry tolerance, relative travel error (std)
    range_std: float = 0.0  # [m] reading error beyond eq. 5, constant part (std)
    range_rel: float = 0.0  # [-] reading error beyond eq. 5, relative to the distance (std)
    ir_latency_std: float = 0.0  # [s] uncertainty of ir_latency (std)
    bias_periods: float = 1.0  # [periods] how long the systematic margins stay correlated
    drift_std: tuple[float, ...] = (0.0,) * DRIFT_STATES  # prior std of kappa (see above)
    latency_state: bool = True  # with drift_std: estimate the IR latency's offset (see above)

    def __post_init__(self) -> None:
        if min(self.init_std) <= 0:
            raise ValueError(f"init_std must be positive, got {self.init_std}")
        drift = tuple(float(v) for v in self.drift_std)
        if len(drift) not in (3, DRIFT_STATES) or not all(np.isfinite(v) and v >= 0.0
                                                          for v in drift):
            raise ValueError(f"LocalizerConfig.drift_std must be {DRIFT_STATES} finite stds >= 0 "
                             f"(k_x, k_y [rad/m], k_th, t_xx, t_xy, t_yx, t_yy [-]) or the "
                             f"first 3, got {self.drift_std!r}")
        # three: the heading row alone, the translation block held at 0
        object.__setattr__(self, "drift_std", drift + (0.0,) * (DRIFT_STATES - len(drift)))
        for name in ("slip", "q_xy", "q_theta", "ir_latency", "wheel_rel", "range_std",
                     "range_rel", "ir_latency_std", "bias_periods"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"LocalizerConfig.{name} must be finite and >= 0, got "
                                 f"{value!r}")
        if self.ir_latency_std > 0.0 and self.ir_latency == 0.0:
            raise ValueError("LocalizerConfig.ir_latency_std needs a stated ir_latency > 0 "
                             "(the fix is moved forward only over a stated latency)")

    @classmethod
    def paper(cls, **kw) -> LocalizerConfig:
        """The paper's literal gates (section IV.D): 1.2 cm for the angle, 5 cm for the
        position, independent (a position estimate is kept even when its pair's angle fails),
        no noise gate (every valid reading may enter a pair). The default has the same gates
        and adds the noise gate (``PairGates.noise_ratio``, docs/localization.md)."""
        return cls(gates=PairGates(position_needs_angle=False, noise_ratio=np.inf), **kw)

    @classmethod
    def from_tolerances(cls, tolerances: Any, robot: RobotParams, **kw: Any) -> LocalizerConfig:
        """The margins a user states from the tolerances of their robot: ``tolerances`` is a
        ``randomization.Ranges`` (uniform half-widths, as a datasheet or a calibration gives
        them), ``robot`` the nominal file. A uniform error of half-width h has std h / sqrt(3);
        the plant's true draw stays unknown. ``kw`` overrides any field.

        - ``wheel_rel``: radius, centre distance and axis angle tolerances combined;
        - ``range_std``: the mount position along the beam and the offset k1 (a k1 error e k1
          shifts a reading by e k1 / k2, eq. 2); ``range_rel``: the gain k2 and the beam angle
          at a wall 45 deg oblique (the error d tan(45 deg) dphi);
        - ``ir_latency`` the middle of the latency range and ``ir_latency_std`` its spread (the
          latency state's prior, ``latency_state`` on by default);
        - ``slip``: the top of the slip range per loop tick, per period (ticks independent);
          kept at the default when the ranges keep the file's slip;
        - ``bias_periods`` 4: these errors are per unit, constant over an episode, but the
          filter takes R and Q as white. Fusing N fixes with one bias divides a white R by N
          while the bias stays, and a per-period bias summed over N periods grows as N, not
          sqrt(N); scaling the margins' variances by N makes them honest over N periods. 4
          periods (0.16 s) is the smallest power of two that keeps the mean NEES inside its
          95 % band under the "realistic" and "harsh" presets with the calibration states on,
          which model the wheel errors' and the latency's biases themselves
          (docs/localization.md, "Stated margins");
        - ``drift_std``: the radius, axis angle and centre distance tolerances propagated to
          first order through the wheel errors' map (:func:`drift_prior_std`);
        - ``gates``: the default gates with the innovation gate at 3 sigma
          (``PairGates.innovation``): a plant off its file by these tolerances sees walls where
          its prior does not expect them, and the distance gates alone let such a pair through
          (docs/localization.md, "Innovation gate").
        """
        t = tolerances
        root3 = np.sqrt(3.0)
        k1_over_k2 = max((s.k1 / s.k2 for s in robot.sensors), default=0.0)
        values: dict[str, float] = {
            "wheel_rel": float(np.sqrt(t.radius_rel**2 + t.center_dist_rel**2
                                       + np.radians(t.angle_deg) ** 2) / root3),
            "range_std": float(np.hypot(t.mount_m, t.k1_rel * k1_over_k2) / root3),
            "range_rel": float(np.hypot(t.k2_rel, np.radians(t.mount_deg)) / root3),
            "ir_latency": 0.5 * float(t.latency_min + t.latency_max),
            "ir_latency_std": float(t.latency_max - t.latency_min) / np.sqrt(12.0),
            "bias_periods": BIAS_PERIODS,
            "drift_std": drift_prior_std(robot, t.radius_rel, np.radians(t.angle_deg),
                                         t.center_dist_rel),
            "gates": PairGates(innovation=INNOVATION_GATE),
        }
        if t.slip_max is not None and t.slip_max > 0.0:
            ticks = max(1, round(robot.period / robot.wheels.loop_dt))
            values["slip"] = float(t.slip_max / np.sqrt(ticks))
        return cls(**(values | kw))


def drift_prior_std(robot: RobotParams, radius_rel: float, angle: float,
                    center_dist_rel: float) -> tuple[float, ...]:
    """The std of the odometry drift states (``model.ekf.DRIFT_NAMES``: k_x, k_y [rad/m],
    k_th, t_xx, t_xy, t_yx, t_yy [-]) when each wheel's radius, axis angle and centre distance
    are off their file by independent uniform errors of half-widths ``radius_rel`` [-],
    ``angle`` [rad] and ``center_dist_rel`` [-].

    The true displacement is ``A delta`` with ``A = M_true^-1 diag(r_true / r) M`` (M: eq. 13
    at theta = 0, row i ``(-sin b_i, cos b_i, L)``). To first order ``K = A - I = M^-1 N`` with
    row i of N ``e_i M_i - db_i (-cos b_i, -sin b_i, 0) - dL_i (0, 0, 1)`` (e_i, db_i, dL_i the
    radius, angle and distance errors), so ``K[r, j] = sum_i Minv[r, i] N_ij`` and, the errors
    independent with std h / sqrt(3),
    ``var(K[r, j]) = sum_i Minv[r, i]^2 (s_e^2 M_ij^2 + s_b^2 dM_ij^2 + s_L^2 [j = 2])``:
    row 2 gives (k_x, k_y, k_th), the top-left 2 x 2 block (t_xx, t_xy, t_yx, t_yy)."""
    w = robot.wheels
    b = np.asarray(w.angles_array, dtype=np.float64)
    M = wheel_matrix_robot(b, w.center_dist)
    Minv = np.linalg.inv(M)
    dM = np.column_stack([-np.cos(b), -np.sin(b), np.zeros(3)])  # d M_i / d b_i
    s_e, s_b = radius_rel / np.sqrt(3.0), angle / np.sqrt(3.0)
    s_L = center_dist_rel * w.center_dist / np.sqrt(3.0)
    var = (Minv**2) @ (s_e**2 * M**2 + s_b**2 * dM**2 + s_L**2 * np.array([0.0, 0.0, 1.0]))
    std = np.sqrt(var)  # (3, 3): the std of each entry of K
    return tuple(float(v) for v in (*std[2], std[0, 0], std[0, 1], std[1, 0], std[1, 1]))


@dataclass(frozen=True, eq=False)
class LocalizerModel:
    """Everything the pipeline needs about the robot, precomputed once."""

    mounts: np.ndarray  # (n, 3) sensor mounts, robot frame [m, m, rad]
    geometry: PairGeometry
    ir: IRModel
    inv_wheel_matrix: np.ndarray  # (3, 3) inverse of eq. 13 at theta = 0
    metres_per_count: float  # [m]
    noise: OdometryNoise
    gates: PairGates
    quantization_in_r: bool
    cross_terms: bool
    init_cov: np.ndarray  # (3, 3)
    latency_periods: float = 0.0  # IR latency in periods (LocalizerConfig.ir_latency / period)
    init_from_p0: bool = False  # start estimates drawn from N(start, init_cov)
    range_var: float = 0.0  # [m^2] R margin of a reading, constant part (range_std^2)
    range_rel: float = 0.0  # [-] R margin of a reading, relative to the distance
    # [periods^2] R's latency variance (ir_latency_std / period)^2; 0 with the latency state
    latency_var: float = 0.0
    d_fix: np.ndarray | None = None  # (n,) [m] readings above this do not enter a pair (noise gate)
    # (8, 8) prior covariance of the calibration states (LocalizerConfig.drift_std, then the
    # latency offset's ir_latency_std^2 [s^2] with the latency state), None: no calibration
    # (the 3-state EKF)
    drift_cov: np.ndarray | None = None
    period: float = 0.04  # [s] the control period (the latency offset's unit conversion)

    @classmethod
    def from_robot(
        cls, robot: RobotParams, config: LocalizerConfig | None = None
    ) -> LocalizerModel:
        cfg = LocalizerConfig() if config is None else config
        w = robot.wheels  # the nominal file: never its slip_std (the simulator's)
        latency = cfg.ir_latency / robot.period
        bias_scale = float(np.sqrt(cfg.bias_periods))
        calibrated = any(cfg.drift_std)
        lat_state = calibrated and cfg.latency_state and cfg.ir_latency_std > 0.0
        ir = IRModel.from_params(robot.sensors)
        if latency > MAX_LATENCY_PERIODS + 1e-9:
            raise ValueError(f"ir_latency {cfg.ir_latency} s is more than the "
                             f"{MAX_LATENCY_PERIODS} periods of {robot.period} s the localizer "
                             f"can predict back over")
        return cls(
            mounts=robot.sensor_array(),
            geometry=PairGeometry.from_robot(robot),
            ir=ir,
            inv_wheel_matrix=np.linalg.inv(wheel_matrix_robot(w.angles_array, w.center_dist)),
            metres_per_count=w.metres_per_count,
            noise=OdometryNoise(w.metres_per_count,
                                float(np.hypot(cfg.slip, cfg.wheel_rel * bias_scale)),
                                cfg.q_xy, cfg.q_theta),
            gates=cfg.gates,
            quantization_in_r=cfg.quantization_in_r,
            cross_terms=cfg.cross_terms,
            init_cov=np.diag(np.square(cfg.init_std)),
            latency_periods=float(latency),
            init_from_p0=cfg.init_from_p0,
            range_var=(cfg.range_std * bias_scale) ** 2,
            range_rel=cfg.range_rel * bias_scale,
            latency_var=0.0 if lat_state else (cfg.ir_latency_std / robot.period) ** 2,
            d_fix=fix_range(ir, cfg.gates, cfg.quantization_in_r),
            drift_cov=(np.diag(np.square((*cfg.drift_std, cfg.ir_latency_std if lat_state
                                          else 0.0))) if calibrated else None),
            period=float(robot.period),
        )

    def initial_state(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The batched EKF's start at ``poses`` (k, 3): ``(x, P)``, (k, 3) and (k, 3, 3), or with
        drift calibration (k, 11) and (k, 11, 11) (kappa 0 with its prior, uncorrelated)."""
        poses = np.array(poses, dtype=np.float64).reshape(-1, 3)
        k = len(poses)
        if self.drift_cov is None:
            return poses, np.repeat(self.init_cov[None], k, axis=0)
        n = CALIBRATED_STATES
        P = np.zeros((k, n, n))
        P[:, :3, :3], P[:, 3:, 3:] = self.init_cov, self.drift_cov
        return np.concatenate([poses, np.zeros((k, CALIBRATION_STATES))], axis=1), P

    def initial_estimate(self, poses: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """(k, 3) starting estimates for robots starting at ``poses`` (k, 3): the poses
        themselves, or with ``init_from_p0`` a draw from N(pose, init_cov) (k x 3 standard
        normals from ``rng``, heading wrapped)."""
        poses = np.array(poses, dtype=np.float64).reshape(-1, 3)
        if not self.init_from_p0:
            return poses
        if rng is None:
            raise ValueError("init_from_p0 needs a random generator to draw the start from")
        out = poses + rng.standard_normal(poses.shape) @ np.linalg.cholesky(self.init_cov).T
        out[:, 2] = wrap_angle(out[:, 2])
        return out


@dataclass(frozen=True, eq=False)
class AbsoluteFix:
    """The absolute part of one period (arrays with the batch's leading dims).

    ``z`` (..., 3) fused pose (NaN where no pair gave a component), ``var`` (..., 3) its
    variances (inf where none), ``cov`` (..., 3, 3) its covariance (the EKF's R: ``var`` on the
    diagonal, the pairs' position-angle cross terms off it); ``pairs`` the per-pair estimates;
    ``expected`` (..., n) [m] and ``line`` (..., n) the expected readings from the prior."""

    z: np.ndarray
    var: np.ndarray
    cov: np.ndarray
    pairs: PairEstimates
    expected: np.ndarray
    line: np.ndarray


@dataclass(frozen=True, eq=False)
class Estimate:
    """What :meth:`Localizer.update` returns for one period (world frame, m and rad).

    Attributes:
        pose: (3,) EKF pose (x, y, theta) after the update.
        cov: (3, 3) its covariance.
        abs_pose: (3,) fused absolute pose from the IR pairs (eq. 11); NaN where none.
        abs_var: (3,) its variances; inf where none.
        pair_accept: (n_pairs, 2) bool, (angle, position) accepted per pair.
        odometry: (3,) dead-reckoning pose (odometry alone from the reset pose).
        pair_pose: (n_pairs, 3) per-pair estimates (NaN where rejected).
        pair_var: (n_pairs, 3) their variances (inf where rejected).
        expected: (n,) expected distances from the prior [m] (inf = no wall).
    """

    pose: np.ndarray
    cov: np.ndarray
    abs_pose: np.ndarray
    abs_var: np.ndarray
    pair_accept: np.ndarray
    odometry: np.ndarray
    pair_pose: np.ndarray
    pair_var: np.ndarray
    expected: np.ndarray


def odometry(encoders: np.ndarray, model: LocalizerModel) -> tuple[np.ndarray, np.ndarray]:
    """Robot-frame displacement (..., 3) [m, m, rad] and wheel travel (..., 3) [m] from encoder
    increments (..., 3) [counts]: travel = counts * metres_per_count, delta = M^-1 travel
    (the inverse of eq. 13; linear, so travel in place of speed gives the displacement)."""
    travel = np.asarray(encoders, dtype=np.float64) * model.metres_per_count
    return travel @ model.inv_wheel_matrix.T, travel  # eq. 13 inverse


def latency_weights(latency_periods: float | np.ndarray) -> np.ndarray:
    """(..., MAX_LATENCY_PERIODS) share of each of the last periods' odometry steps (newest
    first) that falls inside the latency L (...,) [periods]: ``clip(L - j, 0, 1)`` for step j
    back; the shift is ``sum_j w_j step_j`` (``model.effects.latency_shift`` in closed form)."""
    j = np.arange(MAX_LATENCY_PERIODS, dtype=np.float64)
    return np.clip(np.asarray(latency_periods, dtype=np.float64)[..., None] - j, 0.0, 1.0)


def latency_periods_now(model: LocalizerModel, kappa: np.ndarray | None) -> np.ndarray:
    """(...,) [periods] the latency the fix is moved forward over: the stated one plus the
    estimated offset d_tau [s] (kappa (..., 8); None: the stated one), within
    [0, MAX_LATENCY_PERIODS] (the step history's reach)."""
    lat = np.asarray(model.latency_periods, dtype=np.float64)
    if kappa is not None:
        lat = lat + np.asarray(kappa, dtype=np.float64)[..., LATENCY_STATE] / model.period
    return np.clip(lat, 0.0, float(MAX_LATENCY_PERIODS))


def latency_rate(steps: np.ndarray, latency_periods: float | np.ndarray, period: float
                 ) -> np.ndarray:
    """(..., 3) d shift / d latency [m/s, m/s, rad/s]: the world step (..., K, 3) (newest
    first) of the period the sample time falls in, per second (the derivative of
    ``sum_j clip(L - j, 0, 1) step_j``: step j where 0 < L - j < 1). The fix moved forward over
    a latency short by d_tau is off by about ``-rate d_tau``: H's d_tau column (model.ekf)."""
    u = np.asarray(latency_periods, dtype=np.float64)[..., None] - np.arange(steps.shape[-2])
    inside = (u > 0.0) & (u < 1.0)
    return np.einsum("...j,...jk->...k", inside.astype(np.float64), steps) / period


def fix_range(ir: IRModel, gates: PairGates, include_quantization: bool) -> np.ndarray:
    """(n,) [m] the farthest reading a pair may use: where eq. 5's std reaches
    ``gates.noise_ratio * gates.angle`` (the sensor's d_max with an infinite ratio; about
    0.40 m for the GP2D120 and the default gates)."""
    if not np.isfinite(gates.noise_ratio):
        return np.asarray(ir.d_max, dtype=np.float64).copy()
    return distance_for_std(gates.noise_ratio * gates.angle, ir, include_quantization)


def world_step(x: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """(..., 3) world-frame displacement of one period's odometry ``delta`` from pose ``x``
    (the motion model's step, eq. 14: position change, heading change ``delta[2]``)."""
    step = motion_model(x, delta) - x
    step[..., 2] = delta[..., 2]
    return step


def absolute_pose(
    prior: np.ndarray,
    ir: np.ndarray,
    walls: Walls,
    model: LocalizerModel,
    shift: np.ndarray | None = None,
    shift_cov: np.ndarray | None = None,
    prior_cov: np.ndarray | None = None,
) -> AbsoluteFix:
    """Steps 3-5: expected readings (eq. 6-8), pair estimates (eq. 9, 10, 12), fusion (eq. 11).

    Args:
        prior: (..., 3) predicted pose [m, m, rad].
        ir: (..., n) measured distances [m], NaN = invalid.
        shift, shift_cov: (..., 3), (..., 3, 3) for late readings: the odometry's world-frame
            motion [m, m, rad] from the readings' sample time to now and its covariance. The
            measurement model is evaluated at the sample time (``prior - shift``), and the fused
            pose moved forward by ``shift`` with ``shift_cov`` added to its covariance (on the
            measured components). ``expected`` is then from the sample-time pose.
        prior_cov: (..., 3, 3) the prior's covariance, for the innovation gate
            (``PairGates.innovation``; the gate compares the pair estimates with the
            sample-time pose, and takes the prior's covariance now for its: a little wider).
    """
    ir = np.asarray(ir, dtype=np.float64)
    prior = np.asarray(prior, dtype=np.float64)
    at = prior
    if shift is not None:
        at = prior - shift  # the pose at the readings' sample time
        at[..., 2] = wrap_angle(at[..., 2])
    expected, line = expected_readings(at, model.mounts, walls)  # eq. 6-8
    # a wall expected outside the sensor's valid range cannot give a valid reading of it
    in_range = (expected >= model.ir.d_min) & (expected <= model.ir.d_max)
    exp_gated = np.where(in_range, expected, np.inf)
    if model.d_fix is not None:  # the noise gate (PairGates.noise_ratio)
        ir = np.where(ir <= model.d_fix, ir, np.nan)
    var_d = distance_variance(ir, model.ir, include_quantization=model.quantization_in_r)  # eq. 5
    var_d = var_d + model.range_var + (model.range_rel * np.where(np.isfinite(ir), ir, 0.0)) ** 2
    pairs = pair_estimates(ir, var_d, exp_gated, line, walls, model.geometry, model.gates, at,
                           None if prior_cov is None else np.diagonal(prior_cov, axis1=-2,
                                                                      axis2=-1))
    z, var = fuse(pairs.z, pairs.var, at[..., 2])  # eq. 11
    if model.cross_terms:
        cov = fused_covariance(pairs.cov)
    else:
        cov = np.where(np.eye(3, dtype=bool), var[..., :, None], 0.0)
    if shift is not None:  # forward to now: z + shift, R + cov(shift) on the measured block
        have = np.isfinite(var)
        z = z + shift
        z[..., 2] = wrap_angle(z[..., 2])
        cov = cov + np.where(have[..., :, None] & have[..., None, :], shift_cov, 0.0)
        var = np.diagonal(cov, axis1=-2, axis2=-1).copy()
    return AbsoluteFix(z=z, var=var, cov=cov, pairs=pairs, expected=expected, line=line)


def shift_covariance(Q: np.ndarray, step: np.ndarray, model: LocalizerModel,
                     latency_periods: float | np.ndarray | None = None) -> np.ndarray:
    """(..., 3, 3) covariance of the latency shift: the period's process noise ``Q`` per period
    of latency (``sum_j w_j`` periods at ``latency_periods`` (...,), default the stated one; the
    older periods' noise is taken as this period's), plus the stated latency's uncertainty,
    ``latency_var step step^T`` for this period's world step ``step`` (..., 3) (a latency off
    by dL periods moves the fix by about dL steps; 0 with the latency state, which carries it)."""
    lat = model.latency_periods if latency_periods is None else latency_periods
    w = latency_weights(lat).sum(axis=-1)[..., None, None]
    return w * Q + model.latency_var * (step[..., :, None] * step[..., None, :])


def latency_shift_batch(
    steps: np.ndarray, Q: np.ndarray, model: LocalizerModel, kappa: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The shift (..., 3) of the odometry ``steps`` (..., MAX_LATENCY_PERIODS, 3), newest
    first, over the latency (:func:`latency_periods_now` with the calibration states ``kappa``),
    its covariance (:func:`shift_covariance`) and its rate (:func:`latency_rate`)."""
    lat = latency_periods_now(model, kappa)
    w = latency_weights(lat)
    return (np.einsum("...j,...jk->...k", w, steps),
            shift_covariance(Q, steps[..., 0, :], model, lat),
            latency_rate(steps, lat, model.period))


def push_step(steps: np.ndarray, step: np.ndarray) -> None:
    """Put this period's world step (..., 3) first in the history (..., K, 3), in place."""
    steps[..., 1:, :] = steps[..., :-1, :].copy()
    steps[..., 0, :] = step


def localize_step(
    x: np.ndarray,
    P: np.ndarray,
    encoders: np.ndarray,
    ir: np.ndarray,
    walls: Walls,
    model: LocalizerModel,
    steps: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, AbsoluteFix]:
    """One period for a batch of robots: ``(x (N, 3), P (N, 3, 3), fix)``.

    Args:
        x, P: (N, 3), (N, 3, 3) posterior of the previous period; with drift calibration
            (``model.drift_cov``) the 11-state one, (N, 11) (pose, kappa) and (N, 11, 11)
            (:meth:`LocalizerModel.initial_state` gives the start).
        encoders: (N, 3) encoder increments [counts]; ir: (N, n) IR distances [m] (NaN invalid).
        walls: one WallMap for all, or a WallBatch (one map per robot).
        steps: (N, MAX_LATENCY_PERIODS, 3) the last periods' odometry world steps, newest
            first (zeros after a reset), updated in place; needed with an IR latency.
    """
    n = 3 if model.drift_cov is None else CALIBRATED_STATES
    if np.shape(x)[-1:] != (n,):
        raise ValueError(f"the state must be (N, {n}) for this model (drift calibration "
                         f"{'off' if n == 3 else 'on'}), got {np.shape(x)}")
    delta, travel = odometry(encoders, model)
    pose, moved, J = x[..., :3], delta, None
    if n > 3:  # the odometry corrected by the drift estimate
        moved, J = drift_correction(delta, x[..., 3:])
    Q = process_noise(pose, moved, travel, model.inv_wheel_matrix, model.noise, J)
    shift = shift_cov = rate = None
    if model.latency_periods > 0:
        if steps is None:
            raise ValueError("an IR latency needs the odometry step history (steps=)")
        push_step(steps, world_step(pose, moved))
        shift, shift_cov, rate = latency_shift_batch(steps, Q, model,
                                                     x[..., 3:] if n > 3 else None)
    x, P = ekf_predict(x, P, delta, Q)  # eq. 14-18
    fix = absolute_pose(x[..., :3], ir, walls, model, shift, shift_cov, P[..., :3, :3])
    # the latency offset's H column: the fix is off by -rate d_tau
    x, P = ekf_update(x, P, fix.z, fix.cov, None if rate is None or n == 3 else -rate)
    return x, P, fix


class Localizer:
    """One robot's localizer on filterpy. Reads only ``frame.encoders`` and ``frame.ir``.

    Example::

        loc = Localizer(world.walls, world.robot)
        loc.reset(world.start)
        est = loc.update(plant.step(refs))   # est.pose, est.cov, est.abs_pose, ...
    """

    def __init__(
        self, walls: Walls, robot: RobotParams, config: LocalizerConfig | None = None
    ) -> None:
        self.walls = walls
        self.robot = robot
        self.model = LocalizerModel.from_robot(robot, config)
        self._ekf: PoseEKF | None = None
        self._odo = np.zeros(3)
        self._steps = np.zeros((MAX_LATENCY_PERIODS, 3))  # odometry world steps, newest last

    def reset(self, pose: np.ndarray, cov: np.ndarray | None = None) -> None:
        """Start from a known pose (the paper gives the robot a correct initial estimate)."""
        pose = np.array(pose, dtype=np.float64)
        if pose.shape != (3,):
            raise ValueError(f"pose must be (3,) (x, y, theta), got shape {pose.shape}")
        pose[2] = wrap_angle(pose[2])
        P0 = self.model.init_cov if cov is None else np.asarray(cov, dtype=np.float64)
        self._ekf = PoseEKF(pose, P0, self.model.drift_cov)
        self._odo = pose.copy()
        self._steps[:] = 0.0

    @property
    def ekf(self) -> PoseEKF:
        if self._ekf is None:
            raise RuntimeError("Localizer.reset(pose) must be called first")
        return self._ekf

    @property
    def pose(self) -> np.ndarray:
        return self.ekf.x

    @property
    def cov(self) -> np.ndarray:
        return self.ekf.P

    def update(self, frame: RobotFrame) -> Estimate:
        """Process one period's frame (predict, expected readings, pairs, fusion, update)."""
        ekf = self.ekf
        enc = np.ascontiguousarray(frame.encoders, dtype=np.float64)
        ir = np.ascontiguousarray(frame.ir, dtype=np.float64)
        n = self.model.mounts.shape[0]
        if enc.shape != (3,) or ir.shape != (n,):
            raise ValueError(
                f"frame needs encoders (3,) and ir ({n},), got {enc.shape}, {ir.shape}"
            )
        return self._update_numpy(ekf, enc, ir)

    def _update_numpy(self, ekf: PoseEKF, enc: np.ndarray, ir: np.ndarray) -> Estimate:
        """:meth:`update` on the model tier: odometry, filterpy's predict, the absolute fix,
        filterpy's update."""
        delta, travel = odometry(enc, self.model)
        self._odo = motion_model(self._odo, delta)  # dead reckoning: the odometry as measured
        moved, J = delta, None
        if ekf.calibrated:  # the odometry corrected by the drift estimate
            moved, J = drift_correction(delta, ekf.kappa)
        Q = process_noise(ekf.x, moved, travel, self.model.inv_wheel_matrix, self.model.noise, J)
        shift = shift_cov = None
        lat_col = None
        if self.model.latency_periods > 0:  # late readings: the odometry since their sample
            self._steps = np.roll(self._steps, -1, axis=0)
            self._steps[-1] = world_step(ekf.x, moved)
            period = self.robot.period
            lat = float(latency_periods_now(self.model, ekf.kappa if ekf.calibrated else None))
            shift = latency_shift(self._steps, lat * period, period)
            shift_cov = shift_covariance(Q, self._steps[-1], self.model, lat)
            if ekf.calibrated:  # H's d_tau column: the fix is off by -rate d_tau
                lat_col = -latency_rate(self._steps[::-1], lat, period)
        ekf.predict(delta, Q)  # eq. 14-18
        fix = absolute_pose(ekf.x, ir, self.walls, self.model, shift, shift_cov, ekf.P)  # eq. 6-12
        ekf.update(fix.z, fix.cov, lat_col)  # eq. 19-21
        return Estimate(
            pose=ekf.x,
            cov=ekf.P,
            abs_pose=fix.z,
            abs_var=fix.var,
            pair_accept=fix.pairs.accept,
            odometry=self._odo.copy(),
            pair_pose=fix.pairs.z,
            pair_var=fix.pairs.var,
            expected=fix.expected,
        )
