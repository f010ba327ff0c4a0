"""The robot <-> gate serial protocol (RS232 in the paper, 115200 baud, one exchange per 40 ms).

Every frame on the wire is::

    COBS( type:uint8 | payload | crc:uint16 big-endian ) | 0x00

- ``crc`` is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor:
  ``binascii.crc_hqx(type + payload, 0xFFFF)``), over the type byte and the payload, sent
  most significant byte first (big-endian), as the CRC is conventionally written.
- Payload fields are little-endian (the robot's AVR is little-endian).
- COBS (consistent overhead byte stuffing, the ``cobs`` package) removes every 0x00 from the frame,
  so 0x00 only ever marks the end of a frame: a receiver that joins mid-stream or loses bytes
  resynchronizes at the next 0x00.

Telemetry, robot -> gate, type 0x54 ('T'), payload 25 bytes ``<HI3h6HB``:
``seq`` uint16, ``t_ms`` uint32 (robot clock [ms]), ``encoders`` 3 x int16 (increments over the
period [counts]), ``adc`` 6 x uint16 (eq. 1 sums of 10 8-bit samples), ``status`` uint8
(bit 0 watchdog tripped, bit 1 motors enabled).

Command, gate -> robot, type 0x43 ('C'), payload 9 bytes ``<H3hB``: ``seq`` uint16, ``refs``
3 x int16 wheel rim speed references [mm/s], ``flags`` uint8 (bit 0 enable, bit 1 stop).

See ``docs/protocol.md`` for the byte tables and a worked frame.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field, fields

import numpy as np
from cobs import cobs

__all__ = [
    "ADC_CHANNELS",
    "CMD_ENABLE",
    "CMD_STOP",
    "COMMAND",
    "STATUS_MOTORS_ENABLED",
    "STATUS_WATCHDOG",
    "TELEMETRY",
    "WATCHDOG_STOP_SPEED",
    "WATCHDOG_STOP_TIME",
    "WATCHDOG_TIMEOUT",
    "CommandFrame",
    "DecoderStats",
    "StreamDecoder",
    "TelemetryFrame",
    "crc16",
    "decode_frame",
    "encode_frame",
]

TELEMETRY = 0x54  # 'T'
COMMAND = 0x43  # 'C'
# ADC channels of a telemetry frame: the ATmega8's six (PDIP package). Sensor i of the robot file
# is channel i; a robot with fewer sensors leaves the rest unused (they read 0), one with more
# cannot be served by this frame.
ADC_CHANNELS = 6

# The robot's watchdog (docs/protocol.md section 2): no valid command for this long [s] trips
# it; the wheels brake at once and the rim speeds are below WATCHDOG_STOP_SPEED [m/s] within
# WATCHDOG_STOP_TIME [s] of the last valid command, from any speed up to the 1 m/s limit.
WATCHDOG_TIMEOUT = 0.06
WATCHDOG_STOP_SPEED = 0.02
WATCHDOG_STOP_TIME = 0.1
STATUS_WATCHDOG = 0x01  # telemetry status bit 0: watchdog tripped (WATCHDOG_TIMEOUT, until a command)
STATUS_MOTORS_ENABLED = 0x02  # telemetry status bit 1: motors enabled
CMD_ENABLE = 0x01  # command flags bit 0: enable the motors
CMD_STOP = 0x02  # command flags bit 1: stop (wheels to zero, references ignored)

_TELEMETRY_FMT = "<HI3h6HB"
_COMMAND_FMT = "<H3hB"
_PAYLOAD_SIZE = {TELEMETRY: struct.calcsize(_TELEMETRY_FMT), COMMAND: struct.calcsize(_COMMAND_FMT)}
MAX_RAW = 1 + max(_PAYLOAD_SIZE.values()) + 2  # type + payload + crc [bytes]
MAX_ENCODED = MAX_RAW + MAX_RAW // 254 + 1  # COBS worst case, without the delimiter [bytes]


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (check value 0x29B1 for b"123456789")."""
    return binascii.crc_hqx(data, 0xFFFF)


def _int_tuple(values, n: int, name: str, lo: int, hi: int) -> tuple[int, ...]:
    vals = tuple(int(v) for v in np.asarray(values).reshape(-1))
    if len(vals) != n:
        raise ValueError(f"{name}: expected {n} values, got {len(vals)}")
    for v in vals:
        if not lo <= v <= hi:
            raise ValueError(f"{name}: {v} outside [{lo}, {hi}]")
    return vals


