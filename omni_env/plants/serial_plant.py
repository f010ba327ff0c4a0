"""``SerialPlant``: the robot (or its emulator) on a serial port, as a plant; the paper's Gate.

Telemetry frames (``omni_env.protocol.serial_link``) become RobotFrames: encoder increments as
sent, IR distances from the ADC sums by eq. 1-2 (``ir_sensor.adc_to_distance``), the robot's
timestamp, and, beside the frame as ``true_pose``, the newest global-vision pose
(``omni_env.vision``; None without a vision port). The robot paces the loop: ``step(refs)`` sends
one command frame and returns when the next telemetry frame has arrived.

- Frames that arrived together (the caller was late) are merged: increments summed, the newest
  readings kept (``stats.merged``).
- Frames lost on the wire (sequence gaps of at most ``fill_limit``) have their increments
  estimated as those of the next frame received (constant speed over the gap; ``stats.filled``),
  so odometry does not silently drop distance. Longer gaps are not filled.
- Link loss: no valid telemetry for ``timeout`` seconds, or the port failing (unplugged, emulator
  gone), raises ``LinkLost``; the wheels not turning for ``stall_time`` while the references ask
  for at least ``stall_speed`` raises ``RobotStalled``. All are ``LinkError``; the plant stays
  lost afterwards (``lost`` holds the reason) until ``reopen()``.
- Telemetry age: the robot's ``t_ms`` against the local clock. The offset between the clocks is
  the smallest ``arrival - t_ms`` seen (allowing 100 ppm of drift); a frame whose arrival is more
  than ``max_age`` (2 periods by default) after its time raises ``TelemetryStale`` in ``step``.
  A robot clock that goes backwards (a robot reset) restarts the estimate.
- The robot's watchdog bit on the newest frame of two steps in a row, while commands are being
  sent, raises ``RobotWatchdog`` (the commands do not reach the robot).
- References are limited before they are sent: to ``max_speed`` and to ``max_accel`` times the
  period from the previous command (``stats.clipped``); stop frames reset the ramp to zero.
- Vision poses are aligned to each frame by capture time: the frame's local time is its ``t_ms``
  plus the clock offset, and the pose is interpolated between the vision poses around it, or
  extrapolated over at most ``vision_gap`` (by default the robot file's vision latency plus 2.5
  periods) along the least-squares line through the poses of the last ``vision_window``
  (``VisionReceiver.locate``); ``vision_variance`` is that pose's noise variance over one
  measurement's (None when the frame got no pose).
- ``preflight()`` measures frame rate, CRC error rate, vision presence and the sensor readings.
"""

from __future__ import annotations

import contextlib
import select
import time
from dataclasses import dataclass, field

import numpy as np

from ..frames import RobotFrame
from ..model.ir_sensor import IRModel, adc_to_distance
from ..protocol import serial_link as sl
from ..robot import RobotParams, default_robot
from .errors import LinkError, LinkLost, RobotStalled, RobotWatchdog, TelemetryStale

__all__ = ["LinkStats", "PreflightLimits", "PreflightReport", "SerialPlant"]


@dataclass
class LinkStats:
    """Counters of the gate side of the link (the decoder's are in ``decoder``)."""

    frames: int = 0  # telemetry frames received
    commands: int = 0  # command frames sent
    merged: int = 0  # frames merged into another (arrived together)
    filled: int = 0  # lost frames whose increments were estimated
    watchdog_frames: int = 0  # telemetry frames with the watchdog flag set
    clipped: int = 0  # commands whose references were limited (speed or acceleration)
    clock_resets: int = 0  # the robot's clock went backwards (robot restart)
    reopened: int = 0  # times the port was reopened after a link loss
    vision_interpolated: int = 0  # frames whose vision pose is interpolated
    vision_extrapolated: int = 0  # frames whose vision pose is extrapolated or the nearest
    vision_missing: int = 0  # frames without a vision pose (none close enough in time)
    max_age_ms: float = 0.0  # the oldest telemetry frame used [ms]
    decoder: sl.DecoderStats = field(default_factory=sl.DecoderStats)

    def as_dict(self) -> dict[str, int | float]:
        d = {k: v for k, v in self.__dict__.items() if k != "decoder"}
        d.update(self.decoder.as_dict())
        d.pop("bytes", None)
        d["crc_error_rate"] = self.decoder.crc_error_rate
        return d


