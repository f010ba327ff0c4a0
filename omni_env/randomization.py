"""Domain randomization: the robot a plant really is, drawn around the nominal robot file.

The localizer always runs on the nominal ``RobotParams`` (what a user measured and wrote in the
robot file). A simulated plant may instead be a *true* robot, ``TrueRobot``, whose wheels,
sensors and effects differ from the file by draws from a ``Ranges``. The true values never reach
an estimator; they travel in ``info["plant_params"]`` (``TrueRobot.as_info()``) for metrics.

Presets (``PRESETS``, argued in docs/randomization.md):

- ``"ideal"``: the plant is the nominal file, no noise effects beyond the file's own.
- ``"paper"``: the paper's simulator as published: the file's sensor noise model, the file's slip,
  no parameter errors, no latency.
- ``"realistic"``: a calibrated small robot with GP2D120 sensors: per-unit sensor fit errors of a
  few per cent, mounts within 2 mm and 1.5 deg, wheels within 1.5 % in radius, one GP2D120
  measurement period (38.3 +- 9.6 ms, datasheet) of output latency with a held output, a narrow
  beam cone, rare dropouts and outliers, slip of 2-6 %, motor lag and acceleration within tens of
  per cent, and wheels that stall against walls.
- ``"harsh"``: about twice the realistic spreads, for robustness tests.

A file of ranges (``load_ranges``) is a small XML file in the style of the world files::

    <randomization base="realistic">
      <wheels radius_rel="0.02" center_dist_rel="0.03" angle_deg="1.5"/>
      <ir latency_min="0.02" latency_max="0.06"/>
    </randomization>

Every attribute is a field of ``Ranges`` (units in the field comments); ``base`` names the preset
the file starts from (default ``"ideal"``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import WorldFormatError
from .model.plant import MAX_CONE_RAYS
from .robot import RobotParams

__all__ = [
    "PRESETS",
    "Ranges",
    "SensorTruth",
    "TrueRobot",
    "load_ranges",
    "resolve_ranges",
    "sample_plant",
]


@dataclass(frozen=True)
class SensorTruth:
    """One IR sensor as it really is: mount in the robot frame [m, m, rad] and its true fit."""

    x: float  # [m] robot frame, forward
    y: float  # [m] robot frame, left
    angle: float  # [rad] beam direction in the robot frame
    k1: float  # [1/V] eq. 2 offset
    k2: float  # [1/(V m)] eq. 2 gain
    var_k: float  # [V^2] voltage variance, constant term
    var_d: float  # [V^2/m] voltage variance, term proportional to distance


@dataclass(frozen=True)
class TrueRobot:
    """The true robot of one episode. Per-wheel and per-sensor values, SI units.

    ``nominal`` is the robot file this plant was drawn around (what the localizer uses).
    """

    wheel_radius: tuple[float, float, float]  # [m] true radius of each wheel
    center_dist: tuple[float, float, float]  # [m] true contact distance L_i of each wheel
    wheel_angles: tuple[float, float, float]  # [rad] true axis angle b_i of each wheel
    slip_std: float  # [-] relative per-loop-step wheel slip noise
    motor_tau: float  # [s] first-order motor lag
    max_accel: float  # [m/s^2] rim acceleration limit of the speed loop
    stall_on_contact: bool  # the wheels (and encoders) stop while the body is blocked
    sensors: tuple[SensorTruth, ...]
    ir_latency: float  # [s] age of the IR output at the ADC sample time (0 = none)
    adc_hold: float  # [0, 1] correlation of two ADC samples of one period (1: one held output)
    cone_half_angle: float  # [rad] half-angle of the beam cone (0 = one ray)
    cone_rays: int  # rays across the cone (1 = one ray)
    dropout_rate: float  # [-] probability a reading comes back invalid
    outlier_rate: float  # [-] probability a reading is uniform over the valid range
    nominal: RobotParams = field(repr=False, compare=False, default_factory=RobotParams)

    @classmethod
    def from_robot(cls, robot: RobotParams) -> TrueRobot:
        """The plant that is exactly the robot file (``"ideal"``)."""
        w = robot.wheels
        return cls(
            wheel_radius=(w.radius,) * 3,
            center_dist=(w.center_dist,) * 3,
            wheel_angles=tuple(float(a) for a in w.angles),
            slip_std=w.slip_std,
            motor_tau=w.motor_tau,
            max_accel=w.max_accel,
            stall_on_contact=False,
            sensors=tuple(SensorTruth(s.x, s.y, s.angle, s.k1, s.k2, s.var_k, s.var_d)
                          for s in robot.sensors),
            ir_latency=0.0,
            adc_hold=0.0,
            cone_half_angle=0.0,
            cone_rays=1,
            dropout_rate=0.0,
            outlier_rate=0.0,
            nominal=robot,
        )

    def as_robot(self) -> RobotParams:
        """The true values that fit ``RobotParams`` (wheel values averaged over the wheels), for
        code that takes a robot: the per-wheel differences are lost, the sensors are exact."""
        nom = self.nominal
        wheels = dataclasses.replace(
            nom.wheels, radius=_mean(self.wheel_radius), center_dist=_mean(self.center_dist),
            angles=self.wheel_angles,
            slip_std=self.slip_std, motor_tau=self.motor_tau, max_accel=self.max_accel)
        sensors = tuple(dataclasses.replace(s, x=t.x, y=t.y, angle=t.angle, k1=t.k1, k2=t.k2,
                                            var_k=t.var_k, var_d=t.var_d)
                        for s, t in zip(nom.sensors, self.sensors, strict=True))
        return dataclasses.replace(nom, wheels=wheels, sensors=sensors)

    def as_info(self) -> dict[str, object]:
        """A flat dict of plain floats and arrays for ``info["plant_params"]``."""
        s = self.sensors
        return {
            "wheel_radius": np.asarray(self.wheel_radius),
            "center_dist": np.asarray(self.center_dist),
            "wheel_angles": np.asarray(self.wheel_angles),
            "slip_std": self.slip_std,
            "motor_tau": self.motor_tau,
            "max_accel": self.max_accel,
            "stall_on_contact": self.stall_on_contact,
            "sensor_mounts": np.array([(t.x, t.y, t.angle) for t in s]).reshape(len(s), 3),
            "k1": np.array([t.k1 for t in s]),
            "k2": np.array([t.k2 for t in s]),
            "var_k": np.array([t.var_k for t in s]),
            "var_d": np.array([t.var_d for t in s]),
            "ir_latency": self.ir_latency,
            "adc_hold": self.adc_hold,
            "cone_half_angle": self.cone_half_angle,
            "cone_rays": self.cone_rays,
            "dropout_rate": self.dropout_rate,
            "outlier_rate": self.outlier_rate,
        }


def _mean(values: tuple[float, ...]) -> float:
    """The mean, exact when the values are all equal."""
    return values[0] if len(set(values)) == 1 else math.fsum(values) / len(values)


@dataclass(frozen=True)
class Ranges:
    """How far a true plant may differ from its robot file. Relative spreads are half-widths of
    uniform draws around the nominal value (0.02 = +-2 %); ``*_deg`` and ``*_m`` are absolute
    half-widths; ``*_min``/``*_max`` bound a uniform draw of the value itself."""

    # wheels
    radius_rel: float = 0.0  # [-] per wheel
    center_dist_rel: float = 0.0  # [-] per wheel
    angle_deg: float = 0.0  # [deg] per wheel axis
    slip_min: float | None = None  # [-] slip std drawn in [min, max]; None keeps the file's
    slip_max: float | None = None
    motor_tau_rel: float = 0.0  # [-]
    max_accel_rel: float = 0.0  # [-]
    stall_on_contact: bool = False
    # sensors, per unit
    k1_rel: float = 0.0  # [-]
    k2_rel: float = 0.0  # [-]
    var_scale_max: float = 1.0  # [-] each variance scaled by a log-uniform draw in [1/s, s]
    mount_m: float = 0.0  # [m] per mount coordinate
    mount_deg: float = 0.0  # [deg] per beam direction
    # sensor effects
    latency_min: float = 0.0  # [s] IR output age at the ADC sample time
    latency_max: float = 0.0  # [s]
    adc_hold: float = 0.0  # [0, 1] correlation of the samples of a period (effects.adc_sample_noise)
    cone_half_deg: float = 0.0  # [deg]
    cone_rays: int = 1
    dropout_rate: float = 0.0  # [-] per reading
    outlier_rate: float = 0.0  # [-] per reading

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None or isinstance(v, bool):
                continue
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"Ranges.{f.name} must be finite and >= 0, got {v!r}")
        for lo, hi in (("latency_min", "latency_max"), ("slip_min", "slip_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if (a is None) != (b is None) or (a is not None and a > b):
                raise ValueError(f"Ranges needs {lo} <= {hi} (both set or both None), "
                                 f"got {a!r}, {b!r}")
        for name in ("radius_rel", "center_dist_rel", "motor_tau_rel", "max_accel_rel",
                     "k1_rel", "k2_rel", "dropout_rate", "outlier_rate"):
            if getattr(self, name) >= 1.0:
                raise ValueError(f"Ranges.{name} must be < 1, got {getattr(self, name)!r}")
        if self.adc_hold > 1.0:
            raise ValueError(f"Ranges.adc_hold must be in [0, 1], got {self.adc_hold!r}")
        if self.var_scale_max < 1.0:
            raise ValueError(f"Ranges.var_scale_max must be >= 1, got {self.var_scale_max!r}")
        if not 1 <= self.cone_rays <= MAX_CONE_RAYS or int(self.cone_rays) != self.cone_rays:
            raise ValueError(f"Ranges.cone_rays must be a whole number in [1, {MAX_CONE_RAYS}], "
                             f"got {self.cone_rays!r}")


PRESETS: dict[str, Ranges] = {
    "ideal": Ranges(slip_min=0.0, slip_max=0.0),
    "paper": Ranges(),
    "realistic": Ranges(
        radius_rel=0.015, center_dist_rel=0.02, angle_deg=1.0, slip_min=0.02, slip_max=0.06,
        motor_tau_rel=0.3, max_accel_rel=0.2, stall_on_contact=True,
        k1_rel=0.03, k2_rel=0.03, var_scale_max=2.0, mount_m=0.002, mount_deg=1.5,
        latency_min=0.02, latency_max=0.05, adc_hold=1.0, cone_half_deg=1.5, cone_rays=3,
        dropout_rate=0.005, outlier_rate=0.002),
    "harsh": Ranges(
        radius_rel=0.03, center_dist_rel=0.04, angle_deg=2.0, slip_min=0.04, slip_max=0.10,
        motor_tau_rel=0.5, max_accel_rel=0.3, stall_on_contact=True,
        k1_rel=0.06, k2_rel=0.06, var_scale_max=3.0, mount_m=0.004, mount_deg=3.0,
        latency_min=0.03, latency_max=0.08, adc_hold=1.0, cone_half_deg=3.0, cone_rays=5,
        dropout_rate=0.02, outlier_rate=0.01),
}


def resolve_ranges(randomize: str | Path | Ranges | None) -> Ranges | None:
    """``randomize=`` as envs take it: None (no randomization), a preset name, a ranges file,
    or a ``Ranges``. Raises ValueError naming the presets for an unknown name."""
    if randomize is None or isinstance(randomize, Ranges):
        return randomize
    key = str(randomize)
    if key in PRESETS:
        return PRESETS[key]
    if Path(key).suffix.lower() == ".xml" or Path(key).exists():
        return load_ranges(key)
    raise ValueError(f"randomize={key!r}: expected one of {', '.join(PRESETS)} or a ranges "
                     f"file (.xml)")


def sample_plant(robot: RobotParams, ranges: Ranges | None,
                 rng: np.random.Generator) -> TrueRobot:
    """Draw one true plant around ``robot``. ``ranges=None`` gives the robot file exactly.

    Draws come only from ``rng`` (the env's ``np_random``), in a fixed order, so a seed fixes
    the plant.
    """
    plant = TrueRobot.from_robot(robot)
    if ranges is None:
        return plant
    r = ranges

    def around(value: float, rel: float, n: int | None = None):
        u = rng.uniform(-1.0, 1.0, size=n)
        return value * (1.0 + rel * u)

    w = robot.wheels
    radius = around(w.radius, r.radius_rel, 3)
    center = around(w.center_dist, r.center_dist_rel, 3)
    angles = np.asarray(w.angles) + np.radians(r.angle_deg) * rng.uniform(-1.0, 1.0, 3)
    slip = w.slip_std if r.slip_min is None else rng.uniform(r.slip_min, r.slip_max)
    tau = float(around(w.motor_tau, r.motor_tau_rel))
    accel = float(around(w.max_accel, r.max_accel_rel))
    sensors = []
    log_s = math.log(r.var_scale_max)
    for s in robot.sensors:
        d = rng.uniform(-1.0, 1.0, 7)
        sensors.append(SensorTruth(
            x=s.x + r.mount_m * d[0], y=s.y + r.mount_m * d[1],
            angle=s.angle + math.radians(r.mount_deg) * d[2],
            k1=s.k1 * (1.0 + r.k1_rel * d[3]), k2=s.k2 * (1.0 + r.k2_rel * d[4]),
            var_k=s.var_k * math.exp(log_s * d[5]), var_d=s.var_d * math.exp(log_s * d[6])))
    latency = rng.uniform(r.latency_min, r.latency_max)
    return dataclasses.replace(
        plant, wheel_radius=tuple(map(float, radius)), center_dist=tuple(map(float, center)),
        wheel_angles=tuple(map(float, angles)), slip_std=float(slip), motor_tau=tau,
        max_accel=accel, stall_on_contact=r.stall_on_contact, sensors=tuple(sensors),
        ir_latency=float(latency), adc_hold=r.adc_hold,
        cone_half_angle=math.radians(r.cone_half_deg), cone_rays=int(r.cone_rays),
        dropout_rate=r.dropout_rate, outlier_rate=r.outlier_rate)


# --- ranges files --------------------------------------------------------------------------------

_GROUPS = {
    "wheels": ("radius_rel", "center_dist_rel", "angle_deg", "slip_min", "slip_max",
               "motor_tau_rel", "max_accel_rel", "stall_on_contact"),
    "sensors": ("k1_rel", "k2_rel", "var_scale_max", "mount_m", "mount_deg"),
    "ir": ("latency_min", "latency_max", "adc_hold", "cone_half_deg", "cone_rays",
           "dropout_rate", "outlier_rate"),
}


def load_ranges(path: str | Path) -> Ranges:
    """A ``Ranges`` from a ``<randomization>`` file (module docstring). Raises WorldFormatError
    naming the file and line for anything unexpected."""
    from .world_xml import Reader, read_xml_file

    path = Path(path)
    root = read_xml_file(path)
    r = Reader(path)
    if root.tag != "randomization":
        raise r.error(root, f"expected the root element <randomization>, got <{root.tag}>")
    r.check_attrs(root, ["base"])
    base_name = root.attrs.get("base", "ideal")
    if base_name not in PRESETS:
        raise r.error(root, f"base={base_name!r}: expected one of {', '.join(PRESETS)}")
    values = dataclasses.asdict(PRESETS[base_name])
    kids = r.children(root, list(_GROUPS), single=list(_GROUPS))
    for tag, names in _GROUPS.items():
        for node in kids[tag]:
            r.check_attrs(node, list(names))
            for key in names:
                if key not in node.attrs:
                    continue
                if key == "stall_on_contact":
                    text = r.text(node, key).strip().lower()
                    if text not in ("0", "1", "true", "false"):
                        raise r.error(node, f"{key}= must be 0, 1, true or false, got {text!r}")
                    values[key] = text in ("1", "true")
                elif key == "cone_rays":
                    values[key] = r.integer(node, key, lo=1)
                else:
                    values[key] = r.num(node, key)
    try:
        return Ranges(**values)
    except ValueError as e:
        raise WorldFormatError(path, root.line, str(e)) from None

