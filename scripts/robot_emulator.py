"""``omni-nav robot-emulator``: the robot's microcontroller, emulated on a pseudo-terminal.

Opens a pty pair (``os.openpty``, raw mode), prints the device path (the gate opens it like a
serial port) and runs the simulator (``SimPlant``) in real time at 25 Hz behind the serial
protocol of ``omni_env.protocol.serial_link``:

- every 40 ms it steps the simulator with the current wheel references and sends a telemetry
  frame (sequence number, its clock in ms, encoder increments, IR ADC sums, status);
- it applies every valid command frame (enable + references, or stop) at the next period;
- watchdog: when no valid command came for 60 ms (``serial_link.WATCHDOG_TIMEOUT``), it trips
  (status bit 0) at the next period boundary and stops the wheels there (rim speeds and
  references zero: the firmware's brake, resolved to the period), until commands return; so the
  wheels are at rest at most 100 ms after the last command, as on the firmware;
- optionally it sends the true pose as the global-vision datagram over UDP (``omni_env.vision``)
  to ``--vision-port``, with the latency and noise of the robot file's ``<vision>`` block
  (``RobotParams.vision``; docs/worlds.md); ``--vision-latency``, ``--vision-noise`` and
  ``--vision-noise-theta`` override them.

``--firmware firmware/build/omni.elf`` runs the robot's real ATmega8 firmware in simavr instead
of the Python logic below (``omni_env.firmware_loop``: the same world, sensors and ground
motion, with DC motors under the firmware's PWM); the pty, the vision sender and the fault
injection stay the same.

Fault injection (all random draws from one seeded Generator): ``--corrupt p`` flips a random bit
of a share p of the telemetry frames on the wire; ``--drop p`` drops a share p; ``--garbage-bursts
r`` inserts bursts of random bytes, r per second on average; ``--stall-after s`` blocks the wheels
after s seconds (encoders stop counting, the robot stops moving, the readings freeze);
``--disconnect-after s`` closes the port after s seconds (the gate sees the device vanish).

Example::

    omni-nav robot-emulator --world worlds/paper_maze.xml --vision-port 9900 --duration 60
"""

from __future__ import annotations

import errno
import os
import select
import signal
import sys
import termios
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

from omni_env.protocol import serial_link as sl
from omni_env.world import World

__all__ = ["Args", "Faults", "RobotEmulator", "RobotFirmware", "SimavrFirmware", "main"]

WATCHDOG = sl.WATCHDOG_TIMEOUT  # [s] no valid reference for this long trips the watchdog


@dataclass
class Args:
    """Options of ``omni-nav robot-emulator``."""

    world: Path
    """world file (XML scene or maze text)"""
    seed: int = 0
    """seed of the simulator noise and of the fault injection"""
    pose: tuple[float, float, float] | None = None
    """start pose x y theta [m m rad] (default: the world's start)"""
    duration: float | None = None
    """stop after this many seconds [s] (default: run until interrupted)"""
    vision_port: int | None = None
    """send the global-vision pose to 127.0.0.1:PORT at 25 Hz"""
    vision_host: str = "127.0.0.1"
    """where the vision datagrams go"""
    vision_noise: float | None = None
    """std of the vision position noise [m] (default: the robot file's <vision noise_xy>)"""
    vision_noise_theta: float | None = None
    """std of the vision heading noise [rad] (default: the robot file's <vision noise_theta>)"""
    vision_latency: float | None = None
    """delay of each vision datagram after capture [s] (default: the robot file's <vision
    latency>)"""
    corrupt: float = 0.0
    """share of telemetry frames with one bit flipped on the wire"""
    drop: float = 0.0
    """share of telemetry frames not sent"""
    garbage_bursts: float = 0.0
    """bursts of 1-64 random bytes per second (mean rate)"""
    stall_after: float | None = None
    """block the wheels after this many seconds [s]"""
    disconnect_after: float | None = None
    """close the port after this many seconds [s]"""
    sensor_noise: bool = True
    """GP2D120 noise on the IR readings"""
    link: Path | None = None
    """also create a symlink to the device at this path"""
    rt_priority: int = 0
    """run the 25 Hz loop under SCHED_FIFO at this priority (needs the right; 0 = normal)"""
    firmware: Path | None = None
    """run this firmware .elf in simavr (``make firmware``) instead of the Python logic"""


