"""Firmware in the loop: the robot's ATmega8 binary in simavr, coupled to the simulated world.

The firmware (``firmware/``, built by ``make firmware``) runs instruction by instruction in
``firmware/build/omni-harness`` (C, libsimavr), a subprocess driven in lockstep over its
stdin/stdout by :class:`Harness` (the byte protocol is at the top of
``firmware/harness/harness.c``). Everything physical stays here, in the simulator's own
functions:

- the DC motors (:func:`dc_motor_step`): the firmware's PWM duty times the supply voltage drives
  each wheel's first-order DC motor (armature inductance neglected) with the robot file's
  constants (``WheelParams.supply_v``, ``motor_ri``, ``motor_ki``, ``gear_ratio``,
  ``wheel_inertia``);
- the encoders: the rim travel in counts, which the harness turns into quadrature edges;
- the ground motion, collisions and slip of ``SimPlant`` (``model.plant.move_robots`` on the rim
  travel of each 10 ms speed-loop tick, as the simulator integrates it);
- the IR sensors: the ray cast of ``raycast`` and the GP2D120 voltage and noise of ``ir_sensor``:
  each ADC conversion gets its own noisy voltage (the simulator's ``adc_sums`` draws one per
  sample), and the firmware sums its 10 samples with the real (simulated) ADC.

One :meth:`FirmwareRobot.step` advances the MCU by ``step_us`` (1 ms): the motors run on the
duty of the previous step (a 1 ms zero-order hold), then the harness runs the firmware with the
new encoder positions, the IR voltages and the bytes received from the gate, and returns the
PWM duty it set and the bytes it sent. Robot time is the MCU's cycle count over its clock.

Example (no pseudo-terminal: a command frame in, telemetry out)::

    robot = FirmwareRobot(world, np.random.default_rng(0))
    robot.receive(encode_frame(CommandFrame(0, (200, 200, 200))))
    wire = robot.advance(0.2)          # 200 ms of MCU time: telemetry bytes
    robot.close()
"""

from __future__ import annotations

import math
import struct
import subprocess
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

import numpy as np

from .model.geometry import cast_rays, sensor_rays
from .model.ir_sensor import voltage, voltage_variance
from .model.plant import PlantParams, move_robots
from .protocol import serial_link as sl
from .robot import RobotParams, WheelParams, default_robot
from .world import World

__all__ = [
    "DEFAULT_ELF",
    "DEFAULT_HARNESS",
    "FirmwareRobot",
    "Harness",
    "HarnessStep",
    "dc_motor_step",
    "firmware_available",
]

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_ELF = ROOT / "firmware" / "build" / "omni.elf"
DEFAULT_HARNESS = ROOT / "firmware" / "build" / "omni-harness"
N_SAMPLES = 4  # voltages per ADC channel and step (harness.c N_SAMPLES)
_MAGIC = 0x484E4D4F  # "OMNH"
_VERSION = 1


def firmware_available(elf: Path = DEFAULT_ELF, harness: Path = DEFAULT_HARNESS) -> str | None:
    """None when the firmware and the harness are built, else what is missing (one line)."""
    for p in (elf, harness):
        if not Path(p).is_file():
            return f"{p} is not built (run `make firmware`)"
    return None