@dataclass(frozen=True)
class PreflightLimits:
    """What the pre-flight check demands before the first episode."""

    duration: float = 1.0  # [s] measuring time
    min_rate: float = 20.0  # [Hz] telemetry frame rate (nominal 25)
    max_crc_error_rate: float = 0.2  # [-] share of frames failing the CRC
    max_vision_age: float = 0.25  # [s] newest vision pose at most this old (if vision is used)


@dataclass(frozen=True)
class PreflightReport:
    rate: float  # [Hz]
    crc_error_rate: float  # [-]
    vision_rate: float | None  # [Hz], None without vision
    vision_age: float | None  # [s]
    adc_mean: tuple[float, ...]  # mean ADC sum per sensor
    valid_share: tuple[float, ...]  # share of valid readings per sensor
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.problems

    def table(self) -> str:
        v = "absent" if self.vision_rate is None else (
            f"{self.vision_rate:.1f} Hz, newest {self.vision_age * 1000:.0f} ms old")
        lines = [
            f"  frame rate      {self.rate:6.1f} Hz",
            f"  CRC error rate  {self.crc_error_rate * 100:6.1f} %",
            f"  vision          {v}",
            "  sensors         " + "  ".join(f"{a:6.0f}" for a in self.adc_mean) + "  (ADC sums)",
            "  valid readings  " + "  ".join(f"{s * 100:5.0f}%" for s in self.valid_share),
        ]
        lines.append("  result          " + ("OK" if self.ok else "FAILED: " + "; ".join(
            self.problems)))
        return "\n".join(lines)


