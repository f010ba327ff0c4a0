"""Serial frames: CRC-16/CCITT-FALSE, COBS framing, the resynchronizing stream decoder."""

import re
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from omni_env.protocol import serial_link as sl

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"

telemetry = st.builds(
    sl.TelemetryFrame,
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFFFFFF),
    st.tuples(*[st.integers(-32768, 32767)] * 3),
    st.tuples(*[st.integers(0, 0xFFFF)] * 6),
    st.integers(0, 255),
)
command = st.builds(
    sl.CommandFrame,
    st.integers(0, 0xFFFF),
    st.tuples(*[st.integers(-32768, 32767)] * 3),
    st.integers(0, 255),
)
frames_st = st.lists(st.one_of(telemetry, command), min_size=1, max_size=12)


def is_subsequence(small, big) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


def split(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    return [data[a:b] for a, b in zip([0] + points, points + [len(data)])]


def test_crc_is_ccitt_false():
    assert sl.crc16(b"123456789") == 0x29B1  # the catalogued check value


def test_frame_layout_by_hand():
    f = sl.CommandFrame(seq=0x0102, refs_mm_s=(500, -500, 0), flags=sl.CMD_ENABLE)
    wire = sl.encode_frame(f)
    assert wire[-1] == 0 and 0 not in wire[:-1]
    raw = cobs.decode(wire[:-1])
    body = bytes([0x43, 0x02, 0x01, 0xF4, 0x01, 0x0C, 0xFE, 0x00, 0x00, 0x01])
    assert raw[:-2] == body
    assert raw[-2:] == sl.crc16(body).to_bytes(2, "big")
    assert sl.decode_frame(wire) == f


@settings(max_examples=100, deadline=None)
@given(st.one_of(telemetry, command))
def test_round_trip(frame):
    assert sl.decode_frame(sl.encode_frame(frame)) == frame


@settings(max_examples=150, deadline=None)
@given(frames_st, st.lists(st.binary(max_size=80), min_size=12, max_size=12),
       st.lists(st.integers(0, 10_000), max_size=10))
def test_garbage_between_frames_loses_no_frame(frames, garbage, cuts):
    """Garbage ended by a delimiter, then valid frames: every frame comes out, in order, however
    the byte stream is cut into reads."""
    stream = b"".join(g + b"\x00" + sl.encode_frame(f) for f, g in zip(frames, garbage))
    dec = sl.StreamDecoder()
    out = [fr for chunk in split(stream, cuts) for fr in dec.feed(chunk)]
    assert is_subsequence(frames, out)
    assert dec.stats.frames == len(out) >= len(frames)
    assert len(dec._buf) <= dec.max_encoded


@settings(max_examples=100, deadline=None)
@given(frames_st, st.data())
def test_crc_errors_are_counted_and_dropped(frames, data):
    bad = data.draw(st.sets(st.integers(0, len(frames) - 1)))
    stream = b""
    for i, f in enumerate(frames):
        body = bytes([f.TYPE]) + f.payload()
        crc = sl.crc16(body) ^ (0x0001 if i in bad else 0)  # corrupt the CRC of the chosen ones
        stream += cobs.encode(body + crc.to_bytes(2, "big")) + b"\x00"
    dec = sl.StreamDecoder()
    out = dec.feed(stream)
    assert out == [f for i, f in enumerate(frames) if i not in bad]
    assert dec.stats.crc_errors == len(bad)


@settings(max_examples=100, deadline=None)
@given(telemetry, st.binary(min_size=1, max_size=50).filter(lambda b: 0 not in b), telemetry,
       telemetry)
def test_unterminated_garbage_costs_at_most_one_frame(a, garbage, b, c):
    stream = sl.encode_frame(a) + garbage + sl.encode_frame(b) + sl.encode_frame(c)
    dec = sl.StreamDecoder()
    out = dec.feed(stream)
    assert out[0] == a and out[-1] == c and len(out) in (2, 3)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400), st.lists(st.integers(0, 1000), max_size=8))