@dataclass(frozen=True)
class TelemetryFrame:
    """Robot -> gate, every 40 ms."""

    seq: int  # uint16, wraps
    t_ms: int  # uint32 robot timestamp [ms]
    encoders: tuple[int, int, int]  # increments over the period [counts], int16
    adc: tuple[int, int, int, int, int, int]  # ADC sums (eq. 1), uint16
    status: int = 0  # STATUS_* bits

    TYPE = TELEMETRY

    def __post_init__(self) -> None:
        _int_tuple([self.seq], 1, "seq", 0, 0xFFFF)
        _int_tuple([self.t_ms], 1, "t_ms", 0, 0xFFFFFFFF)
        _int_tuple([self.status], 1, "status", 0, 0xFF)
        object.__setattr__(self, "encoders", _int_tuple(self.encoders, 3, "encoders", -32768, 32767))
        object.__setattr__(self, "adc", _int_tuple(self.adc, 6, "adc", 0, 0xFFFF))

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self.status & STATUS_WATCHDOG)

    @property
    def motors_enabled(self) -> bool:
        return bool(self.status & STATUS_MOTORS_ENABLED)

    def payload(self) -> bytes:
        return struct.pack(_TELEMETRY_FMT, self.seq, self.t_ms, *self.encoders, *self.adc, self.status)

    @classmethod
    def from_payload(cls, b: bytes) -> TelemetryFrame:
        v = struct.unpack(_TELEMETRY_FMT, b)
        return cls(v[0], v[1], v[2:5], v[5:11], v[11])


@dataclass(frozen=True)
class CommandFrame:
    """Gate -> robot: wheel rim speed references [mm/s] and flags."""

    seq: int  # uint16, wraps
    refs_mm_s: tuple[int, int, int]  # rim speed references [mm/s], int16
    flags: int = CMD_ENABLE  # CMD_* bits

    TYPE = COMMAND

    def __post_init__(self) -> None:
        _int_tuple([self.seq], 1, "seq", 0, 0xFFFF)
        _int_tuple([self.flags], 1, "flags", 0, 0xFF)
        object.__setattr__(
            self, "refs_mm_s", _int_tuple(self.refs_mm_s, 3, "refs_mm_s", -32768, 32767)
        )

    @classmethod
    def from_rim(cls, seq: int, refs: np.ndarray, flags: int = CMD_ENABLE) -> CommandFrame:
        """From rim speeds [m/s]: rounded to mm/s and saturated to int16; NaN raises."""
        r = np.asarray(refs, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(r)):
            raise ValueError(f"wheel references must be finite, got {r}")
        mm = np.clip(np.rint(r * 1000.0), -32768, 32767).astype(int)
        return cls(seq & 0xFFFF, tuple(mm), flags)

    @property
    def refs(self) -> np.ndarray:
        """(3,) rim speed references [m/s]."""
        return np.asarray(self.refs_mm_s, dtype=np.float64) / 1000.0

    @property
    def enable(self) -> bool:
        return bool(self.flags & CMD_ENABLE)

    @property
    def stop(self) -> bool:
        return bool(self.flags & CMD_STOP)

    def payload(self) -> bytes:
        return struct.pack(_COMMAND_FMT, self.seq, *self.refs_mm_s, self.flags)

    @classmethod
    def from_payload(cls, b: bytes) -> CommandFrame:
        v = struct.unpack(_COMMAND_FMT, b)
        return cls(v[0], v[1:4], v[4])


Frame = TelemetryFrame | CommandFrame
_CLASSES = {TELEMETRY: TelemetryFrame, COMMAND: CommandFrame}


def encode_frame(frame: Frame) -> bytes:
    """The bytes on the wire: COBS(type | payload | CRC big-endian) followed by 0x00."""
    body = bytes([frame.TYPE]) + frame.payload()
    return cobs.encode(body + crc16(body).to_bytes(2, "big")) + b"\x00"


def _parse_raw(raw: bytes) -> tuple[str, Frame | None]:
    """Classify an un-stuffed frame: ("ok", frame) or (error kind, None)."""
    if len(raw) < 3:
        return "partial", None
    kind = raw[0]
    if kind not in _PAYLOAD_SIZE:
        return "unknown_type", None
    if len(raw) != 1 + _PAYLOAD_SIZE[kind] + 2:
        return "partial", None
    if crc16(raw[:-2]) != int.from_bytes(raw[-2:], "big"):
        return "crc", None
    return "ok", _CLASSES[kind].from_payload(raw[1:-2])


def decode_frame(data: bytes) -> Frame:
    """Decode one encoded frame (trailing 0x00 optional); ``ValueError`` says what is wrong."""
    data = bytes(data)
    if data.endswith(b"\x00"):
        data = data[:-1]
    if b"\x00" in data:
        raise ValueError("a frame must not contain 0x00 before its delimiter")
    try:
        raw = cobs.decode(data)
    except cobs.DecodeError as e:
        raise ValueError(f"bad COBS encoding: {e}") from None
    status, frame = _parse_raw(raw)
    if frame is None:
        raise ValueError(f"bad frame ({status}): {raw.hex(' ')}")
    return frame


