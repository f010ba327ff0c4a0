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

import numpy as np

from ..frames import RobotFrame
from ..model.ekf import OdometryNoise, PoseEKF, ekf_predict, ekf_update, process_noise
from ..model.expected import expected_readings
from ..model.fusion import fuse, fused_covariance
from ..model.geometry import Walls
from ..model.ir_sensor import IRModel, distance_variance
from ..model.kinematics import motion_model, wheel_matrix_robot, wrap_angle
from ..model.pairs import PairEstimates, PairGates, PairGeometry, pair_estimates
from ..robot import RobotParams

__all__ = [
    "AbsoluteFix",
    "Estimate",
    "Localizer",
    "LocalizerConfig",
    "LocalizerModel",
    "absolute_pose",
    "localize_step",
    "odometry",
]


@dataclass(frozen=True)
class LocalizerConfig:
    """Tunable parts of the estimator (defaults: the model validated by the NEES test).

    ``slip`` is the std of wheel slip relative to a wheel's travel over one period; ``None``
    derives it from the robot file: ``wheels.slip_std`` is the simulator's independent slip per
    speed-loop tick, so over the period's ``period / loop_dt`` ticks (4) it is
    ``slip_std / sqrt(4)``. q_xy, q_theta are the small process noise per period (see
    :mod:`omni_env.model.ekf` for the Q model).
    ``init_std`` is the default initial standard deviation of (x, y, theta) [m, m, rad].
    """

    gates: PairGates = field(default_factory=PairGates)
    slip: float | None = None  # [-] per period; None: from robot.wheels.slip_std (see above)
    q_xy: float = 5e-5  # [m] per period
    q_theta: float = 1e-4  # [rad] per period
    quantization_in_r: bool = True  # add the ADC quantization variance to eq. 5's var_v
    cross_terms: bool = True  # R with each pair's position-angle covariance (else diagonal)
    init_std: tuple[float, float, float] = (0.005, 0.005, 0.01)  # [m, m, rad]

    def __post_init__(self) -> None:
        if min(self.init_std) <= 0:
            raise ValueError(f"init_std must be positive, got {self.init_std}")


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

    @classmethod
    def from_robot(
        cls, robot: RobotParams, config: LocalizerConfig | None = None
    ) -> LocalizerModel:
        cfg = LocalizerConfig() if config is None else config
        w = robot.wheels
        ticks = max(1.0, robot.period / w.loop_dt)
        slip = w.slip_std / np.sqrt(ticks) if cfg.slip is None else cfg.slip
        return cls(
            mounts=robot.sensor_array(),
            geometry=PairGeometry.from_robot(robot),
            ir=IRModel.from_params(robot.sensors),
            inv_wheel_matrix=np.linalg.inv(wheel_matrix_robot(w.angles_array, w.center_dist)),
            metres_per_count=w.metres_per_count,
            noise=OdometryNoise(w.metres_per_count, float(slip), cfg.q_xy, cfg.q_theta),
            gates=cfg.gates,
            quantization_in_r=cfg.quantization_in_r,
            cross_terms=cfg.cross_terms,
            init_cov=np.diag(np.square(cfg.init_std)),
        )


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


def absolute_pose(
    prior: np.ndarray, ir: np.ndarray, walls: Walls, model: LocalizerModel
) -> AbsoluteFix:
    """Steps 3-5: expected readings (eq. 6-8), pair estimates (eq. 9, 10, 12), fusion (eq. 11).

    Args:
        prior: (..., 3) predicted pose [m, m, rad].
        ir: (..., n) measured distances [m], NaN = invalid.
    """
    ir = np.asarray(ir, dtype=np.float64)
    prior = np.asarray(prior, dtype=np.float64)
    expected, line = expected_readings(prior, model.mounts, walls)  # eq. 6-8
    # a wall expected outside the sensor's valid range cannot give a valid reading of it
    in_range = (expected >= model.ir.d_min) & (expected <= model.ir.d_max)
    exp_gated = np.where(in_range, expected, np.inf)
    var_d = distance_variance(ir, model.ir, include_quantization=model.quantization_in_r)  # eq. 5
    pairs = pair_estimates(ir, var_d, exp_gated, line, walls, model.geometry, model.gates)
    z, var = fuse(pairs.z, pairs.var, prior[..., 2])  # eq. 11
    if model.cross_terms:
        cov = fused_covariance(pairs.cov)
    else:
        cov = np.where(np.eye(3, dtype=bool), var[..., :, None], 0.0)
    return AbsoluteFix(z=z, var=var, cov=cov, pairs=pairs, expected=expected, line=line)


def localize_step(
    x: np.ndarray,
    P: np.ndarray,
    encoders: np.ndarray,
    ir: np.ndarray,
    walls: Walls,
    model: LocalizerModel,
) -> tuple[np.ndarray, np.ndarray, AbsoluteFix]:
    """One period for a batch of robots: ``(x (N, 3), P (N, 3, 3), fix)``.

    Args:
        x, P: (N, 3), (N, 3, 3) posterior of the previous period.
        encoders: (N, 3) encoder increments [counts]; ir: (N, n) IR distances [m] (NaN invalid).
        walls: one WallMap for all, or a WallBatch (one map per robot).
    """
    delta, travel = odometry(encoders, model)
    Q = process_noise(x, delta, travel, model.inv_wheel_matrix, model.noise)
    x, P = ekf_predict(x, P, delta, Q)  # eq. 14-18
    fix = absolute_pose(x, ir, walls, model)
    x, P = ekf_update(x, P, fix.z, fix.cov)  # eq. 19-21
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

    def reset(self, pose: np.ndarray, cov: np.ndarray | None = None) -> None:
        """Start from a known pose (the paper gives the robot a correct initial estimate)."""
        pose = np.array(pose, dtype=np.float64)
        if pose.shape != (3,):
            raise ValueError(f"pose must be (3,) (x, y, theta), got shape {pose.shape}")
        pose[2] = wrap_angle(pose[2])
        P0 = self.model.init_cov if cov is None else np.asarray(cov, dtype=np.float64)
        self._ekf = PoseEKF(pose, P0)
        self._odo = pose.copy()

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
        self._odo = motion_model(self._odo, delta)
        Q = process_noise(ekf.x, delta, travel, self.model.inv_wheel_matrix, self.model.noise)
        ekf.predict(delta, Q)  # eq. 14-18
        fix = absolute_pose(ekf.x, ir, self.walls, self.model)  # eq. 6-12
        ekf.update(fix.z, fix.cov)  # eq. 19-21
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
