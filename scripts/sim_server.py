"""``omni-nav sim-server``: the simulator behind SimTwo's remote UDP protocol (paper Fig. 2).

A remote application written for SimTwo (or our ``UdpPlant``) sends 52-byte control packets to
``--port`` (9800) and receives 96-byte state packets on its ``--client-port`` (9801); layouts in
``omni_env.protocol.simtwo`` and ``docs/protocol.md``.

- ``--lockstep`` (default): one simulation step per control packet, answered by one state packet
  (reproducible: the same seed and the same packets give the same frames).
- ``--realtime``: the simulation runs at 25 Hz with the newest wheel references and sends a state
  packet every period to the last client (or to ``host:client-port`` before any client spoke).
- A control packet with ``num != 0`` teleports the robot to (x, y, teta) and restarts the run
  (encoders and time zeroed); ``flags`` bit 0 restarts it at the world's start pose. Either is
  answered by the state at the new pose, without a step.
- Lockstep starts the plant on the first packet (a reset, or else at the start pose), so the
  frames equal those of an in-process ``SimPlant`` with the same seed given the same calls.
- Every packet is untrusted: a wrong size, a non-finite reference or pose, or a teleport outside
  the world's blocks is dropped and counted (``bad_packets``, ``rejected``), never raised. The
  first valid sender is pinned as the client (or the one given with ``--peer HOST:PORT``);
  packets from anyone else are counted (``foreign``) and ignored. ``--client-port 0`` answers to
  the port the control packet came from (handy with ephemeral ports).
- ``--simtwo-compat``: SimTwo's own (Delphi-era) semantics of the link, bit for bit in behaviour
  (docs/protocol.md, "SimTwo's own semantics"): realtime only; ``Number``, ``vt``, ``vn`` and
  ``w`` are sent as 0; a teleport needs ``num = robot index + 1`` (1 here, one robot); ``flags``
  and ``U`` are ignored; each period the state is sent *before* the newest control is applied,
  and the control is zeroed after it, so a client that skips a period stops the wheels for it.

Example::

    omni-nav sim-server --world worlds/paper_maze.xml --lockstep --seed 1
"""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tyro

from omni_env.frames import RobotFrame
from omni_env.model.kinematics import wrap_angle
from omni_env.protocol import simtwo
from omni_env.protocol.peer import PeerPin, parse_address

__all__ = ["Args", "SimServer", "main", "state_from_frame"]


@dataclass
class Args:
    """Options of ``omni-nav sim-server``."""

    world: Path
    """world file (XML scene or maze text)"""
    lockstep: bool = False
    """one step per control packet (the mode used unless --realtime is given)"""
    realtime: bool = False
    """step at 25 Hz in real time instead of lockstep"""
    host: str = "127.0.0.1"
    """address to bind (and to send state to before a client is known)"""
    port: int = 9800
    """UDP port for control packets (0 = ephemeral, printed at start)"""
    client_port: int = 9801
    """UDP port state packets go to (0 = the port the control packet came from)"""
    seed: int = 0
    """seed of the simulator's noise (numpy.random.default_rng(seed))"""
    sensor_noise: bool = True
    """GP2D120 noise on the IR readings"""
    slip: bool = True
    """wheel slip"""
    max_steps: int | None = None
    """stop after this many simulation steps (bounded runs, tests)"""
    duration: float | None = None
    """stop after this many seconds [s]"""
    peer: str | None = None
    """HOST:PORT: accept control packets only from there (default: the first valid sender)"""
    simtwo_compat: bool = False
    """SimTwo's own semantics (realtime; Number/vt/vn/w zero; teleport needs num=1; flags and U
    ignored; state sent before the newest control is applied; control zeroed every period)"""


def state_from_frame(frame: RobotFrame, pose: np.ndarray, prev_pose: np.ndarray | None,
                     period: float) -> simtwo.StatePacket:
    """A state packet from a frame: true pose, robot-frame velocity from the pose change over the
    period (midpoint heading), encoder increments, IR distances (0 = no reading)."""
    vt = vn = w = 0.0
    if prev_pose is not None:
        dth = wrap_angle(pose[2] - prev_pose[2])
        mid = prev_pose[2] + 0.5 * dth
        dx, dy = pose[0] - prev_pose[0], pose[1] - prev_pose[1]
        vt = (np.cos(mid) * dx + np.sin(mid) * dy) / period
        vn = (-np.sin(mid) * dx + np.cos(mid) * dy) / period
        w = dth / period
    return simtwo.StatePacket(
        number=int(frame.seq) & 0x7FFFFFFF,
        x=float(pose[0]), y=float(pose[1]), teta=float(pose[2]),
        vt=float(vt), vn=float(vn), w=float(w),
        odos=tuple(int(e) for e in frame.encoders),
        ir=simtwo.ir_to_wire(frame.ir),
    )


