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

Receivers trust nothing: see :class:`VisionReceiver` and :class:`VisionLimits`.

The sender adds Gaussian noise (std ``noise_xy`` [m], ``noise_theta`` [rad]) from the
``numpy.random.Generator`` it is given, and delays each datagram by ``latency`` [s] after capture.
"""

from __future__ import annotations

import math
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
    "VisionLimits",
    "VisionPose",
    "VisionReceiver",
    "VisionSender",
    "VisionStats",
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
            raise ValueError(f"vision noise_xy, noise_theta and latency must be >= 0 [m, rad, s], "
                             f"got {noise_xy:g}, {noise_theta:g}, {latency:g}")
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


@dataclass(frozen=True)
class VisionLimits:
    """What a vision datagram must satisfy to be used (else it is rejected and counted).

    ``clock="monotonic"``: the sender's ``t`` is this host's ``time.monotonic()`` (the same
    machine); a pose captured more than ``max_future`` in the future or more than ``max_age`` ago
    is implausible. ``clock="auto"`` (a camera on another computer): the offset between the
    clocks is estimated as the smallest ``arrival - t`` seen (so capture times are known up to the
    smallest network delay), and a datagram whose ``arrival - t`` differs from it by more than
    ``max_age`` (or is below it by more than ``max_future``) is implausible; if the first datagram
    was the implausible one, ``resync`` consistent rejections in a row re-estimate the offset.
    """

    clock: str = "monotonic"
    max_age: float = 0.5  # [s] capture at most this long before arrival
    max_future: float = 0.005  # [s] capture at most this long after arrival (clock granularity)
    arena: tuple[float, float, float, float] | None = None  # (xmin, ymin, xmax, ymax) [m]
    margin: float = 0.05  # [m] a pose may lie this far outside the arena (noise)
    resync: int = 25

    def __post_init__(self) -> None:
        if self.clock not in ("monotonic", "auto"):
            raise ValueError(f"clock must be 'monotonic' or 'auto', got {self.clock!r}")


@dataclass
class VisionStats:
    received: int = 0  # poses accepted
    bad: int = 0  # wrong size or magic
    nonfinite: int = 0  # a NaN or inf field
    outside: int = 0  # pose outside the arena (plus the margin)
    implausible_time: int = 0  # captured in the future, too long ago, or a clock jump
    foreign: int = 0  # from another sender than the pinned one


class VisionReceiver:
    """Listens for vision datagrams on ``(host, port)`` (port 0 = ephemeral, see ``.port``) and
    keeps the recent poses (``history`` of them, for time alignment; ``latest`` is the newest).

    Every datagram is untrusted: bad ones (wrong size or magic, a non-finite field, a pose outside
    ``limits.arena``, an implausible capture time, see ``VisionLimits``) and those from another
    sender than the pinned one (``peer``, else the first valid sender) are counted in ``stats`` and
    ignored. ``pose_at(t)`` gives the pose at a local time, interpolated between the two poses
    around it. Capture times are kept in this host's clock (``local_t``)."""

    def __init__(self, port: int, host: str = "127.0.0.1", limits: VisionLimits | None = None,
                 peer: tuple[str, int] | None = None, history: int = 64) -> None:
        from .protocol.peer import PeerPin

        self.limits = limits or VisionLimits()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.pin = PeerPin(peer)
        self.stats = VisionStats()
        self.latest: VisionPose | None = None  # in the sender's clock, as received
        self.history: deque[tuple[float, np.ndarray]] = deque(maxlen=history)  # (local t, pose)
        self._offset: float | None = 0.0 if self.limits.clock == "monotonic" else None
        self._rejects: list[float] = []  # arrival - t of consecutive time rejections (auto)

    @property
    def received(self) -> int:
        return self.stats.received

    @property
    def bad(self) -> int:
        """Every datagram not used, whatever the reason."""
        s = self.stats
        return s.bad + s.nonfinite + s.outside + s.implausible_time + s.foreign

    def _plausible_time(self, v: VisionPose, now: float) -> bool:
        lim, d = self.limits, now - v.t
        if self._offset is None:
            self._offset = d
        if lim.clock == "auto" and self._offset - lim.max_future <= d <= self._offset + lim.max_age:
            self._offset = min(self._offset, d)
            self._rejects.clear()
            return True
        if lim.clock == "monotonic" and -lim.max_future <= d <= lim.max_age:
            return True
        if lim.clock == "auto":  # a forged first datagram must not lock the clock for good
            self._rejects = [r for r in self._rejects if abs(r - d) < lim.max_age] + [d]
            if len(self._rejects) >= lim.resync:
                self._offset = min(self._rejects)
                self._rejects.clear()
                self.history.clear()
                self.latest = None
        return False

    def _usable(self, v: VisionPose, now: float) -> bool:
        lim = self.limits
        if not all(math.isfinite(f) for f in (v.t, v.x, v.y, v.theta)):
            self.stats.nonfinite += 1
            return False
        if lim.arena is not None:
            x0, y0, x1, y1 = lim.arena
            m = lim.margin
            if not (x0 - m <= v.x <= x1 + m and y0 - m <= v.y <= y1 + m):
                self.stats.outside += 1
                return False
        if not self._plausible_time(v, now):
            self.stats.implausible_time += 1
            return False
        return True

    def poll(self) -> VisionPose | None:
        """Drain the socket; returns the newest pose received so far (or None)."""
        while True:
            try:
                data, addr = self.sock.recvfrom(256)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if not self.pin.allowed(addr):
                self.stats.foreign += 1
                continue
            try:
                v = unpack_vision(data)
            except ValueError:
                self.stats.bad += 1
                continue
            if not self._usable(v, time.monotonic()):
                continue
            self.pin.accept(addr)
            self.stats.received += 1
            local_t = v.t + self._offset
            if self.latest is None or v.t >= self.latest.t:
                self.latest = v
            if not self.history or local_t > self.history[-1][0]:
                self.history.append((local_t, v.pose))
            else:  # out of order: keep the history sorted by time
                items = sorted([*self.history, (local_t, v.pose)], key=lambda e: e[0])
                self.history.clear()
                self.history.extend(items[-self.history.maxlen:])
        return self.latest

    def local_time(self, v: VisionPose) -> float:
        """Capture time of ``v`` in this host's ``time.monotonic()`` [s]."""
        return v.t + (self._offset or 0.0)

    def age(self, now: float | None = None) -> float:
        """Seconds since the newest pose was captured (inf when none yet)."""
        if self.latest is None:
            return float("inf")
        return (time.monotonic() if now is None else now) - self.local_time(self.latest)

    def pose_at(self, t: float, max_gap: float = 0.1) -> np.ndarray | None:
        """The pose (x, y, theta) at local time ``t`` [s]: interpolated between the poses around
        ``t`` (heading along the shorter arc); outside them the nearest pose if at most
        ``max_gap`` [s] away; else None."""
        found = self.locate(t, max_gap)
        return None if found is None else found[0]

    def locate(self, t: float, max_gap: float = 0.1, fit_window: float | None = None
               ) -> tuple[np.ndarray, float] | None:
        """``pose_at(t, max_gap)`` and its noise: (pose, f), where f is the pose's noise variance
        over one measurement's (independent noise of equal variance on every pose): (1 - a)^2 +
        a^2 between two poses, 1 for the nearest one. With ``fit_window`` [s], a ``t`` after the
        newest pose (at most ``max_gap`` after it) gets the least-squares line in time through
        the poses captured within ``fit_window`` before the newest, evaluated at ``t`` (x, y,
        and the heading unwrapped around the newest pose), and f = 1/n + (t - t_mean)^2 /
        sum (t_i - t_mean)^2, the variance of a linear fit's prediction: extrapolating from the
        newest two poses instead would multiply the noise by 3-4 over a latency of 1.5-2.5 of
        their intervals."""
        h = self.history
        if not h:
            return None
        times = np.fromiter((e[0] for e in h), dtype=np.float64, count=len(h))
        i = int(np.searchsorted(times, t))
        if 0 < i < len(h):
            (t0, p0), (t1, p1) = h[i - 1], h[i]
            if t1 - t0 <= 2 * max_gap:
                a = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
                xy = p0[:2] + a * (p1[:2] - p0[:2])
                th = wrap_angle(p0[2] + a * wrap_angle(p1[2] - p0[2]))
                return np.array([xy[0], xy[1], th]), (1.0 - a) ** 2 + a**2
        if fit_window is not None and i == len(h) and t - times[-1] <= max_gap:
            use = times >= times[-1] - fit_window
            if np.ptp(times[use]) > 0:  # at least two capture times
                return _line_fit(times[use], np.array([e[1] for e in h])[use], t)
        candidates = [k for k in (i - 1, i) if 0 <= k < len(h)]
        k = min(candidates, key=lambda k: abs(times[k] - t))
        if abs(times[k] - t) <= max_gap:
            return h[k][1].copy(), 1.0
        return None

    def close(self) -> None:
        self.sock.close()


def _line_fit(times: np.ndarray, poses: np.ndarray, t: float) -> tuple[np.ndarray, float]:
    """The least-squares line through ``poses`` (n, 3) at ``times`` (n,) [s], at time ``t``, and
    its prediction's variance factor (``VisionReceiver.locate``); headings unwrapped around the
    last pose's."""
    y = poses.copy()
    y[:, 2] = y[-1, 2] + wrap_angle(y[:, 2] - y[-1, 2])
    dt = times - times.mean()
    sxx = float(dt @ dt)
    slope = dt @ (y - y.mean(axis=0)) / sxx
    p = y.mean(axis=0) + slope * (t - times.mean())
    p[2] = wrap_angle(p[2])
    return p, 1.0 / len(times) + (t - times.mean()) ** 2 / sxx