def test_never_raises_on_arbitrary_bytes(data, cuts):
    dec = sl.StreamDecoder()
    for chunk in split(data, cuts):
        dec.feed(chunk)
    assert dec.stats.bytes == len(data)
    assert len(dec._buf) <= dec.max_encoded


def test_oversize_and_partial_frames():
    f = sl.TelemetryFrame(9, 360, (1, 2, 3), (4, 5, 6, 7, 8, 9), 2)
    wire = sl.encode_frame(f)
    dec = sl.StreamDecoder()
    assert dec.feed(b"\x01" * 1000) == []  # no delimiter yet: discarded as it comes
    assert len(dec._buf) == 0 and dec.stats.oversize == 1
    assert dec.feed(b"\x00" + wire[:10] + b"\x00" + wire) == [f]
    assert dec.stats.partial == 1 and dec.stats.frames == 1


def test_sequence_gaps_and_wrap():
    dec = sl.StreamDecoder()
    seqs = [65534, 65535, 0, 1, 4, 5]
    frames = [sl.CommandFrame(q, (0, 0, 0)) for q in seqs]
    assert dec.feed(b"".join(map(sl.encode_frame, frames))) == frames
    assert dec.stats.seq_gaps == 1 and dec.stats.lost == 2


def test_decode_frame_errors():
    with pytest.raises(ValueError, match="COBS"):
        sl.decode_frame(b"\x05\x01\x02")
    with pytest.raises(ValueError, match="crc"):
        body = bytes([sl.COMMAND]) + sl.CommandFrame(1, (0, 0, 0)).payload()
        sl.decode_frame(cobs.encode(body + b"\x00\x00"))
    with pytest.raises(ValueError, match="unknown_type"):
        sl.decode_frame(cobs.encode(b"\x99\x00\x00"))


def test_command_from_rim_speeds():
    c = sl.CommandFrame.from_rim(70000, [0.2504, -1.0, 40.0])
    assert c.seq == 70000 & 0xFFFF and c.refs_mm_s == (250, -1000, 32767)
    np.testing.assert_allclose(c.refs, [0.25, -1.0, 32.767])
    with pytest.raises(ValueError, match="finite"):
        sl.CommandFrame.from_rim(0, [np.nan, 0, 0])
    with pytest.raises(ValueError, match="outside"):
        sl.TelemetryFrame(0, 0, (40000, 0, 0), (0,) * 6)


def _doc_block(name: str) -> str:
    text = DOC.read_text()
    m = re.search(rf"<!-- {name} -->\n```text\n(.*?)```", text, re.DOTALL)
    assert m, f"block {name} missing from docs/protocol.md"
    return m.group(1)


@pytest.mark.parametrize("name", ["worked-telemetry", "worked-command"])
def test_worked_frames_in_the_doc(name):
    block = _doc_block(name)
    fields = dict(re.findall(r"^(\w+)\s*=\s*(.+)$", block, re.MULTILINE))
    wire = bytes.fromhex(re.search(r"^wire:\s*(.+)$", block, re.MULTILINE).group(1))
    ints = lambda s: tuple(int(v) for v in re.findall(r"-?\d+", s))
    if name == "worked-telemetry":
        frame = sl.TelemetryFrame(int(fields["seq"]), int(fields["t_ms"]),
                                  ints(fields["encoders"]), ints(fields["adc"]),
                                  int(fields["status"], 0))
    else:
        frame = sl.CommandFrame(int(fields["seq"]), ints(fields["refs_mm_s"]),
                                int(fields["flags"], 0))
    assert sl.encode_frame(frame) == wire
    assert sl.decode_frame(wire) == frame
    crc = int(re.search(r"^crc:\s*(0x[0-9a-f]+)", block, re.MULTILINE).group(1), 16)
    assert sl.crc16(bytes([frame.TYPE]) + frame.payload()) == crc