def compat_state(pkt: simtwo.StatePacket) -> simtwo.StatePacket:
    """What SimTwo's Delphi builds put on the wire: ``FillRemote`` writes id, x, y, teta, Odos and
    IRSensors only, so ``Number``, ``vt``, ``vn`` and ``w`` stay 0."""
    return simtwo.StatePacket(0, pkt.x, pkt.y, pkt.teta, 0.0, 0.0, 0.0, pkt.odos, pkt.ir,
                              pkt.ball)


@dataclass
class ServerStats:
    packets: int = 0  # valid control packets
    bad_packets: int = 0  # wrong size (ignored)
    rejected: int = 0  # right size, unusable content (non-finite, teleport outside the world)
    foreign: int = 0  # packets from another address than the pinned client (ignored)
    steps: int = 0  # simulation steps
    resets: int = 0  # teleports / restarts
    sent: int = 0  # state packets sent


@dataclass
class SimServer:
    """The simulation plant served over UDP (see the module docstring)."""

    plant: object  # a SimPlant (reset / step / pose / period)
    host: str = "127.0.0.1"
    port: int = 9800
    client_port: int = 9801
    radius: float = 0.04  # [m] wheel radius (Wref rad/s -> rim m/s)
    peer: tuple[str, int] | None = None  # the only sender accepted (None: the first valid one)
    simtwo_compat: bool = False  # SimTwo's own semantics (module docstring)
    stats: ServerStats = field(default_factory=ServerStats)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((self.host, self.port))
        self.address = self.sock.getsockname()
        self.pin = PeerPin(self.peer)
        self._client: tuple[str, int] | None = None
        self._pending: simtwo.ControlPacket | None = None  # compat: the newest control
        world = getattr(self.plant, "world", None)
        self._arena = None if world is None or not world.blocks else world.bounds
        self._prev_pose: np.ndarray | None = None
        self._refs = np.zeros(3)
        self.frame: RobotFrame | None = None  # the plant starts on the first packet (lockstep)

    # -- plant ---------------------------------------------------------------------------------
    def _reset(self, pose: np.ndarray | None) -> RobotFrame:
        frame = self.plant.reset(pose)
        self._prev_pose = None
        self._refs = np.zeros(3)
        return frame

    def _step(self, refs: np.ndarray) -> RobotFrame:
        self._prev_pose = self.plant.pose
        self.frame = self.plant.step(refs)
        self.stats.steps += 1
        return self.frame

    def _state_bytes(self) -> bytes:
        pkt = state_from_frame(self.frame, self.plant.pose, self._prev_pose, self.plant.period)
        return simtwo.pack_state(compat_state(pkt) if self.simtwo_compat else pkt)

    def _send(self, to: tuple[str, int] | None = None) -> None:
        dest = to or self._client or (self.host, self.client_port)
        try:
            self.sock.sendto(self._state_bytes(), dest)
            self.stats.sent += 1
        except OSError:
            pass

    def _dest(self, addr: tuple[str, int]) -> tuple[str, int]:
        return (addr[0], addr[1] if self.client_port == 0 else self.client_port)

    def _check(self, data: bytes, addr: tuple[str, int]) -> simtwo.ControlPacket | None:
        """The control packet in ``data`` if it is usable and from the client, else None (and
        counted). Never raises."""
        if not self.pin.allowed(addr):
            self.stats.foreign += 1
            return None
        if self.simtwo_compat and len(data) > simtwo.CONTROL_SIZE:
            data = data[:simtwo.CONTROL_SIZE]  # SimTwo reads sizeof(TRemControl) bytes
        try:
            pkt = simtwo.unpack_control(data)
        except ValueError:
            self.stats.bad_packets += 1
            return None
        if self.simtwo_compat:  # U and flags ignored, teleport only for num = robot index + 1
            pkt = simtwo.ControlPacket(wref=pkt.wref, num=1 if pkt.num == 1 else 0, x=pkt.x,
                                       y=pkt.y, teta=pkt.teta)
        if simtwo.check_control(pkt) is not None or (pkt.teleport and not self._inside(pkt)):
            self.stats.rejected += 1
            return None
        self.pin.accept(addr)
        self.stats.packets += 1
        self._client = self._dest(addr)
        return pkt

    def _inside(self, pkt: simtwo.ControlPacket) -> bool:
        if self._arena is None:
            return True
        x0, y0, x1, y1 = self._arena
        return x0 < pkt.x < x1 and y0 < pkt.y < y1

    def _receive(self, data: bytes, addr: tuple[str, int]) -> simtwo.ControlPacket | None:
        pkt = self._check(data, addr)
        if pkt is None:
            return None
        if pkt.reset:
            pose = np.array([pkt.x, pkt.y, pkt.teta], dtype=np.float64) if pkt.teleport else None
            self.frame = self._reset(pose)
            self.stats.resets += 1
        elif self.frame is None:  # stepping before any reset: start at the world's start pose
            self.frame = self._reset(None)
        return pkt

    # -- loops ---------------------------------------------------------------------------------
    def serve_lockstep(self, max_steps: int | None = None, duration: float | None = None) -> None:
        """One step per control packet, answered at once."""
        end = None if duration is None else time.monotonic() + duration
        self.sock.settimeout(0.05)
        while (max_steps is None or self.stats.steps < max_steps) and (
            end is None or time.monotonic() < end
        ):
            try:
                data, addr = self.sock.recvfrom(2048)
            except (TimeoutError, BlockingIOError):
                continue
            except (ConnectionResetError, OSError):  # ICMP port-unreachable of an earlier send
                continue
            pkt = self._receive(data, addr)
            if pkt is None:
                continue
            if not pkt.reset:
                self._step(simtwo.wref_to_rim(pkt.wref, self.radius))
            self._send()

    def serve_realtime(self, max_steps: int | None = None, duration: float | None = None) -> None:
        """Step every period with the newest references; send the state each period."""
        if self.simtwo_compat:
            self._serve_compat(max_steps, duration)
            return

        def on_datagram(data: bytes, addr: tuple[str, int]) -> None:
            pkt = self._receive(data, addr)
            if pkt is not None:
                if pkt.reset:
                    self._send()
                else:
                    self._refs = simtwo.wref_to_rim(pkt.wref, self.radius)

        def on_period() -> None:
            self._step(self._refs)
            self._send()

        self._periodic(on_datagram, on_period, max_steps, duration)

    def _serve_compat(self, max_steps: int | None, duration: float | None) -> None:
        """SimTwo's decision period (Delphi-era ``TFViewer.GLCadencerProgress``): send the state,
        copy the newest control into the wheels, zero the control, then simulate the period."""

        def on_datagram(data: bytes, addr: tuple[str, int]) -> None:
            pkt = self._check(data, addr)
            if pkt is not None:
                self._pending = pkt  # SimTwo overwrites RemControl with every packet

        def on_period() -> None:
            pkt, self._pending = self._pending, None  # ZeroMemory(@RemControl) after use
            if pkt is not None and pkt.teleport:
                self.frame = self._reset(np.array([pkt.x, pkt.y, pkt.teta]))
                self.stats.resets += 1
            self._send()  # the state of the period that just ended
            refs = np.zeros(3) if pkt is None or pkt.teleport else simtwo.wref_to_rim(
                pkt.wref, self.radius)
            self._step(refs)  # the newest control drives the coming period

        self._periodic(on_datagram, on_period, max_steps, duration)

    def _periodic(self, on_datagram: Callable[[bytes, tuple[str, int]], None],
                  on_period: Callable[[], None], max_steps: int | None,
                  duration: float | None) -> None:
        """The wall-clock loop of both serving modes: every datagram that arrives goes to
        ``on_datagram``, and at each period's tick (missed periods skipped) ``on_period`` runs,
        until ``max_steps`` steps or ``duration`` [s]."""
        period = self.plant.period
        if self.frame is None:
            self.frame = self._reset(None)
        t0 = time.monotonic()
        end = None if duration is None else t0 + duration
        k = 0
        while (max_steps is None or self.stats.steps < max_steps) and (
            end is None or time.monotonic() < end
        ):
            next_tick = t0 + (k + 1) * period
            self.sock.settimeout(max(next_tick - time.monotonic(), 0.0) or 1e-4)
            try:
                on_datagram(*self.sock.recvfrom(2048))
            except (TimeoutError, BlockingIOError, ConnectionResetError, OSError):
                pass
            if time.monotonic() >= next_tick:
                k = max(k + 1, int((time.monotonic() - t0) / period))
                on_period()

    def close(self) -> None:
        self.sock.close()


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav sim-server")
    if args.lockstep and args.realtime:
        print("sim-server: choose one of --lockstep and --realtime", file=sys.stderr)
        return 2
    from omni_env.sim_plant import SimPlant
    from omni_env.world_xml import load_world

    world = load_world(args.world)
    plant = SimPlant(world, np.random.default_rng(args.seed), sensor_noise=args.sensor_noise,
                     slip=args.slip)
    if args.simtwo_compat and args.lockstep:
        print("sim-server: --simtwo-compat runs in real time, as SimTwo does; drop --lockstep",
              file=sys.stderr)
        return 2
    try:
        peer = None if args.peer is None else parse_address(args.peer)
    except ValueError as e:
        print(f"sim-server: --peer: {e}", file=sys.stderr)
        return 2
    server = SimServer(plant, args.host, args.port, args.client_port, world.robot.wheels.radius,
                       peer=peer, simtwo_compat=args.simtwo_compat)
    realtime = args.realtime or args.simtwo_compat
    mode = ("realtime, SimTwo semantics" if args.simtwo_compat else
            "realtime" if realtime else "lockstep")
    host, port = server.address
    print(f"sim-server listening on {host}:{port} ({mode}, world {world.name})", flush=True)
    try:
        if realtime:
            server.serve_realtime(args.max_steps, args.duration)
        else:
            server.serve_lockstep(args.max_steps, args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    s = server.stats
    print(f"sim-server done: {s.steps} steps, {s.packets} control packets, {s.resets} resets, "
          f"{s.bad_packets} bad packets ignored, {s.rejected} rejected, {s.foreign} foreign, "
          f"{s.sent} state packets sent", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
