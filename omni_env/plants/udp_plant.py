"""``UdpPlant``: the env's backend on SimTwo's UDP link (our ``sim-server``, SimTwo, or the gate).

``step(refs)`` sends one control packet (wheel references as float32 rad/s) and waits for the next
state packet; against ``sim-server --lockstep`` that is exactly one simulation step per call.
``reset(pose)`` sends a teleport (``num = 1``, pose) or, without a pose, a restart (``flags`` bit
0), and returns the state that answers it.

What crosses the wire, and what the frames hold:

- encoder increments: int32, exact;
- IR distances: float32 (0 = no reading). Our simulator's readings are ADC-quantized (eq. 1-2), so
  the plant recovers the ADC sum whose distance rounds to the received float32 and reports that
  sum's float64 distance: exactly the simulator's reading (``exact_ir=True``). When no sum
  matches (SimTwo's own, unquantized readings) the float32 value is used and ``ir_adc`` is the
  nearest sum;
- the true pose: float32 (``true_pose``, about 1e-7 m resolution): ground truth for metrics only;
- ``t = Number * period``, ``seq = Number``; ``collision`` is not in SimTwo's packet (False).

The wheel references reach the simulator as ``float64(float32(v / r)) * r``
(``protocol.simtwo.wire_rim_speeds``); an in-process plant fed the same rounded references gives
bit-identical frames (tests/test_sim_server.py).

Every state packet is untrusted: only packets from the server's address count (others are
``foreign``); a wrong size or id (``bad_packets``), or a non-finite or implausible pose, IR
distance or encoder increment (``rejected``, ``protocol.simtwo.check_state``) is dropped and
counted, never raised.

``simtwo_compat=True`` talks to SimTwo's own (Delphi-era) binary link: its ``Number`` is always 0,
so ``seq`` and ``t`` count the state packets since the reset; ``reset()`` without a pose sends
nothing (SimTwo ignores ``flags``) and returns the next state; a teleport is ``num = 1`` (the first
robot); and the frame a ``step`` returns was computed before that step's references were applied
(SimTwo sends the state first), one period of extra latency that the navigator tolerates.
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass

import numpy as np

from ..frames import RobotFrame
from ..model.ir_sensor import IRModel, adc_to_distance, voltage
from ..protocol import simtwo
from ..protocol.peer import resolve_address
from ..robot import RobotParams, default_robot
from .errors import LinkLost

__all__ = ["UdpPlant", "UdpStats", "sums_from_distances"]


def sums_from_distances(
    dist32: np.ndarray, model: IRModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Recover ADC sums from float32-rounded distances [m] (NaN = no reading).

    Returns (sums (n,) int64, distances (n,) float64, exact (n,) bool): where a sum's eq. 1-2
    distance rounds to the same float32, that sum and its exact float64 distance (``exact``);
    elsewhere the nearest sum and the input value (sum 0 for no reading).
    """
    d = np.asarray(dist32, dtype=np.float64)
    valid = np.isfinite(d)
    guess = np.where(valid, voltage(np.where(valid, d, 1.0), model), 0.0)
    guess = np.rint(guess * model.samples * model.adc_max / model.vref).astype(np.int64)
    sums = np.where(valid, guess, 0)
    out = d.copy()
    target = d.astype(np.float32)
    found = ~valid
    for off in (0, -1, 1, -2, 2):
        cand = np.maximum(guess + off, 0)
        dc = adc_to_distance(cand, model)
        hit = valid & ~found & np.isfinite(dc) & (dc.astype(np.float32) == target)
        sums = np.where(hit, cand, sums)
        out = np.where(hit, dc, out)
        found |= hit
    return sums.astype(np.int64), out, found & valid


@dataclass
class UdpStats:
    sent: int = 0  # control packets sent
    received: int = 0  # valid state packets
    bad_packets: int = 0  # wrong size or id (ignored)
    rejected: int = 0  # non-finite or implausible content (ignored)
    foreign: int = 0  # from another address than the server's (ignored)
    stale: int = 0  # state packets drained before a request (older than the answer)
    exact_ir: int = 0  # IR readings recovered exactly from their float32
    inexact_ir: int = 0  # IR readings taken as float32


