"""``omni-nav gate``: the paper's Gate application (Fig. 5), serial robot <-> SimTwo UDP link.

The robot (or ``omni-nav robot-emulator``) on ``--port`` sends telemetry every 40 ms; for each
frame the gate sends the remote application a SimTwo state packet (``omni_env.protocol.simtwo``):
the global-vision pose (``--vision-port``) as x, y, teta, the robot-frame velocity from successive
vision poses, the encoder increments as Odos and the IR distances from the ADC sums (eq. 1-2).
Control packets from the remote application become command frames to the robot (wheel speeds
rad/s -> rim mm/s). So a remote application, e.g. the env on ``UdpPlant``, talks to the gate
exactly as to ``omni-nav sim-server --realtime``. A teleport or restart cannot move a real robot:
it is counted, and answered by the next state.

If the remote application goes quiet the gate forwards nothing and the robot's watchdog stops the
wheels after 100 ms. Wrong-size control packets are counted and ignored.

Example::

    omni-nav robot-emulator --world worlds/paper_maze.xml --vision-port 9900 &
    omni-nav gate --port /dev/pts/3 --vision-port 9900
"""

from __future__ import annotations

import select
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

from omni_env.plants.errors import LinkError
from omni_env.protocol import simtwo

__all__ = ["Args", "Gate", "main"]


@dataclass
class Args:
    """Options of ``omni-nav gate``."""

    port: str
    """serial device of the robot (a pty path from robot-emulator works)"""
    vision_port: int | None = None
    """UDP port the global-vision datagrams arrive on"""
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
    teleports_ignored: int = 0


@dataclass
class Gate:
    """Bridges a ``SerialPlant`` to SimTwo's UDP packets (see the module docstring)."""

    plant: object  # SerialPlant
    host: str = "127.0.0.1"
    udp_port: int = 9800
    client_port: int = 9801
    client_host: str = "127.0.0.1"
    stats: GateStats = field(default_factory=GateStats)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((self.host, self.udp_port))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self._client: tuple[str, int] | None = None
        self._prev_pose: np.ndarray | None = None
        self.radius = self.plant.robot.wheels.radius
        self.period = self.plant.robot.period
        self.reason: str | None = None
        self._stop = threading.Event()

    def stop(self) -> None:
        """Make ``run`` return (from another thread)."""
        self._stop.set()

    def _state(self, frame) -> bytes:
        from scripts.sim_server import state_from_frame

        pose = frame.true_pose if frame.true_pose is not None else np.zeros(3)
        pkt = state_from_frame(frame, pose, self._prev_pose, self.period)
        self._prev_pose = None if frame.true_pose is None else pose
        return simtwo.pack_state(pkt)

    def _on_udp(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, ConnectionResetError):
                return
            try:
                pkt = simtwo.unpack_control(data)
            except ValueError:
                self.stats.bad_packets += 1
                continue
            self.stats.controls += 1
            self._client = (addr[0], addr[1] if self.client_port == 0 else self.client_port)
            if pkt.reset:
                self.stats.teleports_ignored += 1
                self.plant.send(np.zeros(3))
            else:
                self.plant.send(simtwo.wref_to_rim(pkt.wref, self.radius))

    def _on_serial(self) -> None:
        frames = self.plant.poll()
        if not frames:
            return
        frame = self.plant.to_robot_frame(frames)
        dest = self._client or (self.client_host, self.client_port)
        try:
            self.sock.sendto(self._state(frame), dest)
            self.stats.states += 1
        except OSError:
            pass

    def run(self, duration: float | None = None) -> None:
        """Forward both ways until ``duration`` [s] or a link failure (``reason``)."""
        end = None if duration is None else time.monotonic() + duration
        fd = self.plant.ser.fileno()
        last_frame = time.monotonic()
        try:
            while (end is None or time.monotonic() < end) and not self._stop.is_set():
                r, _, _ = select.select([fd, self.sock], [], [], 0.05)
                if self.sock in r:
                    self._on_udp()
                if fd in r:
                    n = self.stats.states
                    self._on_serial()
                    if self.stats.states > n:
                        last_frame = time.monotonic()
                if time.monotonic() - last_frame > self.plant.timeout:
                    raise LinkError(f"no telemetry for {self.plant.timeout * 1000:.0f} ms")
        except LinkError as e:
            self.reason = e.reason

    def close(self) -> None:
        self.sock.close()
        self.plant.close()


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav gate")
    from omni_env.plants.serial_plant import SerialPlant
    from omni_env.robot import default_robot

    robot = default_robot()
    if args.robot is not None:
        from omni_env.robot_xml import load_robot

        robot = load_robot(args.robot)
    plant = SerialPlant(args.port, robot, args.vision_port, args.baudrate)
    gate = Gate(plant, args.host, args.udp_port, args.client_port, args.client_host)
    host, port = gate.address
    print(f"gate: robot on {args.port}, SimTwo link on {host}:{port}", flush=True)
    try:
        gate.run(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        gate.close()
    s, link = gate.stats, plant.stats.as_dict()
    print(f"gate done: {s.states} states sent, {s.controls} controls, {s.bad_packets} bad packets, "
          f"{link['frames']} frames, {link['crc_errors']} CRC errors, {link['lost']} lost"
          + (f"; stopped: {gate.reason}" if gate.reason else ""), flush=True)
    return 1 if gate.reason else 0


if __name__ == "__main__":
    sys.exit(main())
