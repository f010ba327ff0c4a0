"""SimTwo's remote UDP packets (the paper's Fig. 2 link), little-endian, packed with ``struct``.

State (simulator -> remote application, to the client's port 9801), 96 bytes::

    offset size type        field
    0      4    int32       id = 0x5db0
    4      4    int32       Number (frame counter)
    8      24   float32[6]  x, y, teta [m, m, rad] (world), vt, vn [m/s], w [rad/s] (robot frame)
    32     16   int32[4]    Odos: encoder increments of the period [counts]; wheel 4 unused = 0
    48     32   float32[8]  IRSensors: distances [m], 0 = no reading; sensors 7, 8 unused = 0
    80     16   float32[4]  ball x, y, vx, vy (unused here = 0)

Control (remote application -> simulator, to the server's port 9800), 52 bytes::

    offset size type        field
    0      16   float32[4]  U: motor voltages [V] (unused here = 0)
    16     16   float32[4]  Wref: wheel speed references [rad/s]; wheel 4 unused = 0
    32     1    uint8       num: != 0 -> teleport the robot to (x, y, teta) (and restart the run)
    33     1    uint8       kick1 (unused)
    34     1    uint8       kick2 (unused)
    35     1    uint8       flags: bit 0 = reset to the world's start pose (when num == 0)
    36     16   float32[4]  x, y, z, teta: teleport pose [m, m, m, rad]

Wheel references travel as float32 angular speeds: ``Wref = v / r`` with ``v`` the rim speed [m/s]
and ``r`` the wheel radius [m]; :func:`wire_rim_speeds` gives exactly what the receiver recovers.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CONTROL_SIZE",
    "ESTOP_CLEAR",
    "ESTOP_ENGAGE",
    "ESTOP_SIZE",
    "FLAG_RESET",
    "STATE_ID",
    "STATE_SIZE",
    "ControlPacket",
    "StatePacket",
    "check_control",
    "check_state",
    "ir_from_wire",
    "ir_to_wire",
    "pack_control",
    "pack_estop",
    "pack_state",
    "rim_to_wref",
    "unpack_control",
    "unpack_estop",
    "unpack_state",
    "wire_rim_speeds",
    "wref_to_rim",
]

STATE_ID = 0x5DB0
STATE_FORMAT = "<ii6f4i8f4f"
CONTROL_FORMAT = "<4f4f4B4f"
STATE_SIZE = struct.calcsize(STATE_FORMAT)  # 96
CONTROL_SIZE = struct.calcsize(CONTROL_FORMAT)  # 52
FLAG_RESET = 0x01  # control flags bit 0: reset to the start pose
assert STATE_SIZE == 96 and CONTROL_SIZE == 52

# The gate's e-stop datagram (ours, not SimTwo's): 8 bytes ``<4sB3x``, magic b"OSTP", command
ESTOP_MAGIC = b"OSTP"
ESTOP_FORMAT = "<4sB3x"
ESTOP_SIZE = struct.calcsize(ESTOP_FORMAT)  # 8
ESTOP_ENGAGE = 1  # stop the wheels and latch
ESTOP_CLEAR = 0  # release the latch (only from the sender that engaged it, or the terminal)

# Plausibility bounds of received packets (beyond them a packet is dropped and counted)
MAX_POSE = 1e4  # [m] |x|, |y| of a state or teleport pose
MAX_IR = 100.0  # [m] an IR distance (0 = no reading)


def _tuple(values, n: int, name: str, kind=float) -> tuple:
    vals = tuple(kind(v) for v in np.asarray(values).reshape(-1))
    if len(vals) > n:
        raise ValueError(f"{name}: at most {n} values, got {len(vals)}")
    return vals + (kind(0),) * (n - len(vals))


@dataclass(frozen=True)
class StatePacket:
    """SimTwo's 96-byte state datagram. Shorter sequences are zero-padded (3 wheels, 6 sensors)."""

    number: int = 0
    x: float = 0.0  # [m] world
    y: float = 0.0  # [m] world
    teta: float = 0.0  # [rad] world
    vt: float = 0.0  # [m/s] robot-frame forward speed
    vn: float = 0.0  # [m/s] robot-frame left speed
    w: float = 0.0  # [rad/s]
    odos: tuple[int, ...] = (0, 0, 0, 0)  # encoder increments [counts]
    ir: tuple[float, ...] = (0.0,) * 8  # distances [m], 0 = no reading
    ball: tuple[float, ...] = (0.0,) * 4  # ball x, y, vx, vy

    def __post_init__(self) -> None:
        object.__setattr__(self, "odos", _tuple(self.odos, 4, "odos", int))
        object.__setattr__(self, "ir", _tuple(self.ir, 8, "ir"))
        object.__setattr__(self, "ball", _tuple(self.ball, 4, "ball"))