class SerialPlant:
    """A plant on the serial protocol (see the module docstring).

    Args:
        port: serial device or pyserial URL (``serial.serial_for_url``), e.g. a pty path.
        robot: robot parameters (IR model, period); the default robot when None.
        vision_port: UDP port of the global-vision datagrams (None: no vision, ``true_pose``
            None).
        baudrate: 115200 (ignored by ptys).
        timeout: [s] longest wait for a telemetry frame before ``LinkLost``.
        stall_time: [s] wheels still for this long while commanded -> ``RobotStalled``.
        stall_speed: [m/s] references at least this large count as "commanded".
        fill_limit: longest sequence gap whose increments are estimated.
        vision_host: address the vision receiver binds (another interface for a camera on
            another computer).
        max_age: [s] oldest usable telemetry (default 2 periods).
        vision_limits: plausibility checks of vision datagrams (arena, times, clock).
        vision_peer: (host, port) the only vision sender accepted (default: the first valid).
        vision_gap: [s] longest time a vision pose may be extrapolated or taken as the nearest
            (default: ``robot.vision.latency`` + 2.5 periods).
        vision_window: [s] the poses captured this long before the newest one are fitted to
            extrapolate (default 4 periods: five poses at 25 Hz).
    """

    def __init__(
        self,
        port: str,
        robot: RobotParams | None = None,
        vision_port: int | None = None,
        baudrate: int = 115200,
        timeout: float = 0.2,
        stall_time: float = 0.5,
        stall_speed: float = 0.05,
        fill_limit: int = 3,
        vision_host: str = "127.0.0.1",
        max_age: float | None = None,
        vision_limits=None,
        vision_peer: tuple[str, int] | None = None,
        vision_gap: float | None = None,
        vision_window: float | None = None,
    ) -> None:
        import serial

        self.robot = robot or default_robot()
        self.period = self.robot.period
        self.timeout, self.stall_time, self.stall_speed = timeout, stall_time, stall_speed
        self.fill_limit = fill_limit
        self.max_age = 2 * self.period if max_age is None else float(max_age)
        self.vision_gap = (self.robot.vision.latency + 2.5 * self.period if vision_gap is None
                           else float(vision_gap))
        self.vision_window = 4 * self.period if vision_window is None else float(vision_window)
        self.vision_variance: float | None = None  # of the last frame's vision pose (above)
        if self.robot.n_sensors > sl.ADC_CHANNELS:
            raise ValueError(
                f"robot {self.robot.name!r} has {self.robot.n_sensors} IR sensors: the serial "
                f"telemetry frame carries {sl.ADC_CHANNELS} ADC channels (docs/protocol.md)")
        self.model = IRModel.from_params(self.robot.sensors)
        self.port = port
        self.baudrate = baudrate
        self._serial_error = (serial.SerialException, OSError)
        self.ser = self._open()
        self.decoder = sl.StreamDecoder()
        self.stats = LinkStats(decoder=self.decoder.stats)
        self.vision = None
        if vision_port is not None:
            from ..vision import VisionReceiver

            self.vision = VisionReceiver(vision_port, vision_host, vision_limits, vision_peer)
        self._prev_refs = np.zeros(3)  # the last references sent [m/s] (acceleration limit)
        self._offset: float | None = None  # local clock - robot clock [s]
        self._watchdog_steps = 0
        self._cmd_seq = 0
        self._last_seq: int | None = None
        self._refs = np.zeros(3)
        self._still = 0.0  # [s] commanded but not turning
        self.lost: str | None = None
        self.last: sl.TelemetryFrame | None = None
        self.arrivals: list[float] = []  # time.monotonic() of each telemetry frame
        self.last_arrival: float | None = None
        self.last_command_time: float | None = None
        self.frame: RobotFrame | None = None

    # -- low level -----------------------------------------------------------------------------
    def _open(self):
        import serial

        try:
            return serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=0)
        except (serial.SerialException, OSError, ValueError) as e:
            raise LinkLost(f"cannot open serial port {self.port}: {e}") from None

    def reopen(self, wait: float = 2.0) -> None:
        """After a link loss: close the port, open it again (the device may come back under the
        same path within ``wait`` [s]), and start afresh (decoder state, clock, references).
        ``LinkLost`` if it cannot be opened."""
        with contextlib.suppress(Exception):
            self.ser.close()
        end = time.monotonic() + wait
        while True:
            try:
                self.ser = self._open()
                break
            except LinkLost:
                if time.monotonic() >= end:
                    raise
                time.sleep(0.05)
        self.decoder = sl.StreamDecoder(stats=self.decoder.stats)
        self.stats.reopened += 1
        self.lost = None
        self._last_seq = None
        self._offset = None
        self._still = 0.0
        self._watchdog_steps = 0
        self._prev_refs = np.zeros(3)

    def _limit(self, refs: np.ndarray) -> np.ndarray:
        """References limited to the robot's speed and, from the previous command, acceleration."""
        w = self.robot.wheels
        dv = w.max_accel * self.period
        out = np.clip(np.clip(refs, self._prev_refs - dv, self._prev_refs + dv), -w.max_speed,
                      w.max_speed)
        if np.any(np.abs(out - refs) > 1e-12):
            self.stats.clipped += 1
        return out

    def _fail(self, reason: str) -> None:
        self.lost = reason
        raise LinkLost(reason)

    def send(self, refs: np.ndarray, flags: int = sl.CMD_ENABLE) -> None:
        """Send one command frame: rim speed references (3,) [m/s] and flags."""
        if self.lost:
            raise LinkLost(self.lost)
        moving = flags & sl.CMD_ENABLE and not flags & sl.CMD_STOP
        refs = self._limit(np.asarray(refs, dtype=np.float64)) if moving else np.zeros(3)
        cmd = sl.CommandFrame.from_rim(self._cmd_seq, refs, flags)
        self._cmd_seq = (self._cmd_seq + 1) & 0xFFFF
        try:
            self.ser.write(sl.encode_frame(cmd))
        except self._serial_error as e:
            self._fail(f"serial port {self.port} failed on write: {e}")
        self.stats.commands += 1
        self.last_command_time = time.monotonic()
        self._prev_refs = refs
        self._refs = cmd.refs if moving else np.zeros(3)

    def _read(self) -> list[sl.TelemetryFrame]:
        try:
            data = self.ser.read(4096)
        except self._serial_error as e:
            self._fail(f"serial port {self.port} failed: {e}")
        out = [f for f in self.decoder.feed(data) if isinstance(f, sl.TelemetryFrame)]
        if out:
            now = time.monotonic()
            for f in out:
                self._track_clock(f, now)
            self.arrivals.extend([now] * len(out))
            if len(self.arrivals) > 10_000:
                del self.arrivals[:5000]
            self.last_arrival = now
        return out

    def _track_clock(self, f: sl.TelemetryFrame, now: float) -> None:
        """Update the clock offset (local - robot) with a frame that arrived at ``now``."""
        t = f.t_ms / 1000.0
        d = now - t
        if self.last is not None and f.t_ms < self.last.t_ms and self._offset is not None:
            self.stats.clock_resets += 1  # the robot restarted: its clock began again
            self._offset = None
        if self._offset is None or self.last_arrival is None:
            self._offset = d
        else:  # allow the robot's crystal 100 ppm of drift
            self._offset = min(self._offset + 1e-4 * max(now - self.last_arrival, 0.0), d)
        self.last = f

    def frame_age(self, f: sl.TelemetryFrame, now: float | None = None) -> float:
        """[s] how long ago (local clock) the robot stamped ``f``, as far as the clocks tell."""
        now = time.monotonic() if now is None else now
        return now - (f.t_ms / 1000.0 + (self._offset or 0.0))

    def local_time(self, f: sl.TelemetryFrame) -> float:
        """The local ``time.monotonic()`` [s] at which the robot stamped ``f``."""
        return f.t_ms / 1000.0 + (self._offset or 0.0)

    def poll(self) -> list[sl.TelemetryFrame]:
        """Telemetry frames available now (non-blocking)."""
        if self.lost:
            raise LinkLost(self.lost)
        return self._read()

    def wait_frames(self, timeout: float | None = None) -> list[sl.TelemetryFrame]:
        """Block until at least one telemetry frame arrived (and take all that are there);
        ``LinkLost`` after ``timeout`` [s] (default ``self.timeout``)."""
        if self.lost:
            raise LinkLost(self.lost)
        timeout = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        frames = self._read()
        fd = self.ser.fileno()
        while not frames:
            left = deadline - time.monotonic()
            if left <= 0:
                self._fail(f"no telemetry from {self.port} for {timeout * 1000:.0f} ms")
            try:
                select.select([fd], [], [], left)
            except (OSError, ValueError) as e:
                self._fail(f"serial port {self.port} failed: {e}")
            frames = self._read()
        time.sleep(0)  # let a frame being written right now complete
        return frames + self._read()

    def vision_pose(self, wait: float = 0.0) -> np.ndarray | None:
        """The newest vision pose (x, y, theta), waiting up to ``wait`` [s] for a first one."""
        if self.vision is None:
            return None
        end = time.monotonic() + wait
        v = self.vision.poll()
        while v is None and time.monotonic() < end:
            time.sleep(0.005)
            v = self.vision.poll()
        return None if v is None else v.pose

    def vision_pose_at(self, t: float) -> np.ndarray | None:
        """The vision pose at local time ``t`` [s] (module docstring); None when there is none
        close enough in time. Sets ``vision_variance``."""
        self.vision.poll()
        h = self.vision.history
        found = self.vision.locate(t, self.vision_gap, fit_window=self.vision_window)
        if found is None:
            self.stats.vision_missing += 1
            self.vision_variance = None
            return None
        if t > h[-1][0]:  # newer than the newest pose (vision latency): extrapolated
            self.stats.vision_extrapolated += 1
        else:
            self.stats.vision_interpolated += 1
        pose, self.vision_variance = found
        return pose

    def to_robot_frame(self, frames: list[sl.TelemetryFrame]) -> RobotFrame:
        """One RobotFrame from consecutive telemetry frames (merged, lost increments filled)."""
        enc = np.zeros(3, dtype=np.int64)
        for f in frames:
            e = np.asarray(f.encoders, dtype=np.int64)
            gap = 0 if self._last_seq is None else (f.seq - self._last_seq - 1) & 0xFFFF
            if 0 < gap <= self.fill_limit:
                enc += gap * e
                self.stats.filled += gap
            enc += e
            self._last_seq = f.seq
            self.stats.frames += 1
            if f.watchdog_tripped:
                self.stats.watchdog_frames += 1
        self.stats.merged += len(frames) - 1
        last = frames[-1]
        adc = np.asarray(last.adc[: self.robot.n_sensors], dtype=np.int64)  # sensor i: channel i
        pose = self.vision_pose_at(self.local_time(last)) if self.vision is not None else None
        return RobotFrame(
            t=last.t_ms / 1000.0,
            seq=int(last.seq),
            encoders=enc,
            ir_adc=adc,
            ir=adc_to_distance(adc, self.model),  # eq. 1-2
            collision=False,
            true_pose=None if pose is None else np.array(pose, dtype=np.float64),
            flags=int(last.status),
        )

    def _check_stall(self, frame: RobotFrame) -> None:
        # one period per step, whatever was merged: frames queued while the caller was late
        # predate its command and must not count as "commanded but still"
        commanded = np.max(np.abs(self._refs)) >= self.stall_speed
        if commanded and not np.any(frame.encoders):
            self._still += self.period
        else:
            self._still = 0.0
        if self._still >= self.stall_time - 1e-9:
            reason = (f"robot stalled: wheels still for {self._still:.2f} s with references up "
                      f"to {np.max(np.abs(self._refs)):.2f} m/s")
            self.lost = reason
            raise RobotStalled(reason)

    # -- plant interface -----------------------------------------------------------------------
    def reset(self, pose: np.ndarray | None = None) -> RobotFrame:
        """Zero references, discard what is queued, return the next frame. A real robot cannot be
        teleported: ``pose`` is not sent (the env starts its estimate there)."""
        self.send(np.zeros(3))
        self._read()  # drop queued frames: the episode starts from a fresh one
        self._still = 0.0
        self._watchdog_steps = 0
        frames = self.wait_frames()
        self._last_seq = None
        self.frame = self.to_robot_frame(frames[-1:])
        return self.frame

    def step(self, wheel_refs: np.ndarray) -> RobotFrame:
        """Send rim speed references (3,) [m/s]; the frame(s) of the next period."""
        refs = np.asarray(wheel_refs, dtype=np.float64)
        if refs.shape != (3,) or not np.all(np.isfinite(refs)):
            raise ValueError(f"wheel_refs must be finite (3,) rim speeds [m/s], got {refs!r}")
        self.send(refs)
        frames = self.wait_frames()
        self.frame = self.to_robot_frame(frames)
        self._check_age(frames[-1])
        self._check_watchdog(frames[-1])
        self._check_stall(self.frame)
        return self.frame

    def _check_age(self, f: sl.TelemetryFrame) -> None:
        age = self.frame_age(f, self.last_arrival)
        self.stats.max_age_ms = max(self.stats.max_age_ms, age * 1000.0)
        if age > self.max_age + 1e-9:
            reason = (f"telemetry stale: frame {f.seq} arrived {age * 1000:.0f} ms after the robot "
                      f"stamped it (bound {self.max_age * 1000:.0f} ms)")
            self.lost = reason
            raise TelemetryStale(reason)

    def _check_watchdog(self, f: sl.TelemetryFrame) -> None:
        # the first frame after a command may predate its arrival: two steps in a row
        self._watchdog_steps = self._watchdog_steps + 1 if f.watchdog_tripped else 0
        if self._watchdog_steps >= 2:
            reason = (f"robot watchdog tripped: the robot has had no valid command for "
                      f"{sl.WATCHDOG_TIMEOUT * 1000:.0f} ms although commands are being sent "
                      f"(command line cut?)")
            self.lost = reason
            raise RobotWatchdog(reason)

    def stop(self) -> None:
        """Stop the wheels (best effort, also on a failing link)."""
        with contextlib.suppress(Exception):  # stopping must never raise
            if not self.ser.is_open:
                return
            for _ in range(2):
                cmd = sl.CommandFrame(self._cmd_seq, (0, 0, 0), sl.CMD_STOP)
                self._cmd_seq = (self._cmd_seq + 1) & 0xFFFF
                self.ser.write(sl.encode_frame(cmd))
            self.ser.flush()
        self._refs = np.zeros(3)
        self._prev_refs = np.zeros(3)

    def close(self) -> None:
        """Stop the wheels and close the port and the vision socket."""
        self.stop()
        with contextlib.suppress(Exception):  # closing must never raise either
            self.ser.close()
        if self.vision is not None:
            self.vision.close()

    def preflight(self, limits: PreflightLimits | None = None) -> PreflightReport:
        """Hold the robot still for ``limits.duration`` and measure the link (see the report)."""
        limits = limits or PreflightLimits()
        crc0, ok0 = self.decoder.stats.crc_errors, self.decoder.stats.frames
        if self.vision is not None:
            self.vision.poll()  # count only what arrives during the check
        vis0 = self.vision.received if self.vision is not None else 0
        adc, valid = [], []
        problems: list[str] = []
        t0 = time.monotonic()
        n = 0
        try:
            self._read()
            while time.monotonic() - t0 < limits.duration:
                self.send(np.zeros(3))
                frames = self.wait_frames()
                fr = self.to_robot_frame(frames)
                n += len(frames)
                adc.append(fr.ir_adc)
                valid.append(fr.ir_valid)
        except LinkError as e:
            problems.append(str(e))
        elapsed = max(time.monotonic() - t0, 1e-9)
        self._last_seq = None
        rate = n / elapsed
        crc = self.decoder.stats.crc_errors - crc0
        good = self.decoder.stats.frames - ok0
        crc_rate = crc / (crc + good) if crc + good else 0.0
        ns = self.robot.n_sensors
        adc_a = np.array(adc, dtype=np.float64).reshape(len(adc), ns)  # (frames, sensors)
        valid_a = np.array(valid, dtype=bool).reshape(len(valid), ns)
        adc_mean = tuple(float(v) for v in (adc_a.mean(0) if len(adc_a) else np.zeros(ns)))
        valid_share = tuple(float(v) for v in (valid_a.mean(0) if len(valid_a) else
                                                np.zeros(ns)))
        if rate < limits.min_rate:
            problems.append(f"frame rate {rate:.1f} Hz < {limits.min_rate:.0f} Hz")
        if crc_rate > limits.max_crc_error_rate:
            problems.append(f"CRC error rate {crc_rate:.1%} > {limits.max_crc_error_rate:.0%}")
        vision_rate = vision_age = None
        if self.vision is not None:
            vision_rate = (self.vision.received - vis0) / elapsed
            vision_age = self.vision.age()
            if not vision_age <= limits.max_vision_age:
                problems.append("no vision pose" if self.vision.latest is None else
                                f"vision pose {vision_age * 1000:.0f} ms old")
        if len(adc_a):
            dead = [i for i in range(ns) if not np.any(adc_a[:, i] > 0)]
            if dead:
                problems.append(f"sensors {dead} read 0 (unplugged?)")
            if ns and not valid_a.any():  # (a robot without IR sensors has none to check)
                problems.append("no sensor gives a valid reading")
        return PreflightReport(rate, crc_rate, vision_rate, vision_age, adc_mean, valid_share,
                               tuple(problems))