class UdpPlant:
    """A plant on SimTwo's UDP protocol (see the module docstring).

    Args:
        server: (host, port) the control packets go to (SimTwo: port 9800).
        listen_port: local port state packets arrive on (SimTwo: 9801; 0 = ephemeral, see
            ``.address``); the control packets are sent from it too.
        robot: robot parameters (wheel radius, IR model); the default robot when None.
        timeout: seconds to wait for a state packet before ``LinkLost``.
        listen_host: local address to bind.
        exact_ir: recover the simulator's quantized IR readings exactly (see above).
        simtwo_compat: SimTwo's own semantics (see above).
    """

    def __init__(
        self,
        server: tuple[str, int] = ("127.0.0.1", 9800),
        listen_port: int = 9801,
        robot: RobotParams | None = None,
        timeout: float = 1.0,
        listen_host: str = "127.0.0.1",
        exact_ir: bool = True,
        simtwo_compat: bool = False,
    ) -> None:
        self.server = resolve_address((server[0], int(server[1])))
        self.simtwo_compat = bool(simtwo_compat)
        self.robot = robot or default_robot()
        self.period = self.robot.period
        self.timeout = float(timeout)
        self.exact_ir = exact_ir
        self.model = IRModel.from_params(self.robot.sensors)
        self.stats = UdpStats()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((listen_host, listen_port))
        self.address = self.sock.getsockname()
        self.last_state: simtwo.StatePacket | None = None
        w = self.robot.wheels
        # a period at 10x the top speed: anything larger is not an encoder increment
        self.max_counts = int(10 * w.max_speed * self.period / w.metres_per_count) + 10
        self._count = 0  # state packets since the reset (compat: SimTwo sends Number = 0)

    # -- plant interface -----------------------------------------------------------------------
    def reset(self, pose: np.ndarray | None = None) -> RobotFrame:
        """Teleport to ``pose`` (x, y, theta) or restart at the world's start; the first frame."""
        self._count = -1  # the answer to the reset is frame 0
        if pose is None:
            pkt = simtwo.ControlPacket(flags=simtwo.FLAG_RESET)
            if self.simtwo_compat:  # SimTwo ignores flags: no restart, just the next state
                pkt = simtwo.ControlPacket()
        else:
            p = np.asarray(pose, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(p)):
                raise ValueError(f"pose must be finite, got {p}")
            pkt = simtwo.ControlPacket(num=1, x=p[0], y=p[1], teta=p[2])
        return self._exchange(pkt)

    def step(self, wheel_refs: np.ndarray) -> RobotFrame:
        """Send rim speed references (3,) [m/s]; the frame of the next state packet."""
        refs = np.asarray(wheel_refs, dtype=np.float64)
        if refs.shape != (3,) or not np.all(np.isfinite(refs)):
            raise ValueError(f"wheel_refs must be finite (3,) rim speeds [m/s], got {refs!r}")
        return self._exchange(
            simtwo.ControlPacket(wref=simtwo.rim_to_wref(refs, self.robot.wheels.radius))
        )

    def close(self) -> None:
        """Send zero references (best effort) and close the socket."""
        try:
            self.sock.sendto(simtwo.pack_control(simtwo.ControlPacket()), self.server)
        except OSError:
            pass
        self.sock.close()

    # -- internals -----------------------------------------------------------------------------
    def _drain(self) -> None:
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(2048)
                self.stats.stale += 1
        except (BlockingIOError, ConnectionResetError, OSError):
            pass
        finally:
            self.sock.setblocking(True)

    def _exchange(self, pkt: simtwo.ControlPacket) -> RobotFrame:
        self._drain()
        try:
            self.sock.sendto(simtwo.pack_control(pkt), self.server)
        except OSError as e:
            raise LinkLost(f"cannot send to {self.server}: {e}") from None
        self.stats.sent += 1
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkLost(f"no state packet from {self.server} within {self.timeout:.3f} s")
            self.sock.settimeout(left)
            try:
                data, addr = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            except (ConnectionResetError, OSError):  # ICMP port unreachable: no server (yet)
                time.sleep(min(0.01, max(left, 0.0)))
                continue
            state = self._check(data, addr)
            if state is None:
                continue
            self.stats.received += 1
            self.last_state = state
            return self.frame_from_state(state)

    def _check(self, data: bytes, addr: tuple[str, int]) -> simtwo.StatePacket | None:
        """The state packet in ``data`` if it is from the server and usable, else None (counted)."""
        if (addr[0], addr[1]) != self.server:
            self.stats.foreign += 1
            return None
        try:
            state = simtwo.unpack_state(data)
        except ValueError:
            self.stats.bad_packets += 1
            return None
        if simtwo.check_state(state, self.max_counts) is not None:
            self.stats.rejected += 1
            return None
        return state

    def frame_from_state(self, s: simtwo.StatePacket) -> RobotFrame:
        """The RobotFrame of a state packet (see the module docstring)."""
        n = self.robot.n_sensors
        ir32 = simtwo.ir_from_wire(s.ir, n)
        sums, ir, exact = sums_from_distances(ir32, self.model)
        self.stats.exact_ir += int(np.count_nonzero(exact))
        self.stats.inexact_ir += int(np.count_nonzero(np.isfinite(ir32) & ~exact))
        if not self.exact_ir:
            ir = ir32
        self._count += 1
        number = self._count if self.simtwo_compat else int(s.number)
        return RobotFrame(
            t=number * self.period,
            seq=number,
            encoders=np.array(s.odos[:3], dtype=np.int64),
            ir_adc=np.asarray(sums, dtype=np.int64),
            ir=np.asarray(ir, dtype=np.float64),
            collision=False,
            true_pose=np.array([s.x, s.y, s.teta], dtype=np.float64),
        )
