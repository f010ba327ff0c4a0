"""SimTwo's UDP packets: sizes, byte offsets written out by hand, round trips, bad input."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omni_env.protocol import simtwo as s


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def test_sizes_match_the_layout():
    assert s.STATE_SIZE == 4 + 4 + 6 * 4 + 4 * 4 + 8 * 4 + 4 * 4 == 96
    assert s.CONTROL_SIZE == 4 * 4 + 4 * 4 + 4 + 4 * 4 == 52


def test_state_bytes_at_their_offsets():
    p = s.StatePacket(7, 1.5, -2.25, 0.5, 0.125, -0.25, 3.0, odos=(10, -20, 30), ir=(0.5, 0, 0.75))
    b = s.pack_state(p)
    assert b[0:4] == bytes([0xB0, 0x5D, 0, 0])  # id 0x5db0 little-endian
    assert int.from_bytes(b[4:8], "little", signed=True) == 7
    assert struct.unpack_from("<f", b, 8)[0] == 1.5  # x
    assert struct.unpack_from("<f", b, 12)[0] == -2.25  # y
    assert struct.unpack_from("<f", b, 16)[0] == 0.5  # teta
    assert struct.unpack_from("<f", b, 28)[0] == 3.0  # w
    assert int.from_bytes(b[36:40], "little", signed=True) == -20  # Odos[1]
    assert int.from_bytes(b[44:48], "little", signed=True) == 0  # Odos[3] unused
    assert struct.unpack_from("<f", b, 48)[0] == 0.5  # IRSensors[0]
    assert struct.unpack_from("<f", b, 56)[0] == 0.75  # IRSensors[2]
    assert b[60:96] == bytes(36)  # IR 3..7 and the ball: zero


def test_control_bytes_at_their_offsets():
    p = s.ControlPacket(wref=(10.0, -5.0, 2.5), num=1, flags=s.FLAG_RESET, x=0.3, y=0.4, teta=1.0)
    b = s.pack_control(p)
    assert b[0:16] == bytes(16)  # U unused
    assert struct.unpack_from("<3f", b, 16) == (10.0, -5.0, 2.5)
    assert b[32:36] == bytes([1, 0, 0, 1])
    assert struct.unpack_from("<f", b, 36)[0] == f32(0.3)
    assert struct.unpack_from("<f", b, 48)[0] == 1.0  # teta
    assert s.unpack_control(b).teleport and s.unpack_control(b).reset


floats = st.floats(-1e6, 1e6, allow_nan=False, width=32)


@settings(max_examples=50, deadline=None)
@given(st.integers(-(2**31), 2**31 - 1), st.lists(floats, min_size=6, max_size=6),
       st.lists(st.integers(-(2**31), 2**31 - 1), min_size=4, max_size=4),
       st.lists(floats, min_size=8, max_size=8))
def test_state_round_trip(number, pose, odos, ir):
    p = s.StatePacket(number, *pose, odos=tuple(odos), ir=tuple(ir))
    assert s.unpack_state(s.pack_state(p)) == p


@settings(max_examples=50, deadline=None)
@given(st.lists(floats, min_size=8, max_size=8), st.lists(st.integers(0, 255), min_size=4,
       max_size=4), st.lists(floats, min_size=4, max_size=4))
def test_control_round_trip(uw, bytes4, pose):
    p = s.ControlPacket(tuple(uw[:4]), tuple(uw[4:]), *bytes4, *pose)
    assert s.unpack_control(s.pack_control(p)) == p


def test_wrong_size_or_id_raise_clear_errors():
    good = s.pack_state(s.StatePacket(1))
    with pytest.raises(ValueError, match="96 bytes, got 95"):
        s.unpack_state(good[:-1])
    with pytest.raises(ValueError, match="id must be 0x5db0"):
        s.unpack_state(b"\x00" * 96)
    with pytest.raises(ValueError, match="52 bytes, got 53"):
        s.unpack_control(bytes(53))
    with pytest.raises(ValueError, match="uint8"):
        s.ControlPacket(num=256)
    with pytest.raises(ValueError, match="at most 8"):
        s.StatePacket(ir=[0.1] * 9)


def test_ir_no_reading_is_zero_on_the_wire():
    wire = s.ir_to_wire(np.array([0.2, np.nan, 0.9, np.inf, 0.3, 0.4]))
    assert wire == (0.2, 0.0, 0.9, 0.0, 0.3, 0.4)
    back = s.ir_from_wire(wire + (0.0, 0.0))
    assert np.isnan(back[1]) and np.isnan(back[3]) and back[0] == 0.2 and back.shape == (6,)


def test_wheel_references_in_rad_per_second():
    # 0.4 m/s at the rim of a 0.04 m wheel = 10 rad/s
    assert s.rim_to_wref([0.4, -0.2, 0.0], 0.04) == (10.0, -5.0, 0.0)
    v = np.array([0.123456789, -0.3, 0.7])
    back = s.wire_rim_speeds(v, 0.04)
    np.testing.assert_allclose(back, v, rtol=1e-7)
    expected = np.array([f32(x / 0.04) for x in v]) * 0.04
    assert np.array_equal(back, expected)
    assert not math.isclose(back[0], v[0], rel_tol=0, abs_tol=1e-12)  # float32 really rounds
