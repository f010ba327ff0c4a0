"""``omni-nav gate``: the paper's Gate application (Fig. 5), serial robot <-> SimTwo UDP link.

The robot (or ``omni-nav robot-emulator``) on ``--port`` sends telemetry every 40 ms; for each
frame the gate sends the remote application a SimTwo state packet (``omni_env.protocol.simtwo``):
the global-vision pose (``--vision-port``) as x, y, teta, the robot-frame velocity from successive
vision poses, the encoder increments as Odos and the IR distances from the ADC sums (eq. 1-2).
Control packets from the remote application become command frames to the robot (wheel speeds
rad/s -> rim mm/s), at most one per telemetry period (a newer control waits for the next frame).
So a remote application, e.g. the env on ``UdpPlant``, talks to the gate exactly as to
``omni-nav sim-server --realtime``. A teleport or restart cannot move a real robot: it is
counted, and answered by the next state.

Safety (docs/protocol.md, "Safety"):

- Every datagram is untrusted. Wrong sizes (``bad_packets``) and non-finite references or poses
  (``rejected``) are dropped and counted, never raised. The first valid sender is pinned as the
  client (or ``--peer HOST:PORT``); packets from others are counted (``foreign``) and ignored.
- References are limited to the robot file's ``max_speed`` and ``max_accel`` (``SerialPlant``).
- E-stop: the 8-byte datagram ``OSTP 01 000000`` to the gate's UDP port (from anyone), or the
  space bar / ``s`` in the gate's terminal, latches a stop: stop frames every period, controls
  ignored, until ``OSTP 00 000000`` from the same sender or ``c`` in the terminal clears it.
- Any exit (SIGTERM, SIGINT, ``q`` in the terminal, an exception, ``--duration``) sends stop
  frames first; SIGTERM sends them from its handler at once.
- If the remote application goes quiet the gate forwards nothing and the robot's watchdog stops
  the wheels within 100 ms of the last command (it trips after 60 ms and brakes).

Example::

    omni-nav robot-emulator --world worlds/paper_maze.xml --vision-port 9900 &
    omni-nav gate --port /dev/pts/3 --vision-port 9900
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import tyro

from omni_env.plants.errors import LinkError
from omni_env.protocol import serial_link as sl
from omni_env.protocol import simtwo
from omni_env.protocol.peer import PeerPin, parse_address

from .cli import UserError

__all__ = ["Args", "Gate", "main"]


@dataclass
class Args:
    """Options of ``omni-nav gate``."""

    port: str
    """serial device of the robot (a pty path from robot-emulator works)"""
    vision_port: int | None = None
    """UDP port the global-vision datagrams arrive on"""
    vision_host: str = "127.0.0.1"
    """address the vision receiver binds (0.0.0.0: a camera on another computer)"""
    vision_clock: Literal["monotonic", "auto"] = "monotonic"
    """vision capture times: "monotonic" (this host's clock) or "auto" (another computer's)"""
    vision_peer: str | None = None
    """HOST:PORT: accept vision datagrams only from there (default: the first valid sender)"""
    world: Path | None = None
    """world file: vision poses outside its blocks are rejected"""
    peer: str | None = None
    """HOST:PORT: accept control packets only from there (default: the first valid sender)"""
    keys: bool = True
    """read the e-stop keys from the terminal (when stdin is one)"""
    host: str = "127.0.0.1"
    """address to bind for control packets"""
    udp_port: int = 9800
    """UDP port for the remote application's control packets (0 = ephemeral, printed)"""
    client_port: int = 9801
    """UDP port the state packets go to (0 = the port control packets come from)"""
    client_host: str = "127.0.0.1"
    """where state packets go before the remote application has spoken"""
    robot: Path | None = None
    """robot file (IR model, wheel radius); default robot when absent"""
    baudrate: int = 115200
    """serial speed"""
    duration: float | None = None
    """stop after this many seconds [s]"""


@dataclass
class GateStats:
    states: int = 0  # state packets sent
    controls: int = 0  # valid control packets
    bad_packets: int = 0  # wrong size (ignored)
    rejected: int = 0  # right size, non-finite content (ignored)
    foreign: int = 0  # from another address than the pinned client (ignored)
    teleports_ignored: int = 0
    estop_datagrams: int = 0  # e-stop engage / clear datagrams received
    ignored_estopped: int = 0  # controls ignored while the e-stop was latched
    stop_frames: int = 0  # command frames sent with the stop flag (e-stop)


