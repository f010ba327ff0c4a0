"""The engine's records, declared once: per-robot state, plant and localizer parameters, task.

Each record is a list of named fields (dtype, shape, meaning). A field's shape may name a size of
the robot: ``"sensors"`` (its IR sensor count), ``"pairs"`` (its sensor pairs), ``"terms"`` (the
reward terms) or ``"obs"`` (the observation length); :meth:`Record.dtype` turns the record into a
numpy structured dtype for one robot's sizes. An array of N such records is the storage itself:

- Python reads and writes a field of every robot as ``array["pose"]`` (an (N, 3) strided view,
  no copy), one robot's record as ``array[i]``;
- the kernel takes the record arrays as they are (numba compiles structured dtypes natively) and
  reads ``state.pose`` (the (N, 3) view) or ``params[k].wheel_inv[0, 1]`` by name: the field
  offsets come from the dtype when the kernel compiles. There is no positional contract.

The records:

- :data:`STATE`: one per robot, what a period changes (the true plant, the EKF, the task);
  ``plant`` and ``nominal`` are the rows of the robot's parameters in the two tables below.
- :data:`LOCAL`: the localizer's intermediates of one period (one record per thread, or one per
  robot when the core keeps diagnostics).
- :data:`PLANT`: the true robot the simulator moves (motors, wheels, slip, sensors as mounted).
- :data:`NOMINAL`: the robot as its file says, what the localizer and the controller (action
  scaling) believe. Today each table has one row, made from the same robot file; a randomized
  plant adds rows to ``PLANT`` (or gives each env its own) without a new kernel argument, and the
  localizer keeps reading ``NOMINAL``.
- :data:`TASK`: the episode's constants shared by every robot (reward weights, action mode,
  observation bounds).

A new physical parameter is one new field here, its value where the table is filled
(:func:`plant_table`, :func:`nominal_table`), and its use in the model and the engine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..model.effects import cone_rays
from ..model.ekf import CALIBRATION_STATES
from ..model.motors import lag_gain
from ..model.task import TERMS

# periods of odometry steps kept per robot (localization.MAX_LATENCY_PERIODS, test_schema)
LATENCY_STEPS = 4

__all__ = [
    "CAPACITY",
    "LOCAL",
    "NOMINAL",
    "PAPER_LAYOUT",
    "PLANT",
    "STATE",
    "TASK",
    "Field",
    "Record",
    "capacity",
    "nominal_table",
    "plant_table",
    "task_table",
]

F8, I8 = np.float64, np.int64

# The sensors and pairs a layout holds. numba compiles the kernels once per record dtype (about
# a minute), so robots share layouts: the paper's robot (6 sensors, 3 pairs) has its own, exact
# one (the fastest: padded records cost its vector env a few per cent), every other robot with
# at most 8 sensors and 4 pairs shares the CAPACITY layout, and a bigger robot gets a layout of
# its own counts. Records keep the robot's counts (PLANT.n_sensors, NOMINAL.n_sensors and
# n_pairs); the entries beyond them are unused.
PAPER_LAYOUT = (6, 3)
CAPACITY = (8, 4)


def capacity(sensors: int, pairs: int) -> tuple[int, int]:
    """The (sensors, pairs) sizes of the records for a robot with these counts."""
    if (sensors, pairs) == PAPER_LAYOUT:
        return PAPER_LAYOUT
    return max(int(sensors), CAPACITY[0]), max(int(pairs), CAPACITY[1])


@dataclass(frozen=True)
class Field:
    """One named field: numpy dtype, shape (ints or size names) and meaning with units."""

    name: str
    dtype: type
    shape: tuple[int | str, ...]
    doc: str


@dataclass(frozen=True)
class Record:
    """A declared record: its fields, in storage order."""

    name: str
    fields: tuple[Field, ...]

    def dtype(self, sensors: int, pairs: int) -> np.dtype:
        """The structured dtype for a robot with ``sensors`` IR sensors and ``pairs`` pairs."""
        sizes = {"sensors": sensors, "pairs": pairs, "terms": len(TERMS), "obs": 11 + sensors}
        return np.dtype([(f.name, f.dtype, tuple(sizes.get(d, d) for d in f.shape))
                         for f in self.fields], align=True)

    def zeros(self, n: int, sensors: int, pairs: int) -> np.ndarray:
        """n zeroed records."""
        return np.zeros(n, dtype=self.dtype(sensors, pairs))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)


def _rec(name: str, *rows: tuple) -> Record:
    return Record(name, tuple(Field(*r) for r in rows))


STATE = _rec(
    "state",
    # the true plant
    ("pose", F8, (3,), "true pose x, y [m], theta [rad], world frame"),
    ("wheel", F8, (3,), "actual rim speeds [m/s]"),
    ("enc_rem", F8, (3,), "fractional encoder counts carried, [0, 1)"),
    ("t", F8, (), "time of the last frame [s]"),
    ("seq", I8, (), "frame counter"),
    ("refs", F8, (3,), "rim speed references of the last period [m/s]"),
    ("encoders", I8, (3,), "encoder increments of the last period [counts]"),
    ("ir_true", F8, ("sensors",), "exact beam distances [m], inf = nothing hit"),
    ("ir_delay", F8, ("sensors",), ("the previous frame's exact distances [m] (IR latency), or "
     "with a sample latency the distances at the sample pose")),
    ("pose_hist", F8, (2, 3), "true pose one and two periods ago (sample latency) [m, m, rad]"),
    ("ir_adc", I8, ("sensors",), "ADC sums of the last frame [counts]"),
    ("ir", F8, ("sensors",), "measured distances [m], NaN = invalid"),
    ("prev_xy", F8, (2,), "true position before the last period [m]"),
    ("clearance", F8, (), ("true body clearance at the pose: body edge to the nearest wall [m] "
     "(negative: overlap; inf: no walls)")),
    # the estimator
    ("x", F8, (3,), "EKF mean x, y [m], theta [rad]"),
    ("P", F8, (3, 3), "EKF covariance"),
    ("odo", F8, (3,), "dead-reckoning pose (with diagnostics) [m, m, rad]"),
    ("odo_steps", F8, (LATENCY_STEPS, 3), ("odometry world steps of the last periods, newest "
     "first [m, m, rad] (IR latency compensation)")),
    ("shift", F8, (3,), "odometry motion since the IR sample time [m, m, rad]"),
    ("kappa", F8, (CALIBRATION_STATES,), ("calibration states: the odometry drift k_x, k_y "
     "[rad/m], k_th, t_xx, t_xy, t_yx, t_yy [-], the IR latency offset d_tau [s] "
     "(model.ekf.CALIBRATION_NAMES; stay 0 without calibration)")),
    ("P_xk", F8, (3, CALIBRATION_STATES), ("EKF cross covariance of the pose (rows) and kappa "
     "(columns)")),
    ("P_kk", F8, (CALIBRATION_STATES, CALIBRATION_STATES), "EKF covariance of kappa"),
    # the task
    ("count", I8, (), "waypoints of the route"),
    ("index", I8, (), "next waypoint to reach (== count when done)"),
    ("reward", F8, (), "reward of the last period"),
    ("terms", F8, ("terms",), "weighted reward terms, model.task.TERMS order"),
    # where the robot's data live
    ("group", I8, (), "wall group: row of the wall arrays this robot moves in"),
    ("plant", I8, (), "row of the PLANT table (the true robot)"),
    ("nominal", I8, (), "row of the NOMINAL table (the robot the localizer believes)"),
)

LOCAL = _rec(
    "local",
    ("xp", F8, (3,), "predicted mean [m, m, rad]"),
    ("Pp", F8, (3, 3), "predicted covariance"),
    ("delta", F8, (3,), "odometry displacement, robot frame [m, m, rad]"),
    ("Q", F8, (3, 3), "process noise of the period"),
    ("origins", F8, ("sensors", 2), "sensor origins at the predicted pose, world [m]"),
    ("angles", F8, ("sensors",), "beam angles at the predicted pose, world [rad]"),
    ("expected", F8, ("sensors",), "expected distances from the prior [m] (NaN: not cast)"),
    ("eline", I8, ("sensors",), "expected wall line of each sensor (-1: none)"),
    ("pz", F8, ("pairs", 3), "pair estimates x, y, theta (NaN where none)"),
    ("pvar", F8, ("pairs", 3), "their variances (inf where none, eq. 12)"),
    ("pcross", F8, ("pairs",), "position-angle covariance of each pair (eq. 12)"),
    ("pline", I8, ("pairs",), "the wall line a pair saw (-1: none)"),
    ("pacc", I8, ("pairs", 2), "angle, position estimate accepted by the gates"),
    ("fz", F8, (3,), "fused absolute pose (eq. 11)"),
    ("fvar", F8, (3,), "its variances"),
    ("fcov", F8, (3, 3), "its covariance, the EKF's R"),
)

PLANT = _rec(
    "plant",
    # motors and wheels
    ("max_speed", F8, (), "rim speed limit [m/s]"),
    ("dv_max", F8, (), "largest speed change per speed-loop tick [m/s]"),
    ("motor_gain", F8, (), "first-order lag gain per tick, 1 - exp(-dt / tau) [-]"),
    ("loop_dt", F8, (), "speed-loop tick [s]"),
    ("ticks", I8, (), "speed-loop ticks per period"),
    ("substeps", I8, (), "pose and collision substeps per tick"),
    ("wheel_inv", F8, (3, 3), "inverse of eq. 13 per substep: body (vx, vy, w) dt / substeps"),
    ("metres_per_count", F8, (), "rim travel per encoder count [m]"),
    ("period", F8, (), "control period T [s]"),
    ("slip_std", F8, (), "relative std of the per-tick wheel slip [-]"),
    ("body_radius", F8, (), "collision circle [m]"),
    ("slide", I8, (), "1: keep the motion along a wall after contact"),
    # IR sensors as mounted (robot frame) and their GP2D120 constants (model.ir_sensor)
    ("mount_x", F8, ("sensors",), "sensor position x [m]"),
    ("mount_y", F8, ("sensors",), "sensor position y [m]"),
    ("mount_cos", F8, ("sensors",), "cos of the beam angle"),
    ("mount_sin", F8, ("sensors",), "sin of the beam angle"),
    ("k1", F8, ("sensors",), "eq. 2 offset [1/V]"),
    ("k2", F8, ("sensors",), "eq. 2 gain [1/(V m)]"),
    ("var_k", F8, ("sensors",), "voltage variance, constant part [V^2]"),
    ("var_d", F8, ("sensors",), "voltage variance per metre [V^2/m]"),
    ("vref", F8, ("sensors",), "ADC reference [V]"),
    ("adc_max", F8, ("sensors",), "full scale of one sample [counts]"),
    ("samples", F8, ("sensors",), "samples summed per period"),
    ("d_min", F8, ("sensors",), "valid range, low end [m]"),
    ("d_max", F8, ("sensors",), "valid range, high end [m]"),
    ("d_peak", F8, ("sensors",), "fold-back peak distance [m]"),
    ("fold_v", F8, ("sensors",), "fold-back peak voltage [V]"),
    ("fold_w", F8, ("sensors",), "fold-back width [m]"),
    ("adc_stride", I8, (), "ADC-stream normals per reading (samples; 1 with fast_adc)"),
    ("adc_mode", I8, (), "noise model when noise is on: 1 exact chain, 2 one normal (fast_adc)"),
    ("ir_latency", I8, (), "1: a frame reports the previous period's distances"),
    ("dropout_rate", F8, (), "probability a reading has no return [-]"),
    ("outlier_rate", F8, (), "probability a reading is a spurious return in range [-]"),
    ("latency", F8, (), "IR sample latency: the ADC reads the beam of the pose this long ago [s]"),
    ("cone_rays", I8, (), "rays across the beam cone (1: the beam axis)"),
    ("cone_cos", F8, (8,), "cos of each cone ray's offset from the beam axis"),
    ("cone_sin", F8, (8,), "sin of each cone ray's offset"),
    ("adc_hold", F8, (), ("correlation of two ADC samples of a period (held output) [0, 1]; "
     "with fast_adc its effect on the sum's variance")),
    ("stall", I8, (), "1: blocked wheels roll only as far as the body moved (encoders too)"),
    ("wheel_fwd", F8, (3, 3), "rim travel of a robot-frame displacement, inv(wheel_inv)"),
    ("n_sensors", I8, (), "IR sensors of the robot (the per-sensor fields may hold more)"),
)

NOMINAL = _rec(
    "nominal",
    ("n_sensors", I8, (), "IR sensors of the robot (the per-sensor fields may hold more)"),
    ("n_pairs", I8, (), "sensor pairs of the robot (the per-pair fields may hold more)"),
    # odometry and Q (model.ekf.process_noise)
    ("metres_per_count", F8, (), "rim travel per encoder count [m]"),
    ("count_var", F8, (), "encoder quantization variance, count^2 / 12 [m^2]"),
    ("slip", F8, (), "relative std of slip over a period [-]"),
    ("q_xy2", F8, (), "extra process variance of x, y per period [m^2]"),
    ("q_theta2", F8, (), "extra process variance of theta per period [rad^2]"),
    ("wheel_inv", F8, (3, 3), "inverse of eq. 13: body displacement from rim travel"),
    ("init_cov", F8, (3, 3), "initial EKF covariance"),
    ("latency_periods", F8, (), "IR latency the localizer predicts back over [periods]"),
    ("latency_var", F8, (), ("R's variance of the stated IR latency [periods^2] (0 with the "
     "latency state)")),
    ("period", F8, (), "control period [s] (the latency offset's unit)"),
    ("range_var", F8, (), "R margin of a reading, constant part [m^2]"),
    ("range_rel", F8, (), "R margin of a reading, relative to the distance [-]"),
    ("drift_on", I8, (), "1: the EKF estimates the calibration states (kappa), 0: 3-state EKF"),
    ("drift_cov", F8, (CALIBRATION_STATES, CALIBRATION_STATES),
     "prior covariance of kappa (LocalizerConfig.drift_std, ir_latency_std)"),
    # the sensors as the localizer believes them
    ("mount_x", F8, ("sensors",), "sensor position x [m]"),
    ("mount_y", F8, ("sensors",), "sensor position y [m]"),
    ("mount_angle", F8, ("sensors",), "beam angle [rad]"),
    ("mount_cos", F8, ("sensors",), "cos of the beam angle (the kernels' libm cos)"),
    ("mount_sin", F8, ("sensors",), "sin of the beam angle"),
    ("k1", F8, ("sensors",), "eq. 2 offset [1/V]"),
    ("k2", F8, ("sensors",), "eq. 2 gain [1/(V m)]"),
    ("var_k", F8, ("sensors",), "voltage variance, constant part [V^2]"),
    ("var_d", F8, ("sensors",), "voltage variance per metre [V^2/m]"),
    ("var_q", F8, ("sensors",), "ADC quantization variance of the mean sample [V^2]"),
    ("d_min", F8, ("sensors",), "valid range, low end [m]"),
    ("d_max", F8, ("sensors",), "valid range, high end [m] (also the observation's cap)"),
    ("d_fix", F8, ("sensors",), "farthest reading a pair uses (the noise gate) [m]"),
    # the pairs (model.pairs.PairGeometry)
    ("pair_first", I8, ("pairs",), "sensor at +Ls"),
    ("pair_second", I8, ("pairs",), "sensor at -Ls"),
    ("pair_axis", F8, ("pairs",), "pair axis angle a [rad]"),
    ("half_spacing", F8, ("pairs",), "Ls [m]"),
    ("along_first", F8, ("pairs",), "l_1 [m]"),
    ("along_second", F8, ("pairs",), "l_2 [m]"),
    ("centre_along", F8, ("pairs",), "c_e [m]"),
    ("centre_lateral", F8, ("pairs",), "c_w [m]"),
    # gates and options (model.pairs.PairGates, localization.LocalizerConfig)
    ("gate_angle", F8, (), "angle estimate gate on |measured - expected| [m]"),
    ("gate_position", F8, (), "position estimate gate [m]"),
    ("gate_innovation", F8, (), "innovation gate on the pair estimates [sigma] (inf: off)"),
    ("position_needs_angle", I8, (), "1: a position estimate needs its angle accepted"),
    ("quantization_in_r", I8, (), "1: the ADC quantization variance enters eq. 5"),
    ("cross_terms", I8, (), "1: R keeps each pair's position-angle covariance"),
    # the controller: actions to rim speed references (the env's action convention)
    ("act_scale", F8, (3,), "action -> wheels (m/s) or body (m/s, m/s, rad/s) scale"),
    ("act_matrix", F8, (3, 3), "body velocity -> rim speeds (eq. 13), body mode"),
    ("max_speed", F8, (), "rim speed limit of the controller [m/s]"),
)

TASK = _rec(
    "task",
    ("action_mode", I8, (), "0: wheel actions, 1: body actions"),
    ("weights", F8, ("terms",), "reward weights, model.task.TERMS order"),
    ("tolerance", F8, (), "waypoint reached within this distance [m]"),
    ("near_distance", F8, (), "the near-wall term grows below this [m]"),
    ("clear_margin", F8, (), "the clearance term grows below this body clearance [m]"),
    ("loc_scale", F8, (), "the localization term reaches its cap at this EKF error [m]"),
    ("terminate_on_collision", I8, (), "1: a collision ends the episode"),
    ("obs_low", F8, ("obs",), "observation lower bounds"),
    ("obs_high", F8, ("obs",), "observation upper bounds"),
)

@numba.njit(cache=True)
def _directions(angles):  # pragma: no cover - numba
    # (cos, sin) of beam angles [rad] by the kernels' own libm calls (numpy's vectorized cos
    # may differ in the last bit)
    out = np.empty((angles.shape[0], 2))
    for j in range(angles.shape[0]):
        out[j, 0], out[j, 1] = np.cos(angles[j]), np.sin(angles[j])
    return out


ACTION_MODES = ("wheels", "body")  # codes 0, 1 of TASK.action_mode


def plant_table(params, sensors: int, pairs: int) -> np.ndarray:
    """The PLANT table (1 row) of a ``model.plant.PlantParams``."""
    w, m = params.wheels, params.ir
    t = PLANT.zeros(1, *capacity(sensors, pairs))
    r = t[0]
    r["n_sensors"] = sensors
    r["max_speed"] = w.max_speed
    r["dv_max"] = w.max_accel * w.loop_dt
    r["motor_gain"] = lag_gain(w.loop_dt, w.motor_tau)
    r["loop_dt"] = w.loop_dt
    r["ticks"] = params.loop_steps
    r["substeps"] = params.pose_substeps
    r["wheel_inv"] = params.wheel_inv / params.pose_substeps
    r["metres_per_count"] = params.metres_per_count
    r["period"] = params.period
    r["slip_std"] = params.slip_std
    r["body_radius"] = params.body_radius
    r["slide"] = int(params.slide)
    mounts = np.asarray(params.mounts, dtype=np.float64).reshape(-1, 3)
    n = sensors
    r["mount_x"][:n], r["mount_y"][:n] = mounts[:, 0], mounts[:, 1]
    r["mount_cos"][:n], r["mount_sin"][:n] = np.cos(mounts[:, 2]), np.sin(mounts[:, 2])
    for name in ("k1", "k2", "var_k", "var_d", "vref", "adc_max", "samples", "d_min", "d_max",
                 "d_peak", "fold_v", "fold_w"):
        r[name][:n] = getattr(m, name)
    s_max = int(m.samples.max()) if sensors else 1
    r["adc_stride"] = 1 if params.fast_adc else s_max
    r["adc_mode"] = 2 if params.fast_adc else 1
    r["dropout_rate"], r["outlier_rate"] = params.dropout_rate, params.outlier_rate
    r["stall"] = int(params.stall_on_contact)
    r["adc_hold"] = params.adc_hold
    r["latency"] = params.sample_latency
    r["cone_rays"] = params.cone_rays
    offsets = cone_rays(params.cone_half_angle, params.cone_rays)[0]
    r["cone_cos"][:len(offsets)], r["cone_sin"][:len(offsets)] = np.cos(offsets), np.sin(offsets)
    r["wheel_fwd"] = params.wheel_fwd
    return t


def nominal_table(model, robot, action_mode: str) -> np.ndarray:
    """The NOMINAL table (1 row) of a ``localization.LocalizerModel`` and the robot file's
    wheels (the action scaling of ``action_mode``)."""
    from ..model.kinematics import wheel_matrix_robot

    nz, ir, g, gt = model.noise, model.ir, model.geometry, model.gates
    sensors, pairs = model.mounts.shape[0], g.n_pairs
    t = NOMINAL.zeros(1, *capacity(sensors, pairs))
    r = t[0]
    r["n_sensors"], r["n_pairs"] = sensors, pairs
    r["metres_per_count"] = model.metres_per_count
    r["count_var"] = nz.count**2 / 12.0
    r["slip"] = nz.slip
    r["q_xy2"] = nz.q_xy**2
    r["q_theta2"] = nz.q_theta**2
    r["wheel_inv"] = model.inv_wheel_matrix
    r["init_cov"] = model.init_cov
    r["latency_periods"] = model.latency_periods
    r["latency_var"] = model.latency_var
    r["period"] = model.period
    r["range_var"], r["range_rel"] = model.range_var, model.range_rel
    if model.drift_cov is not None:
        r["drift_on"], r["drift_cov"] = 1, model.drift_cov
    mounts = np.asarray(model.mounts, dtype=np.float64).reshape(-1, 3)
    n, k = sensors, pairs
    r["mount_x"][:n], r["mount_y"][:n], r["mount_angle"][:n] = mounts.T
    r["mount_cos"][:n], r["mount_sin"][:n] = _directions(np.ascontiguousarray(mounts[:, 2])).T
    for name in ("k1", "k2", "var_k", "var_d", "d_min", "d_max"):
        r[name][:n] = getattr(ir, name)
    if sensors:
        q = ir.count_volts
        r["var_q"][:n] = q * q / (12.0 * ir.samples)  # model.ir_sensor.quantization_variance
        r["d_fix"][:n] = model.d_fix
    r["pair_first"][:k], r["pair_second"][:k] = g.first, g.second
    for name, value in (("pair_axis", g.axis), ("half_spacing", g.half_spacing),
                        ("along_first", g.along_first), ("along_second", g.along_second),
                        ("centre_along", g.centre_along),
                        ("centre_lateral", g.centre_lateral)):
        r[name][:k] = value
    r["gate_angle"], r["gate_position"] = gt.angle, gt.position
    r["gate_innovation"] = gt.innovation
    r["position_needs_angle"] = int(gt.position_needs_angle)
    r["quantization_in_r"] = int(model.quantization_in_r)
    r["cross_terms"] = int(model.cross_terms)
    w = robot.wheels
    r["max_speed"] = w.max_speed
    if action_mode == "wheels":
        r["act_scale"], r["act_matrix"] = w.max_speed, np.eye(3)
    else:
        r["act_scale"] = (w.max_speed, w.max_speed, w.max_speed / w.center_dist)
        r["act_matrix"] = wheel_matrix_robot(w.angles_array, w.center_dist)
    return t


def task_table(task, action_mode: str, low: np.ndarray, high: np.ndarray, sensors: int,
               pairs: int) -> np.ndarray:
    """The TASK table (1 row) of a ``model.task.TaskParams``, the action mode and the
    observation bounds (float64)."""
    t = TASK.zeros(1, *capacity(sensors, pairs))
    r = t[0]
    r["action_mode"] = ACTION_MODES.index(action_mode)
    r["weights"] = [task.weights[k] for k in TERMS]
    r["tolerance"] = task.waypoint_tolerance
    r["near_distance"] = task.near_distance
    r["clear_margin"] = task.clear_margin
    r["loc_scale"] = task.loc_scale
    r["terminate_on_collision"] = int(task.terminate_on_collision)
    r["obs_low"][:len(low)], r["obs_high"][:len(high)] = low, high
    return t

