"""Wire protocols of the sim-to-real links (DESIGN section 9, ``docs/protocol.md``).

- ``simtwo``: SimTwo's remote UDP packets (96-byte state, 52-byte control), little-endian.
- ``serial_link``: the robot <-> gate serial frames (COBS, CRC-16/CCITT-FALSE, 0x00 delimiter).

Pure byte packing and parsing; no sockets, no serial ports.
"""

from .serial_link import (
    CommandFrame,
    DecoderStats,
    StreamDecoder,
    TelemetryFrame,
    decode_frame,
    encode_frame,
)
from .simtwo import (
    ControlPacket,
    StatePacket,
    pack_control,
    pack_state,
    unpack_control,
    unpack_state,
)

__all__ = [
    "CommandFrame",
    "ControlPacket",
    "DecoderStats",
    "StatePacket",
    "StreamDecoder",
    "TelemetryFrame",
    "decode_frame",
    "encode_frame",
    "pack_control",
    "pack_state",
    "unpack_control",
    "unpack_state",
]