@dataclass
class Gate:
    """Bridges a ``SerialPlant`` to SimTwo's UDP packets (see the module docstring)."""

    plant: object  # SerialPlant
    host: str = "127.0.0.1"
    udp_port: int = 9800
    client_port: int = 9801
    client_host: str = "127.0.0.1"
    peer: tuple[str, int] | None = None  # the only control sender accepted (None: the first)
    stats: GateStats = field(default_factory=GateStats)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((self.host, self.udp_port))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.pin = PeerPin(self.peer)
        self._client: tuple[str, int] | None = None
        self._prev_pose: np.ndarray | None = None
        self.radius = self.plant.robot.wheels.radius
        self.period = self.plant.robot.period
        self.reason: str | None = None
        self._stop = threading.Event()
        self.estop: str | None = None  # who latched the e-stop ("terminal" or an address)
        self._pending: np.ndarray | None = None  # references waiting for the next period
        self._sent_this_period = False
        self.keys_fd: int | None = None  # a terminal to read e-stop keys from

    def stop(self) -> None:
        """Make ``run`` return (from another thread or a signal handler)."""
        self._stop.set()

    # -- e-stop --------------------------------------------------------------------------------
    def engage_estop(self, by: str) -> None:
        """Latch the e-stop: stop frames now and every period until ``clear_estop``."""
        self._pending = None
        if self.estop is None:  # (once latched, every telemetry frame gets its stop frame)
            self.estop = by
            print(f"gate: E-STOP engaged by {by}; controls ignored until cleared", flush=True)
            self._send_stop()

    def clear_estop(self, by: str) -> bool:
        """Release the latch if ``by`` engaged it or is the terminal; whether it was released."""
        if self.estop is None or by not in (self.estop, "terminal"):
            return False
        print(f"gate: E-STOP cleared by {by}", flush=True)
        self.estop = None
        return True

    def _send_stop(self) -> None:
        with contextlib.suppress(LinkError):
            self.plant.send(np.zeros(3), sl.CMD_STOP)
            self.stats.stop_frames += 1

    def _on_key(self) -> None:
        try:
            keys = os.read(self.keys_fd, 64).decode("latin-1").lower()
        except OSError:
            self.keys_fd = None
            return
        for k in keys:
            if k in " se":
                self.engage_estop("terminal")
            elif k == "c":
                self.clear_estop("terminal")
            elif k == "q":
                self.stop()

    def _state(self, frame) -> bytes:
        from scripts.sim_server import state_from_frame

        pose = frame.true_pose if frame.true_pose is not None else np.zeros(3)
        pkt = state_from_frame(frame, pose, self._prev_pose, self.period)
        self._prev_pose = None if frame.true_pose is None else pose
        return simtwo.pack_state(pkt)

    def _on_udp(self) -> None:
        for _ in range(256):  # a flood must not starve the serial side
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable of an earlier send, and the like
                continue
            self._datagram(data, addr)

    def _datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram from ``addr``: e-stop, or a control packet of the client. Never raises
        on bad content."""
        estop = simtwo.unpack_estop(data)
        if estop is not None:  # anyone may stop the robot; only the one who stopped it clears
            self.stats.estop_datagrams += 1
            who = f"{addr[0]}:{addr[1]}"
            if estop:
                self.engage_estop(who)
            else:
                self.clear_estop(who)
            return
        if not self.pin.allowed(addr):
            self.stats.foreign += 1
            return
        try:
            pkt = simtwo.unpack_control(data)
        except ValueError:
            self.stats.bad_packets += 1
            return
        if simtwo.check_control(pkt) is not None:
            self.stats.rejected += 1
            return
        self.pin.accept(addr)
        self.stats.controls += 1
        self._client = (addr[0], addr[1] if self.client_port == 0 else self.client_port)
        if self.estop is not None:
            self.stats.ignored_estopped += 1
            return
        if pkt.reset:
            self.stats.teleports_ignored += 1
            refs = np.zeros(3)
        else:
            refs = simtwo.wref_to_rim(pkt.wref, self.radius)
        if self._sent_this_period:  # one command per period: the newest goes with the next frame
            self._pending = refs
        else:
            self.plant.send(refs)
            self._sent_this_period = True

    def _on_serial(self) -> bool:
        """Read telemetry; answer it with the state packet (and the pending command). Whether a
        frame came."""
        frames = self.plant.poll()
        if not frames:
            return False
        self._sent_this_period = False
        if self.estop is not None:
            self._send_stop()
        elif self._pending is not None:
            self.plant.send(self._pending)
            self._pending = None
            self._sent_this_period = True
        frame = self.plant.to_robot_frame(frames)
        dest = self._client or (self.client_host, self.client_port)
        if dest[1] == 0:  # --client-port 0 and nobody has spoken yet: nowhere to send
            return True
        try:
            self.sock.sendto(self._state(frame), dest)
            self.stats.states += 1
        except OSError:
            pass
        return True

    def run(self, duration: float | None = None) -> None:
        """Forward both ways until ``duration`` [s] or a link failure (``reason``)."""
        end = None if duration is None else time.monotonic() + duration
        fd = self.plant.ser.fileno()
        vision = getattr(self.plant, "vision", None)
        last_frame = time.monotonic()
        try:
            while (end is None or time.monotonic() < end) and not self._stop.is_set():
                inputs = [fd, self.sock] + ([self.keys_fd] if self.keys_fd is not None else [])
                if vision is not None:
                    inputs.append(vision.sock)
                r, _, _ = select.select(inputs, [], [], 0.05)
                if self.keys_fd is not None and self.keys_fd in r:
                    self._on_key()
                if vision is not None and vision.sock in r:
                    vision.poll()  # drained as datagrams come: none lost to a full buffer
                if self.sock in r:
                    self._on_udp()
                if fd in r and self._on_serial():
                    last_frame = time.monotonic()
                if time.monotonic() - last_frame > self.plant.timeout:
                    raise LinkError(f"no telemetry for {self.plant.timeout * 1000:.0f} ms")
        except LinkError as e:
            self.reason = e.reason
        finally:
            self.plant.stop()  # whatever ended the loop: stop frames first

    def close(self) -> None:
        """Stop the wheels (stop frames), then close the port and the socket."""
        self.plant.close()
        self.sock.close()


@contextlib.contextmanager
def terminal_keys(enabled: bool):
    """stdin in cbreak mode (keys without Enter, no echo) while inside, if it is a terminal;
    yields its fd, or None."""
    if not enabled or not sys.stdin.isatty():
        yield None
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd, termios.TCSANOW)
        yield fd
    finally:
        termios.tcsetattr(fd, termios.TCSANOW, old)


def send_estop(gate: tuple[str, int], engage: bool = True) -> None:
    """Send the e-stop datagram (engage or clear) to the gate at ``gate`` (host, port)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(simtwo.pack_estop(engage), gate)


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav gate")
    from omni_env.errors import WorldFormatError
    from omni_env.plants.errors import LinkLost
    from omni_env.plants.serial_plant import SerialPlant
    from omni_env.robot import default_robot
    from omni_env.vision import VisionLimits

    robot = default_robot()
    arena = None
    try:
        if args.robot is not None:
            from omni_env.robot_xml import load_robot

            robot = load_robot(args.robot)
        if args.world is not None:
            from omni_env.world_xml import load_world

            world = load_world(args.world, robot if args.robot is not None else None)
            robot, arena = world.robot, world.bounds
        peer = None if args.peer is None else parse_address(args.peer)
        vision_peer = None if args.vision_peer is None else parse_address(args.vision_peer)
        limits = VisionLimits(clock=args.vision_clock, arena=arena)
        plant = SerialPlant(args.port, robot, args.vision_port, args.baudrate,
                            vision_host=args.vision_host, vision_limits=limits,
                            vision_peer=vision_peer)
    except (WorldFormatError, ValueError, LinkLost) as e:
        raise UserError(str(e)) from None
    try:
        gate = Gate(plant, args.host, args.udp_port, args.client_port, args.client_host, peer)
    except OSError as e:
        plant.close()
        raise UserError(f"cannot bind {args.host}:{args.udp_port}: {e}") from None

    def on_sigterm(signum, frame):  # stop frames at once, then leave the loop
        plant.stop()
        gate.stop()

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    host, port = gate.address
    print(f"gate: robot on {args.port}, SimTwo link on {host}:{port}", flush=True)
    try:
        with terminal_keys(args.keys) as fd:
            if fd is not None:
                print("gate: keys: space = E-STOP, c = clear, q = quit", flush=True)
            gate.keys_fd = fd
            gate.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        gate.close()
        signal.signal(signal.SIGTERM, previous)
    s, link = gate.stats, plant.stats.as_dict()
    print(f"gate done: {s.states} states sent, {s.controls} controls, {s.bad_packets} bad packets, "
          f"{s.rejected} rejected, {s.foreign} foreign, {s.estop_datagrams} e-stop datagrams, "
          f"{link['frames']} frames, {link['crc_errors']} CRC errors, {link['lost']} lost, "
          f"{link['clipped']} commands limited"
          + (f", {plant.vision.received} vision poses, {plant.vision.bad} vision datagrams "
             f"refused" if plant.vision is not None else "")
          + (f"; stopped: {gate.reason}" if gate.reason else ""), flush=True)
    return 1 if gate.reason else 0


if __name__ == "__main__":
    sys.exit(main())
