"""The global-vision pose link: an overhead camera system sends the robot's pose over UDP at 25 Hz
(paper section II.B, Fig. 5). Emulated here by :class:`VisionSender`; read by :class:`VisionReceiver`.

Datagram, 40 bytes, little-endian (``struct`` format ``<4sIdddd``)::

    offset size type     field
    0      4    bytes    magic b"OVIS"
    4      4    uint32   seq (wraps)
    8      8    float64  t: capture time [s], sender's time.monotonic() (same host: comparable)
    16     8    float64  x [m]     world frame
    24     8    float64  y [m]
    32     8    float64  theta [rad], wrapped to (-pi, pi]

The sender adds Gaussian noise (std ``noise_xy`` [m], ``noise_theta`` [rad]) from the
``numpy.random.Generator`` it is given, and delays each datagram by ``latency`` [s] after capture.
"""

from __future__ import annotations

import socket
import struct
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from .model.kinematics import wrap_angle

__all__ = [
    "VISION_MAGIC",
    "VISION_SIZE",
    "VisionPose",
    "VisionReceiver",
    "VisionSender",
    "pack_vision",
    "unpack_vision",
]

VISION_MAGIC = b"OVIS"
_FMT = "<4sIdddd"
VISION_SIZE = struct.calcsize(_FMT)  # 40


@dataclass(frozen=True)
class VisionPose:
    """One vision measurement: capture time [s] and pose (x, y, theta) [m, m, rad], world frame."""

    seq: int
    t: float
    x: float
    y: float
    theta: float

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])


def pack_vision(v: VisionPose) -> bytes:
    return struct.pack(_FMT, VISION_MAGIC, v.seq & 0xFFFFFFFF, v.t, v.x, v.y, v.theta)


def unpack_vision(data: bytes) -> VisionPose:
    """Parse a vision datagram; ``ValueError`` on a wrong size or magic."""
    if len(data) != VISION_SIZE:
        raise ValueError(f"vision datagram must be {VISION_SIZE} bytes, got {len(data)}")
    magic, seq, t, x, y, th = struct.unpack(_FMT, data)
    if magic != VISION_MAGIC:
        raise ValueError(f"vision datagram magic must be {VISION_MAGIC!r}, got {magic!r}")
    return VisionPose(seq, t, x, y, th)


class VisionSender:
    """Sends noisy, delayed poses to ``target`` (host, port). Call :meth:`capture` at 25 Hz and
    :meth:`service` often (it sends what is due); ``latency`` 0 sends at capture."""

    def __init__(
        self,
        target: tuple[str, int],
        rng: np.random.Generator,
        noise_xy: float = 0.0,
        noise_theta: float = 0.0,
        latency: float = 0.0,
    ) -> None:
        if noise_xy < 0 or noise_theta < 0 or latency < 0:
            raise ValueError("noise and latency must be >= 0")
        self.target = target
        self.rng = rng
        self.noise_xy, self.noise_theta, self.latency = noise_xy, noise_theta, latency
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._queue: deque[tuple[float, bytes]] = deque()
        self.seq = 0
        self.sent = 0

    def capture(self, pose: np.ndarray, t: float | None = None) -> None:
        """Measure the true ``pose`` (x, y, theta) at time ``t`` [s, monotonic] and queue it."""
        t = time.monotonic() if t is None else t
        p = np.asarray(pose, dtype=np.float64).reshape(3)
        n = self.rng.normal(size=3) * (self.noise_xy, self.noise_xy, self.noise_theta)
        x, y, th = p + n
        self._queue.append((t + self.latency, pack_vision(VisionPose(self.seq, t, x, y,
                                                                     wrap_angle(th)))))
        self.seq += 1
        self.service(t)

    def next_due(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def service(self, now: float | None = None) -> int:
        """Send every datagram whose time has come; returns how many were sent."""
        now = time.monotonic() if now is None else now
        n = 0
        while self._queue and self._queue[0][0] <= now:
            _, data = self._queue.popleft()
            try:
                self.sock.sendto(data, self.target)
            except OSError:
                pass  # nobody listening yet: vision is fire-and-forget
            n += 1
        self.sent += n
        return n

    def close(self) -> None:
        self.sock.close()


class VisionReceiver:
    """Listens for vision datagrams on ``(host, port)`` (port 0 = ephemeral, see ``.port``) and
    keeps the newest. Bad datagrams are counted (``bad``) and ignored."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.latest: VisionPose | None = None
        self.received = 0
        self.bad = 0

    def poll(self) -> VisionPose | None:
        """Drain the socket; returns the newest pose received so far (or None)."""
        while True:
            try:
                data = self.sock.recv(256)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            try:
                v = unpack_vision(data)
            except ValueError:
                self.bad += 1
                continue
            self.received += 1
            if self.latest is None or v.t >= self.latest.t:
                self.latest = v
        return self.latest

    def age(self, now: float | None = None) -> float:
        """Seconds since the newest pose was captured (inf when none yet)."""
        if self.latest is None:
            return float("inf")
        return (time.monotonic() if now is None else now) - self.latest.t

    def close(self) -> None:
        self.sock.close()