def dc_motor_step(speed: np.ndarray, volts: np.ndarray, wheels: WheelParams,
                  dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The wheels' DC motors over ``dt`` [s] at constant terminal voltages.

    Per wheel, at the rim (v = omega r): ``tau_m dv/dt = v_ss(V) - v`` with the no-load speed
    ``v_ss = V r / (ki gear)`` and ``tau_m = J ri / (ki gear)^2`` (the electrical time constant
    li / ri, well under a millisecond, neglected), solved exactly for the step.

    Args:
        speed: (3,) rim speeds at the start [m/s].
        volts: (3,) terminal voltages [V].
        wheels: the motor constants.
        dt: [s].

    Returns:
        (3,) rim speeds at the end [m/s] and (3,) rim travel over the step [m].
    """
    tau = wheels.motor_time_constant
    v_ss = np.asarray(volts, dtype=np.float64) * (wheels.free_rim_speed / wheels.supply_v)
    decay = math.exp(-dt / tau)
    gap = np.asarray(speed, dtype=np.float64) - v_ss
    return v_ss + gap * decay, v_ss * dt + gap * tau * (1.0 - decay)


# the WheelParams fields firmware/config.h is derived from (the rest does not enter the firmware)
_FIRMWARE_FIELDS = ("radius", "ppr", "max_speed", "max_accel", "motor_tau", "loop_dt",
                    "supply_v", "motor_ri", "motor_ki", "gear_ratio", "wheel_inertia")


def _warn_if_not_the_firmwares_robot(robot: RobotParams) -> None:
    """The firmware's constants are compiled for worlds/robots/omni3.xml: say which of this
    robot's differ (the firmware then runs, but tuned for another robot)."""
    ours, base = robot.wheels, default_robot()
    off = [f for f in _FIRMWARE_FIELDS if getattr(ours, f) != getattr(base.wheels, f)]
    if robot.period != base.period:
        off.append("period")
    if off:
        warnings.warn(f"firmware/config.h is derived for worlds/robots/omni3.xml; this robot "
                      f"differs in {', '.join(off)}: recompute config.h and rebuild "
                      f"(tests/test_firmware.py names each constant)", stacklevel=3)


@dataclass
class HarnessStep:
    """What one harness step returned."""

    cycle: int  # MCU cycles since reset after the step
    busy: int  # cycles the CPU was awake, since reset
    duty: np.ndarray  # (3,) signed PWM duty averaged over the step
    tx: bytes  # UART output
    frame_starts: list[int]  # cycles at which telemetry frames started
    stack_bytes: int  # the stack's high-water mark since reset [bytes] (painted SRAM)


class Harness:
    """The simavr harness subprocess (see ``firmware/harness/harness.c``).

    Args:
        elf: the firmware.
        harness: the harness executable.
        clock_hz: MCU clock; None takes the firmware's (7.3728 MHz).
    """

    def __init__(self, elf: Path = DEFAULT_ELF, harness: Path = DEFAULT_HARNESS,
                 clock_hz: int | None = None) -> None:
        missing = firmware_available(elf, harness)
        if missing:
            raise FileNotFoundError(missing)
        cmd = [str(harness), str(elf)] + ([str(int(clock_hz))] if clock_hz else [])
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      bufsize=0)
        self._in, self._out = self._proc.stdin, self._proc.stdout
        magic, version, self.clock_hz = struct.unpack("<3I", self._read(12))
        if magic != _MAGIC or version != _VERSION:
            self.close()
            raise RuntimeError(f"{harness}: not an omni-harness of version {_VERSION}")

    @property
    def pid(self) -> int:
        """The harness process id (e.g. to give it real-time priority)."""
        return self._proc.pid

    def _read(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self._out.read(n - len(buf))
            if not chunk:
                code = self._proc.poll()
                raise RuntimeError(f"omni-harness exited (code {code}); see its stderr")
            buf += chunk
        return buf

    def step(self, us: int, enc: np.ndarray, volts: np.ndarray, rx: bytes = b"") -> HarnessStep:
        """Advance ``us`` microseconds; ``enc`` (3,) encoder positions at the end [counts],
        ``volts`` (6, 4) the IR pin voltages for the step's conversions [V], ``rx`` bytes to
        the UART."""
        req = (struct.pack("<cI3d", b"A", us, *enc) + np.asarray(volts, "<f4").tobytes()
               + struct.pack("<H", len(rx)) + rx)
        self._in.write(req)
        cycle, busy, d0, d1, d2, n_tx = struct.unpack("<QQ3fH", self._read(30))
        tx = self._read(n_tx)
        (m,) = struct.unpack("<H", self._read(2))
        starts = list(struct.unpack(f"<{m}Q", self._read(8 * m))) if m else []
        (stack,) = struct.unpack("<H", self._read(2))
        return HarnessStep(cycle, busy, np.array([d0, d1, d2]), tx, starts, stack)

    def close(self) -> None:
        if self._proc.poll() is None:
            try:
                self._in.write(b"Q")
                self._in.close()
            except OSError:
                pass
            try:
                self._proc.wait(2.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        for f in (self._in, self._out):
            try:
                f.close()
            except OSError:
                pass


@dataclass
class FirmwareLog:
    """What the firmware did, for tests and figures (robot time [s])."""

    frame_starts: list[float] = field(default_factory=list)  # telemetry frame start times
    telemetry: list[sl.TelemetryFrame] = field(default_factory=list)  # decoded, if kept
    busy_share: float = 0.0  # share of the MCU cycles the CPU was awake
    stack_bytes: int = 0  # the stack's high-water mark since reset [bytes]


class FirmwareRobot:
    """The simulated robot with the real firmware inside (see the module docstring).

    Args:
        world: walls and robot (its motor constants drive the DC motor model).
        rng: the only randomness: IR noise and slip streams are spawned from it.
        pose: start pose (default ``world.start``).
        sensor_noise: GP2D120 noise on the voltages.
        elf, harness: the firmware and harness to run.
        step_us: lockstep granularity [us]; it must divide the speed-loop tick (10 ms).
        keep_telemetry: decode and keep every telemetry frame the firmware sends (``log``).

    A context manager: ``with FirmwareRobot(...) as robot:`` closes the harness at the end.
    """

    def __init__(self, world: World, rng: np.random.Generator, pose: np.ndarray | None = None,
                 sensor_noise: bool = True, elf: Path = DEFAULT_ELF,
                 harness: Path = DEFAULT_HARNESS, step_us: int = 2000,
                 keep_telemetry: bool = False) -> None:
        self.world = world
        self.robot = world.robot
        _warn_if_not_the_firmwares_robot(self.robot)
        if self.robot.n_sensors > sl.ADC_CHANNELS:
            raise ValueError(f"robot {self.robot.name!r} has {self.robot.n_sensors} IR sensors: "
                             f"the firmware has {sl.ADC_CHANNELS} ADC channels")
        self.params = PlantParams.from_robot(self.robot)
        self.wheels = self.robot.wheels
        self._ir_rng, self._slip_rng = rng.spawn(2)
        self.sensor_noise = sensor_noise
        self.step_us = int(step_us)
        self._tick_len = round(self.wheels.loop_dt * 1e6)  # [us]
        if self.step_us <= 0 or self._tick_len % self.step_us:
            raise ValueError(f"step_us must divide the speed-loop tick of {self._tick_len} us, "
                             f"got {step_us}")
        self._pose = np.array(world.start if pose is None else pose, dtype=np.float64)[None]
        self.speed = np.zeros(3)  # rim speeds [m/s]
        self.enc = np.zeros(3)  # encoder positions [counts]
        self._travel = np.zeros(3)  # rim travel of the running speed-loop tick [m]
        self._tick_us = 0
        self._duty = np.zeros(3)
        self._rx = bytearray()
        self.stalled = False  # blocked wheels (fault injection): nothing turns
        self.collision = False
        self.log = FirmwareLog()
        self.keep_telemetry = keep_telemetry
        self._decoder = sl.StreamDecoder()
        self.last_telemetry: sl.TelemetryFrame | None = None  # the newest frame it sent
        self._harness = Harness(elf, harness)
        self.clock_hz = self._harness.clock_hz
        self._cycle = 0
        self._sense()

    # -- state ---------------------------------------------------------------------------
    @property
    def pose(self) -> np.ndarray:
        """(3,) true pose (x, y, theta) [m, m, rad], a copy."""
        return self._pose[0].copy()

    @property
    def time(self) -> float:
        """Robot (MCU) time since reset [s]."""
        return self._cycle / self.clock_hz

    @property
    def duty(self) -> np.ndarray:
        """(3,) signed PWM duty of the last step."""
        return self._duty.copy()

    @property
    def harness_pid(self) -> int:
        """The simavr harness's process id."""
        return self._harness.pid

    @property
    def decoder_stats(self) -> sl.DecoderStats:
        """Counters of the decoder reading the firmware's own telemetry."""
        return self._decoder.stats

    # -- I/O ------------------------------------------------------------------------------
    def receive(self, data: bytes) -> None:
        """Bytes from the gate; they reach the UART in the next step."""
        self._rx += data

    def advance(self, seconds: float) -> bytes:
        """Run ``seconds`` of robot time (whole steps); returns the bytes the firmware sent."""
        out = bytearray()
        for _ in range(max(1, round(seconds * 1e6 / self.step_us))):
            out += self.step()
        return bytes(out)

    def advance_to(self, t: float, max_steps: int = 200) -> bytes:
        """Run whole steps until robot time ``t`` [s] (at most ``max_steps``)."""
        out = bytearray()
        for _ in range(max_steps):
            if self.time + 0.5 * self.step_us * 1e-6 > t:
                break
            out += self.step()
        return bytes(out)

    def step(self) -> bytes:
        """One lockstep step of ``step_us``; returns the UART output."""
        dt = self.step_us * 1e-6
        if self.stalled:
            self.speed[:] = 0.0
        else:  # the duty of the previous step times the supply drives the motors (held)
            self.speed, travel = dc_motor_step(self.speed, self._duty * self.wheels.supply_v,
                                               self.wheels, dt)
            self.enc += travel / self.wheels.metres_per_count
            self._travel += travel
        self._tick_us += self.step_us
        if self._tick_us == self._tick_len:
            self._tick_us = 0
            self._move()
            self._sense()
        rx, self._rx = bytes(self._rx), bytearray()
        r = self._harness.step(self.step_us, self.enc, self._volts(), rx)
        self._cycle = r.cycle
        self._duty = r.duty
        self.log.frame_starts += [c / self.clock_hz for c in r.frame_starts]
        self.log.busy_share = r.busy / max(r.cycle, 1)
        self.log.stack_bytes = r.stack_bytes
        if r.tx:
            frames = [f for f in self._decoder.feed(r.tx) if isinstance(f, sl.TelemetryFrame)]
            if frames:
                self.last_telemetry = frames[-1]
            if self.keep_telemetry:
                self.log.telemetry += frames
        return r.tx

    def close(self) -> None:
        self._harness.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the world ---------------------------------------------------------------------------
    def _move(self) -> None:
        """The speed-loop tick's ground motion (``sim_plant.advance_motion``'s step 3-5)."""
        rim, self._travel = self._travel, np.zeros(3)
        p = self.params
        if p.slip_std > 0.0:
            rim = rim * (1.0 + p.slip_std * self._slip_rng.standard_normal(3))
        delta = (rim @ (p.wheel_inv / p.pose_substeps).T)[None]
        hit = False
        for _ in range(p.pose_substeps):
            hit |= bool(move_robots(self._pose, delta, self.world.walls, p.body_radius,
                                    p.slide)[0])
        self.collision = hit

    def _sense(self) -> None:
        """Exact distances at the pose, then each sensor's pin voltage and per-sample std."""
        origins, angles = sensor_rays(self._pose, self.params.mounts)
        d = cast_rays(origins, angles, self.world.walls)[0][0]
        self.ir_true = d
        model = self.params.ir
        self._v = voltage(d, model)
        # the simulator's per-sample noise: the average of `samples` has variance var_v
        var = voltage_variance(np.where(np.isfinite(d), d, 0.0), model)
        self._std = np.sqrt(model.samples * var) if self.sensor_noise else np.zeros_like(var)

    def _volts(self) -> np.ndarray:
        """(6, 4) voltages for the step's conversions [V]: sensor i on ADC channel i, the
        channels without a sensor at 0 V."""
        v = np.broadcast_to(self._v[:, None], (len(self._v), N_SAMPLES))
        if self.sensor_noise:
            v = v + self._std[:, None] * self._ir_rng.standard_normal(v.shape)
        out = np.zeros((sl.ADC_CHANNELS, N_SAMPLES))
        out[: len(v)] = np.clip(v, 0.0, self.params.ir.vref[:, None])  # the pin saturates
        return out