@dataclass(frozen=True)
class ControlPacket:
    """SimTwo's 52-byte control datagram. ``num != 0`` asks for a teleport to (x, y, teta)."""

    u: tuple[float, ...] = (0.0,) * 4  # motor voltages [V]
    wref: tuple[float, ...] = (0.0,) * 4  # wheel speed references [rad/s]
    num: int = 0
    kick1: int = 0
    kick2: int = 0
    flags: int = 0
    x: float = 0.0  # [m] teleport pose
    y: float = 0.0
    z: float = 0.0
    teta: float = 0.0  # [rad]

    def __post_init__(self) -> None:
        object.__setattr__(self, "u", _tuple(self.u, 4, "u"))
        object.__setattr__(self, "wref", _tuple(self.wref, 4, "wref"))
        for name in ("num", "kick1", "kick2", "flags"):
            v = int(getattr(self, name))
            if not 0 <= v <= 255:
                raise ValueError(f"{name} must be a uint8 (0..255), got {v}")

    @property
    def teleport(self) -> bool:
        return self.num != 0

    @property
    def reset(self) -> bool:
        return self.num != 0 or bool(self.flags & FLAG_RESET)


def pack_state(p: StatePacket) -> bytes:
    """The 96 bytes of a state packet."""
    return struct.pack(
        STATE_FORMAT, STATE_ID, p.number, p.x, p.y, p.teta, p.vt, p.vn, p.w,
        *p.odos, *p.ir, *p.ball,
    )


def unpack_state(data: bytes) -> StatePacket:
    """Parse a state packet; ``ValueError`` on a wrong size or id."""
    if len(data) != STATE_SIZE:
        raise ValueError(f"SimTwo state packet must be {STATE_SIZE} bytes, got {len(data)}")
    v = struct.unpack(STATE_FORMAT, data)
    if v[0] != STATE_ID:
        raise ValueError(f"SimTwo state packet id must be 0x{STATE_ID:04x}, got 0x{v[0] & 0xFFFFFFFF:x}")
    return StatePacket(v[1], *v[2:8], odos=v[8:12], ir=v[12:20], ball=v[20:24])


def pack_control(p: ControlPacket) -> bytes:
    """The 52 bytes of a control packet."""
    return struct.pack(
        CONTROL_FORMAT, *p.u, *p.wref, p.num, p.kick1, p.kick2, p.flags, p.x, p.y, p.z, p.teta
    )


def unpack_control(data: bytes) -> ControlPacket:
    """Parse a control packet; ``ValueError`` on a wrong size."""
    if len(data) != CONTROL_SIZE:
        raise ValueError(f"SimTwo control packet must be {CONTROL_SIZE} bytes, got {len(data)}")
    v = struct.unpack(CONTROL_FORMAT, data)
    return ControlPacket(v[0:4], v[4:8], *v[8:12], *v[12:16])