@dataclass
class DecoderStats:
    """Counters of a ``StreamDecoder`` (all cumulative)."""

    bytes: int = 0  # bytes fed
    frames: int = 0  # valid frames delivered
    crc_errors: int = 0  # right length and type, wrong CRC
    partial: int = 0  # bad COBS or wrong length: truncated, merged with garbage, or garbage
    unknown_type: int = 0  # valid COBS, unknown type byte
    oversize: int = 0  # more than MAX_ENCODED bytes without a delimiter (discarded)
    seq_gaps: int = 0  # times the sequence number jumped
    lost: int = 0  # frames missing according to the sequence numbers

    @property
    def errors(self) -> int:
        return self.crc_errors + self.partial + self.unknown_type + self.oversize

    @property
    def crc_error_rate(self) -> float:
        """Share of candidate frames (valid + CRC errors) that failed the CRC."""
        n = self.frames + self.crc_errors
        return self.crc_errors / n if n else 0.0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class StreamDecoder:
    """Incremental decoder of a byte stream: ``feed(bytes) -> [frames]``; never raises on bad bytes.

    Bytes are collected up to a 0x00 delimiter; each chunk is un-stuffed, length- and CRC-checked.
    A bad chunk is counted and dropped, and decoding resumes after the next delimiter. Chunks longer
    than ``max_encoded`` are discarded as they arrive (``oversize``), so garbage never grows the
    buffer. Sequence numbers are tracked per frame type (``seq_gaps``, ``lost``).
    """

    max_encoded: int = MAX_ENCODED
    stats: DecoderStats = field(default_factory=DecoderStats)

    def __post_init__(self) -> None:
        self._buf = bytearray()
        self._discarding = False
        self._last_seq: dict[int, int] = {}

    def feed(self, data: bytes) -> list[Frame]:
        """Feed received bytes; returns the frames completed by them, in order."""
        data = bytes(data)
        self.stats.bytes += len(data)
        out: list[Frame] = []
        start = 0
        while True:
            i = data.find(b"\x00", start)
            end = len(data) if i < 0 else i
            if not self._discarding:
                self._buf += data[start:end]
                if len(self._buf) > self.max_encoded:
                    self.stats.oversize += 1
                    self._discarding = True
                    self._buf.clear()
            if i < 0:
                return out
            if not self._discarding and self._buf:
                frame = self._chunk(bytes(self._buf))
                if frame is not None:
                    out.append(frame)
            self._buf.clear()
            self._discarding = False
            start = i + 1

    def _chunk(self, chunk: bytes) -> Frame | None:
        try:
            raw = cobs.decode(chunk)
        except cobs.DecodeError:
            self.stats.partial += 1
            return None
        status, frame = _parse_raw(raw)
        if frame is None:
            if status == "crc":
                self.stats.crc_errors += 1
            elif status == "unknown_type":
                self.stats.unknown_type += 1
            else:
                self.stats.partial += 1
            return None
        self.stats.frames += 1
        last = self._last_seq.get(frame.TYPE)
        if last is not None:
            gap = (frame.seq - last - 1) & 0xFFFF
            if gap:
                self.stats.seq_gaps += 1
                if gap < 0x8000:  # a jump backwards (robot restart) is a gap but loses nothing
                    self.stats.lost += gap
        self._last_seq[frame.TYPE] = frame.seq
        return frame


def describe_frame(frame: Frame) -> str:
    """A worked example of ``frame`` on the wire, as printed in ``docs/protocol.md``."""
    body = bytes([frame.TYPE]) + frame.payload()
    crc = crc16(body)
    lines = [f"type = 0x{frame.TYPE:02x}"]
    if isinstance(frame, TelemetryFrame):
        lines += [f"seq = {frame.seq}", f"t_ms = {frame.t_ms}", f"encoders = {frame.encoders}",
                  f"adc = {frame.adc}", f"status = 0x{frame.status:02x}"]
    else:
        lines += [f"seq = {frame.seq}", f"refs_mm_s = {frame.refs_mm_s}",
                  f"flags = 0x{frame.flags:02x}"]
    lines += [
        f"body: {body.hex(' ')}",
        f"crc:  0x{crc:04x} (sent as {crc.to_bytes(2, 'big').hex(' ')})",
        f"wire: {encode_frame(frame).hex(' ')}",
    ]
    return "\n".join(lines) + "\n"