@dataclass(frozen=True)
class Faults:
    """Fault injection of the emulator (see the module docstring)."""

    corrupt: float = 0.0  # [-] share of frames with one bit flipped
    drop: float = 0.0  # [-] share of frames dropped
    garbage_bursts: float = 0.0  # [1/s] mean rate of garbage bursts
    stall_after: float | None = None  # [s]
    disconnect_after: float | None = None  # [s]

    def __post_init__(self) -> None:
        for name in ("corrupt", "drop"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be a share in [0, 1], got {getattr(self, name)}")
        if self.garbage_bursts < 0:
            raise ValueError("garbage_bursts must be >= 0")


@dataclass
class FirmwareStats:
    ticks: int = 0  # telemetry periods
    commands: int = 0  # valid command frames received
    sent: int = 0  # telemetry frames written
    dropped: int = 0  # dropped by fault injection
    corrupted: int = 0  # corrupted by fault injection
    garbage_bursts: int = 0
    watchdog_trips: int = 0


class RobotFirmware:
    """The microcontroller's logic, clock-driven (``now`` in seconds of robot time) so it can run
    in real time (``RobotEmulator``) or under a test's clock.

    Args:
        world: the simulated world (and robot).
        rng: the only randomness; spawned into simulator and fault-injection streams.
        faults: fault injection.
        pose: start pose (default ``world.start``).
        sensor_noise: GP2D120 noise.
        watchdog: [s] reference timeout.
    """

    def __init__(
        self,
        world: World,
        rng: np.random.Generator,
        faults: Faults | None = None,
        pose: np.ndarray | None = None,
        sensor_noise: bool = True,
        watchdog: float = WATCHDOG,
    ) -> None:
        from omni_env.sim_plant import SimPlant

        plant_rng, self._fault_rng = rng.spawn(2)
        self.world = world
        self.robot = world.robot
        self.period = self.robot.period
        if self.robot.n_sensors > sl.ADC_CHANNELS:
            raise ValueError(f"robot {self.robot.name!r} has {self.robot.n_sensors} IR sensors: "
                             f"the telemetry frame has {sl.ADC_CHANNELS} ADC channels")
        self.plant = SimPlant(world, plant_rng, sensor_noise=sensor_noise)
        self.frame = self.plant.reset(None if pose is None else np.asarray(pose, float))
        self.faults = faults or Faults()
        self.watchdog = watchdog
        self.decoder = sl.StreamDecoder()
        self.stats = FirmwareStats()
        self.refs = np.zeros(3)  # last commanded rim speeds [m/s]
        self.applied = np.zeros(3)  # references given to the speed loop [m/s]
        self.enabled = False
        self.last_valid = -np.inf  # robot time of the last valid command [s]
        self.tripped = True  # from power-up until the first valid command (not counted)
        self.trip_time: float | None = None  # robot time of the last trip [s]
        self.seq = 0
        self.last_cmd: sl.CommandFrame | None = None

    @property
    def pose(self) -> np.ndarray:
        return self.plant.pose

    @property
    def stalled_at(self) -> float | None:
        return self.faults.stall_after

    def receive(self, data: bytes, now: float) -> None:
        """Bytes from the gate at robot time ``now`` [s]."""
        for f in self.decoder.feed(data):
            if not isinstance(f, sl.CommandFrame):
                continue
            self.stats.commands += 1
            self.last_valid = now
            self.last_cmd = f
            if f.stop or not f.enable:
                self.refs = np.zeros(3)
                self.enabled = False
            else:
                self.refs = np.clip(f.refs, -self.robot.wheels.max_speed,
                                    self.robot.wheels.max_speed)
                self.enabled = True

    def _watchdog(self, now: float) -> bool:
        tripped = now - self.last_valid > self.watchdog + 1e-9
        if tripped and not self.tripped:
            self.stats.watchdog_trips += 1
            self.trip_time = now
        self.tripped = tripped
        return tripped

    def tick(self, now: float) -> bytes:
        """One period ending at robot time ``now`` [s]: apply the references, step the simulator,
        return the telemetry bytes to send (after fault injection)."""
        self.stats.ticks += 1
        tripped = self._watchdog(now)
        if not tripped:
            self.applied = self.refs.copy() if self.enabled else np.zeros(3)
        stalled = self.faults.stall_after is not None and now >= self.faults.stall_after
        if stalled:  # blocked wheels: nothing moves or counts, readings freeze
            enc = np.zeros(3, dtype=np.int64)
            adc = self.frame.ir_adc
        else:
            self.frame = self.plant.step(self.applied)
            enc, adc = self.frame.encoders, self.frame.ir_adc
        if tripped:  # the brake, at the period boundary at or after the trip: wheels at rest
            self.applied = np.zeros(3)
            self.plant.state.wheel[:] = 0.0
        status = (sl.STATUS_WATCHDOG if tripped else 0) | (
            sl.STATUS_MOTORS_ENABLED if self.enabled and not tripped else 0)
        channels = np.zeros(sl.ADC_CHANNELS, dtype=np.int64)  # unused channels read 0
        channels[: len(adc)] = np.clip(adc, 0, 0xFFFF)
        tf = sl.TelemetryFrame(
            self.seq, round(now * 1000.0) & 0xFFFFFFFF,
            tuple(int(e) for e in np.clip(enc, -32768, 32767)),
            tuple(int(a) for a in channels), status,
        )
        self.seq = (self.seq + 1) & 0xFFFF
        return self._inject(sl.encode_frame(tf))

    def _inject(self, wire: bytes) -> bytes:
        return inject_faults(wire, self.faults, self._fault_rng, self.stats, self.period)


def inject_faults(wire: bytes, f: Faults, rng: np.random.Generator, stats: FirmwareStats,
                  period: float) -> bytes:
    """One telemetry frame's bytes (``wire``, ending in its 0x00) after fault injection: maybe
    a garbage burst before it, maybe dropped, maybe one bit flipped; counted in ``stats``."""
    out = b""
    if f.garbage_bursts > 0 and rng.random() < f.garbage_bursts * period:
        out += rng.integers(0, 256, int(rng.integers(1, 65)), dtype=np.uint8).tobytes()
        stats.garbage_bursts += 1
    if f.drop > 0 and rng.random() < f.drop:
        stats.dropped += 1
        return out
    if f.corrupt > 0 and rng.random() < f.corrupt:
        b = bytearray(wire)
        i = int(rng.integers(0, len(b) - 1))  # never the delimiter
        b[i] ^= 1 << int(rng.integers(0, 8))
        wire = bytes(b)
        stats.corrupted += 1
    stats.sent += 1
    return out + wire


class SimavrFirmware:
    """The real firmware in simavr (``omni_env.firmware_loop.FirmwareRobot``) behind the
    emulator, with the same fault injection and statistics as ``RobotFirmware``.

    Unlike ``RobotFirmware`` it keeps its own time: ``run_until(now)`` runs the MCU up to robot
    time ``now`` [s] and returns the telemetry bytes it sent (whole frames, after fault
    injection). The firmware decides when frames go out (every 40 ms of its clock).
    """

    def __init__(self, world: World, rng: np.random.Generator, elf: Path,
                 faults: Faults | None = None, pose: np.ndarray | None = None,
                 sensor_noise: bool = True) -> None:
        from omni_env.firmware_loop import DEFAULT_HARNESS, FirmwareRobot

        robot_rng, self._fault_rng = rng.spawn(2)
        harness = Path(elf).resolve().parent / DEFAULT_HARNESS.name
        self.robot = FirmwareRobot(world, robot_rng, pose, sensor_noise, elf=Path(elf),
                                   harness=harness if harness.is_file() else DEFAULT_HARNESS)
        self.world = world
        self.period = world.robot.period
        self.faults = faults or Faults()
        self.stats = FirmwareStats()
        self._commands = sl.StreamDecoder()
        self._tx = bytearray()
        self._tripped = True  # the firmware starts tripped (not counted as a trip)

    @property
    def pose(self) -> np.ndarray:
        return self.robot.pose

    @property
    def time(self) -> float:
        """Robot (MCU) time [s]."""
        return self.robot.time

    @property
    def step(self) -> float:
        """Lockstep granularity [s]."""
        return self.robot.step_us * 1e-6

    def receive(self, data: bytes, now: float | None = None) -> None:
        """Bytes from the gate (they reach the UART in the next step; ``now`` is unused)."""
        self.stats.commands += sum(isinstance(f, sl.CommandFrame)
                                   for f in self._commands.feed(data))
        self.robot.receive(data)

    def run_until(self, now: float) -> bytes:
        """Run the MCU to robot time ``now`` [s] (at most 400 ms at once: a loaded machine
        falls behind instead of freezing); the telemetry frames completed, faults injected."""
        stall = self.faults.stall_after
        self.robot.stalled = stall is not None and now >= stall
        self._tx += self.robot.advance_to(now)
        out = b""
        while (i := self._tx.find(0)) >= 0:
            wire, self._tx = bytes(self._tx[:i + 1]), self._tx[i + 1:]
            self.stats.ticks += 1
            out += inject_faults(wire, self.faults, self._fault_rng, self.stats, self.period)
        t = self.robot.last_telemetry
        if t is not None and t.watchdog_tripped != self._tripped:
            self._tripped = t.watchdog_tripped
            self.stats.watchdog_trips += self._tripped
        return out

    def close(self) -> None:
        self.robot.close()


@dataclass
class EmulatorLog:
    """Wall-clock timing of the real-time loop (time.monotonic() [s])."""

    ticks: list[float] = field(default_factory=list)  # when each telemetry frame was written
    commands: list[float] = field(default_factory=list)  # when command bytes arrived
    disconnect_time: float | None = None
    overflow: int = 0  # telemetry bytes dropped because nobody read the port
    max_lag: float = 0.0  # [s] the firmware in simavr furthest behind wall-clock time


class RobotEmulator:
    """The firmware on a pseudo-terminal, in real time (``run`` in a thread or in ``main``).

    ``device`` is the path to open (``serial.serial_for_url(device)``).
    """

    def __init__(self, firmware: RobotFirmware, vision=None, link: Path | None = None,
                 rt_priority: int = 0) -> None:
        self.fw = firmware
        self.rt_priority = rt_priority
        self.vision = vision
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave, termios.TCSANOW)
        os.set_blocking(self.master, False)
        self.device = os.ttyname(self.slave)
        self.link = link
        if link is not None:
            Path(link).unlink(missing_ok=True)
            Path(link).symlink_to(self.device)
        self.log = EmulatorLog()
        self._stop = threading.Event()
        self.t0: float | None = None
        self.closed = False

    def robot_time(self, now: float | None = None) -> float:
        return (time.monotonic() if now is None else now) - (self.t0 or 0.0)

    def stop(self) -> None:
        self._stop.set()

    def run(self, duration: float | None = None) -> None:
        """The 25 Hz loop until ``duration`` [s], ``stop()``, or the scheduled disconnect."""
        if isinstance(self.fw, SimavrFirmware):
            return self._run_simavr(duration)
        fw, T = self.fw, self.fw.period
        self._realtime()
        self.t0 = t0 = time.monotonic()
        fw.last_valid = -np.inf
        k = 0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                rt = now - t0
                if duration is not None and rt >= duration:
                    break
                if fw.faults.disconnect_after is not None and rt >= fw.faults.disconnect_after:
                    self.log.disconnect_time = now
                    self._close_fds()
                    break
                next_tick = t0 + (k + 1) * T
                wake = next_tick
                if self.vision is not None and self.vision.next_due() is not None:
                    wake = min(wake, self.vision.next_due())
                if fw.faults.disconnect_after is not None:
                    wake = min(wake, t0 + fw.faults.disconnect_after)
                r, _, _ = select.select([self.master], [], [], max(wake - now, 0.0))
                if r and (data := self._read()):
                    now = time.monotonic()
                    self.log.commands.append(now)
                    fw.receive(data, now - t0)
                now = time.monotonic()
                if now >= next_tick:
                    k = max(k + 1, int((now - t0) / T))  # late: skip missed periods
                    wire = fw.tick(k * T)
                    self._write(wire)
                    self.log.ticks.append(time.monotonic())
                    if self.vision is not None:
                        self.vision.capture(fw.pose, now)
                if self.vision is not None:
                    self.vision.service()
        finally:
            if self.vision is not None:
                self.vision.close()

    def _realtime(self, *pids: int) -> None:
        """SCHED_FIFO for this thread (and ``pids``: the simavr harness, which the loop waits
        on) when ``rt_priority`` asks for it."""
        if self.rt_priority > 0:  # like the robot's MCU: nothing else preempts the loop
            try:
                for pid in (0, *pids):
                    os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(self.rt_priority))
            except (OSError, AttributeError) as e:
                print(f"robot-emulator: no real-time priority ({e})", file=sys.stderr)

    def _read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except BlockingIOError:
            return b""
        except OSError as e:  # EIO: no process has the slave open (yet)
            if e.errno != errno.EIO:
                raise
            time.sleep(0.001)
            return b""

    def _run_simavr(self, duration: float | None) -> None:
        """The firmware in simavr, kept at wall-clock time: robot time = MCU time = wall time
        since the start; the MCU runs in lockstep steps (1 ms) as time passes."""
        fw = self.fw
        self._realtime(fw.robot.harness_pid)
        self.t0 = t0 = time.monotonic()
        cut = fw.faults.disconnect_after
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                rt = now - t0
                if duration is not None and rt >= duration:
                    break
                if cut is not None and rt >= cut:
                    self.log.disconnect_time = now
                    self._close_fds()
                    break
                wake = t0 + fw.time + fw.step
                if self.vision is not None and self.vision.next_due() is not None:
                    wake = min(wake, self.vision.next_due())
                r, _, _ = select.select([self.master], [], [], max(wake - now, 0.0))
                if r and (data := self._read()):
                    self.log.commands.append(time.monotonic())
                    fw.receive(data)
                target = time.monotonic() - t0
                wire = fw.run_until(target)
                self.log.max_lag = max(self.log.max_lag, target - fw.time)
                if wire:
                    self._write(wire)
                    now = time.monotonic()
                    self.log.ticks.append(now)
                    if self.vision is not None:
                        self.vision.capture(fw.pose, now)
                if self.vision is not None:
                    self.vision.service()
        finally:
            if self.vision is not None:
                self.vision.close()

    def _write(self, data: bytes) -> None:
        if not data or self.closed:
            return
        try:
            n = os.write(self.master, data)
            self.log.overflow += len(data) - n
        except (BlockingIOError, OSError):
            self.log.overflow += len(data)

    def _close_fds(self) -> None:
        if not self.closed:
            self.closed = True
            for fd in (self.master, self.slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
            if self.link is not None:
                Path(self.link).unlink(missing_ok=True)

    def close(self) -> None:
        self.stop()
        self._close_fds()
        if isinstance(self.fw, SimavrFirmware):
            self.fw.close()


def make_emulator(world: World, seed: int = 0, faults: Faults | None = None,
                  pose: np.ndarray | None = None, vision_port: int | None = None,
                  vision_host: str = "127.0.0.1", vision_noise: float | None = None,
                  vision_noise_theta: float | None = None, vision_latency: float | None = None,
                  sensor_noise: bool = True,
                  link: Path | None = None, rt_priority: int = 0,
                  firmware: Path | None = None) -> RobotEmulator:
    """Firmware (the Python logic, or the ``firmware`` .elf in simavr), pty and (optionally)
    vision sender, from one seed. The vision noise [m, rad] and latency [s] given as None are
    the world's robot file's (``world.robot.vision``)."""
    fw_rng, vision_rng = np.random.default_rng(seed).spawn(2)
    if firmware is not None:
        fw = SimavrFirmware(world, fw_rng, Path(firmware), faults, pose, sensor_noise)
    else:
        fw = RobotFirmware(world, fw_rng, faults, pose, sensor_noise)
    vision = None
    if vision_port is not None:
        from omni_env.vision import VisionSender

        cam = world.robot.vision
        vision = VisionSender(
            (vision_host, vision_port), vision_rng,
            cam.noise_xy if vision_noise is None else vision_noise,
            cam.noise_theta if vision_noise_theta is None else vision_noise_theta,
            cam.latency if vision_latency is None else vision_latency)
    return RobotEmulator(fw, vision, link, rt_priority)


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav robot-emulator")
    from omni_env.world_xml import load_world

    world = load_world(args.world)
    try:
        faults = Faults(args.corrupt, args.drop, args.garbage_bursts, args.stall_after,
                        args.disconnect_after)
        emu = make_emulator(world, args.seed, faults, None if args.pose is None else
                            np.array(args.pose), args.vision_port, args.vision_host,
                            args.vision_noise, args.vision_noise_theta, args.vision_latency,
                            args.sensor_noise, args.link, args.rt_priority, args.firmware)
    except (FileNotFoundError, ValueError) as e:  # firmware not built; a fault share or a
        print(f"robot-emulator: {e}", file=sys.stderr)  # vision noise or latency out of range
        return 2
    # SIGTERM ends the loop like Ctrl-C: the port closes and the --link symlink goes
    signal.signal(signal.SIGTERM, lambda *_: emu.stop())
    print(emu.device, flush=True)
    what = f"firmware {args.firmware} in simavr" if args.firmware else "25 Hz"
    cam = emu.vision
    print(f"robot-emulator: world {world.name}, {what} on {emu.device}"
          + (f", vision to {args.vision_host}:{args.vision_port} ({cam.latency * 1e3:.0f} ms "
             f"late, noise {cam.noise_xy * 1e3:.1f} mm and {cam.noise_theta:.3f} rad)"
             if cam is not None else ""),
          file=sys.stderr, flush=True)
    try:
        emu.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
    s = emu.fw.stats
    print(f"robot-emulator done: {s.ticks} periods, {s.sent} frames sent, {s.commands} commands, "
          f"{s.dropped} dropped, {s.corrupted} corrupted, {s.garbage_bursts} garbage bursts, "
          f"{s.watchdog_trips} watchdog trips", file=sys.stderr, flush=True)
    if args.firmware and emu.log.max_lag > 2 * emu.fw.period:
        print(f"robot-emulator: the firmware in simavr fell up to {emu.log.max_lag * 1e3:.0f} ms "
              f"behind real time (a busy machine); its clock is right, the wall clock ran ahead",
              file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
