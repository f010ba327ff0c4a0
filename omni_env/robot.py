"""Robot parameters: wheels, motors, encoders and IR sensors, as frozen dataclasses.

Defaults follow SimTwo's ``Omni3.xml`` (DESIGN section 4) and the paper's sensor fit (section III).
Lengths in metres, angles in radians, times in seconds, speeds in m/s at the wheel rim.
The robot file loader (``omni_env.robot_xml.load_robot``) fills these from XML.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "IRParams",
    "RobotParams",
    "VisionParams",
    "WheelParams",
    "default_robot",
    "default_sensors",
]


@dataclass(frozen=True)
class WheelParams:
    """The three omni wheels, their motors and encoders."""

    radius: float = 0.04  # [m] wheel radius
    center_dist: float = 0.09  # [m] L, wheel contact distance from the robot centre (eq. 13)
    angles: tuple[float, float, float] = (
        math.radians(-60.0),
        math.radians(60.0),
        math.radians(180.0),
    )  # [rad] b_i, wheel position angles in the robot frame (SimTwo Omni3)
    ppr: int = 1000  # [counts/rev] encoder resolution
    max_speed: float = 1.0  # [m/s] rim speed limit
    max_accel: float = 4.0  # [m/s^2] rim acceleration limit of the speed loop
    motor_tau: float = 0.03  # [s] first-order motor lag time constant
    loop_dt: float = 0.01  # [s] wheel speed loop period
    slip_std: float = 0.05  # [-] relative std of per-wheel slip noise on each loop step
    # The DC motor behind each wheel, SimTwo Omni3's (firmware in the loop,
    # omni_env.firmware_loop; the lag above is the closed speed loop of the firmware on it):
    supply_v: float = 12.0  # [V] H-bridge supply (SimTwo <motor vmax>)
    motor_ri: float = 0.3  # [ohm] armature resistance (SimTwo <motor ri>)
    motor_ki: float = 0.024  # [N m/A] = [V s/rad] torque / back-emf constant (<motor ki>)
    gear_ratio: float = 12.0  # [-] motor turns per wheel turn (SimTwo <gear ratio>)
    wheel_inertia: float = 2e-3  # [kg m^2] at the wheel axle: tyre, gears and a body share

    @property
    def angles_array(self) -> np.ndarray:
        """Wheel angles b_i as a (3,) float64 array [rad]."""
        return np.asarray(self.angles, dtype=np.float64)

    @property
    def motor_time_constant(self) -> float:
        """Mechanical time constant of the DC motor, J ri / (ki gear)^2 [s]."""
        return self.wheel_inertia * self.motor_ri / (self.motor_ki * self.gear_ratio) ** 2

    @property
    def free_rim_speed(self) -> float:
        """Rim speed at the full supply voltage without load, Vs r / (ki gear) [m/s]."""
        return self.supply_v * self.radius / (self.motor_ki * self.gear_ratio)

    @property
    def metres_per_count(self) -> float:
        """Rim travel of one encoder count [m]."""
        return 2.0 * math.pi * self.radius / self.ppr


@dataclass(frozen=True)
class IRParams:
    """One Sharp GP2D120 sensor: mounting in the robot frame and its model (section III)."""

    x: float  # [m] position in the robot frame (x forward)
    y: float  # [m] position in the robot frame (y left)
    angle: float  # [rad] beam direction in the robot frame
    k1: float = 0.1881  # [1/V] eq. 2 offset (SimTwo "offset")
    k2: float = 4.6779  # [1/(V m)] eq. 2 gain (SimTwo "gain")
    var_k: float = 3e-5  # [V^2] voltage variance, constant term
    var_d: float = 3e-5  # [V^2/m] voltage variance, term proportional to distance
    vref: float = 2.56  # [V] ADC reference voltage (eq. 1)
    adc_bits: int = 8  # ADC resolution
    samples: int = 10  # ADC samples summed per control period (eq. 1, n)
    d_min: float = 0.07  # [m] minimum valid distance
    d_max: float = 1.0  # [m] maximum valid distance

    @property
    def adc_max(self) -> int:
        """Full-scale count of one ADC sample (255 for 8 bits)."""
        return (1 << self.adc_bits) - 1


def default_sensors(
    mount_radius: float = 0.08, half_spacing: float = 0.03
) -> tuple[IRParams, ...]:
    """Three pairs facing 0, +120 and -120 degrees; in pair k sensor 2k sits at +Ls (left of the
    pair axis) and sensor 2k+1 at -Ls, both beams parallel to the pair axis."""
    sensors = []
    for axis_deg in (0.0, 120.0, -120.0):
        a = math.radians(axis_deg)
        cx, cy = mount_radius * math.cos(a), mount_radius * math.sin(a)
        for side in (+1.0, -1.0):
            ox, oy = -side * half_spacing * math.sin(a), side * half_spacing * math.cos(a)
            sensors.append(IRParams(x=cx + ox, y=cy + oy, angle=a))
    return tuple(sensors)


@dataclass(frozen=True)
class VisionParams:
    """The global-vision system of the hardware path (paper section II.B, Fig. 5): an overhead
    camera that measures the robot's world-frame pose at 25 Hz and sends it ``latency`` after the
    capture, with independent Gaussian errors of std ``noise_xy`` on x and y and ``noise_theta``
    on the heading. The robot emulator's vision sender uses these values; the hardware env takes
    them as the nominal uncertainty of its ground truth and of the pose its EKF starts from
    (docs/worlds.md, "The vision block", argues the defaults)."""

    latency: float = 0.06  # [s] capture to datagram sent
    noise_xy: float = 0.003  # [m] std of x and of y
    noise_theta: float = 0.01  # [rad] std of the heading

    @property
    def covariance(self) -> np.ndarray:
        """(3, 3) covariance of one vision pose (x, y, theta) [m^2, m^2, rad^2]."""
        return np.diag([self.noise_xy**2, self.noise_xy**2, self.noise_theta**2])


@dataclass(frozen=True)
class RobotParams:
    """The whole robot. ``pairs`` lists sensor index pairs (left, right) used by the localizer."""

    name: str = "omni3"
    wheels: WheelParams = field(default_factory=WheelParams)
    body_radius: float = 0.09  # [m] collision circle
    sensors: tuple[IRParams, ...] = field(default_factory=default_sensors)
    pairs: tuple[tuple[int, int], ...] = ((0, 1), (2, 3), (4, 5))
    period: float = 0.04  # [s] control period T (25 Hz)
    vision: VisionParams = field(default_factory=VisionParams)  # the hardware path's camera

    @property
    def n_sensors(self) -> int:
        return len(self.sensors)

    def sensor_array(self) -> np.ndarray:
        """Sensor mounts as an (n, 3) array of (x, y, angle) in the robot frame [m, m, rad]."""
        return np.array([(s.x, s.y, s.angle) for s in self.sensors],
                        dtype=np.float64).reshape(-1, 3)


def default_robot() -> RobotParams:
    """The defaults of DESIGN section 4; ``worlds/robots/omni3.xml`` carries the same values."""
    return RobotParams()