def ir_to_wire(ir: np.ndarray) -> tuple[float, ...]:
    """Distances [m] (NaN = invalid) to SimTwo's convention (0 = no reading)."""
    d = np.asarray(ir, dtype=np.float64)
    return tuple(float(v) if math.isfinite(v) and v > 0 else 0.0 for v in d)


def ir_from_wire(ir: tuple[float, ...], n: int = 6) -> np.ndarray:
    """SimTwo distances (0 = no reading) to (n,) float64 [m] with NaN for no reading."""
    d = np.asarray(ir[:n], dtype=np.float64)
    return np.where(d > 0, d, np.nan)


def rim_to_wref(rim: np.ndarray, radius: float) -> tuple[float, ...]:
    """Rim speeds [m/s] to wheel angular speeds [rad/s] (as float32 values on the wire)."""
    w = np.asarray(rim, dtype=np.float64) / radius
    return tuple(float(v) for v in w.astype(np.float32))


def wref_to_rim(wref: tuple[float, ...], radius: float, n: int = 3) -> np.ndarray:
    """Wheel angular speeds [rad/s] from the wire to rim speeds [m/s], (n,) float64."""
    return np.asarray(wref[:n], dtype=np.float64) * radius


def wire_rim_speeds(rim: np.ndarray, radius: float) -> np.ndarray:
    """The rim speeds [m/s] a receiver recovers after ``rim`` crossed the wire as float32 rad/s."""
    return wref_to_rim(rim_to_wref(rim, radius), radius, len(np.atleast_1d(rim)))


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def check_control(p: ControlPacket) -> str | None:
    """Why a received control packet must be dropped (None when it is usable): a non-finite
    voltage, wheel reference or (for a teleport) pose, or a teleport pose beyond ``MAX_POSE``.
    Wheel references beyond the robot's limits are not an error here: receivers clip them."""
    if not _finite(p.u) or not _finite(p.wref):
        return "non-finite wheel reference or voltage"
    if p.teleport:
        if not _finite((p.x, p.y, p.teta)):
            return "non-finite teleport pose"
        if max(abs(p.x), abs(p.y)) > MAX_POSE:
            return f"teleport pose ({p.x:g}, {p.y:g}) beyond {MAX_POSE:g} m"
    return None


def check_state(p: StatePacket, max_counts: int | None = None) -> str | None:
    """Why a received state packet must be dropped (None when usable): a non-finite pose,
    velocity or IR distance, a pose beyond ``MAX_POSE``, an IR distance that is negative or beyond
    ``MAX_IR``, or an encoder increment beyond ``max_counts`` (when given)."""
    if not _finite((p.x, p.y, p.teta, p.vt, p.vn, p.w)) or not _finite(p.ir):
        return "non-finite pose, velocity or IR distance"
    if max(abs(p.x), abs(p.y)) > MAX_POSE:
        return f"pose ({p.x:g}, {p.y:g}) beyond {MAX_POSE:g} m"
    if any(not 0.0 <= d <= MAX_IR for d in p.ir):
        return f"IR distance outside [0, {MAX_IR:g}] m"
    if max_counts is not None and max(abs(c) for c in p.odos) > max_counts:
        return f"encoder increment beyond {max_counts} counts per period"
    return None


def pack_estop(engage: bool = True) -> bytes:
    """The gate's 8-byte e-stop datagram: engage (latch the stop) or clear."""
    return struct.pack(ESTOP_FORMAT, ESTOP_MAGIC, ESTOP_ENGAGE if engage else ESTOP_CLEAR)


def unpack_estop(data: bytes) -> bool | None:
    """True (engage) or False (clear) for an e-stop datagram; None for anything else."""
    if len(data) != ESTOP_SIZE:
        return None
    magic, cmd = struct.unpack(ESTOP_FORMAT, data)
    if magic != ESTOP_MAGIC or cmd not in (ESTOP_ENGAGE, ESTOP_CLEAR):
        return None
    return cmd == ESTOP_ENGAGE
