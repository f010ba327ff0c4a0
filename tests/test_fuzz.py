"""Fuzzing the untrusted inputs (issue 17): seeded corpora of mutated world, robot and log files
(``scripts/fuzz_safety.py``, which runs the large counts for the figures), property tests of the
packet parsers, and a live sim-server and gate under thousands of hostile datagrams."""

from __future__ import annotations

import math
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from omni_env.protocol import serial_link as sl
from omni_env.protocol import simtwo
from omni_env.vision import unpack_vision
from scripts import fuzz_safety as fz


def _no_bugs(r: fz.FuzzResult, n: int) -> None:
    assert r.cases == n and not r.uncaught, r.uncaught
    assert r.outcomes["ok"] > 0 and r.outcomes["rejected"] > 0  # both paths exercised


def test_mutated_worlds_load_or_fail_clearly():
    _no_bugs(fz.fuzz_worlds(60, seed=11), 60)


def test_mutated_robot_files_load_or_fail_clearly():
    _no_bugs(fz.fuzz_robots(60, seed=12), 60)


def test_mutated_log_headers_load_or_fail_clearly():
    _no_bugs(fz.fuzz_logs(60, seed=13), 60)


def test_a_log_with_empty_fields_is_a_clear_error(tmp_path):
    import json

    import pytest

    from omni_env.errors import LogFormatError
    from omni_env.recorder import MAGIC, load_log

    p = tmp_path / "e.omnilog"
    p.write_bytes(MAGIC + json.dumps({"format_version": 1, "fields": [], "record_size": 0})
                  .encode() + b"\n" + b"\x00" * 10)
    with pytest.raises(LogFormatError, match="'fields' must be a non-empty list"):
        load_log(p)


_SETTINGS = settings(max_examples=300, deadline=None)


@_SETTINGS
@given(st.binary(max_size=120))
def test_control_parsing_never_raises_anything_but_valueerror(data):
    try:
        pkt = simtwo.unpack_control(data)
    except ValueError:
        return
    reason = simtwo.check_control(pkt)
    if reason is None:  # usable: everything a receiver reads is finite
        assert all(math.isfinite(v) for v in (*pkt.u, *pkt.wref))


@_SETTINGS
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=12,
                max_size=12), st.lists(st.integers(0, 255), min_size=4, max_size=4))
def test_hostile_control_fields_are_caught(floats, bytes4):
    pkt = simtwo.unpack_control(struct.pack("<4f4f4B4f", *floats[:8], *bytes4, *floats[8:]))
    finite = all(math.isfinite(v) for v in floats[:8])
    if not finite:
        assert simtwo.check_control(pkt) is not None


@_SETTINGS
@given(st.binary(max_size=120))
def test_state_and_vision_and_estop_parsing_never_raise_unexpectedly(data):
    for parse in (simtwo.unpack_state, unpack_vision):
        try:
            v = parse(data)
        except ValueError:
            continue
        if parse is simtwo.unpack_state:
            simtwo.check_state(v, 100)
    assert simtwo.unpack_estop(data) in (None, True, False)


@_SETTINGS
@given(st.lists(st.binary(max_size=64), max_size=20))
def test_serial_decoder_never_raises_and_counts_every_byte(chunks):
    dec = sl.StreamDecoder()
    frames = [f for c in chunks for f in dec.feed(c)]
    assert dec.stats.bytes == sum(len(c) for c in chunks)
    assert len(frames) == dec.stats.frames


def test_live_sim_server_survives_and_counts_hostile_datagrams():
    r = fz.fuzz_sim_server(3000, seed=5)
    assert r["alive"] and r["counted"] == r["sent"], r
    assert r["counters"]["foreign"] == r["from_intruder"]


def test_live_gate_survives_and_counts_hostile_datagrams():
    r = fz.fuzz_gate(3000, seed=6)
    assert r["alive"] and r["counted"] == r["sent"] and r["counted_vision"] == r["sent_vision"], r
    assert np.isfinite(r["counters"]["frames"]) and r["counters"]["frames"] > 0
