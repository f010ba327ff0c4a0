"""omni_env.engine.arena: the views of an arena, and arrays without reference counts."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from omni_env.engine.arena import (
    arena,
    bare,
    record_arena,
    record_views,
    rview1,
    rview2,
    rview3,
    view1,
    view2,
    view3,
    views,
)


def test_arena_lays_fields_out_in_order_and_views_share_the_buffer():
    buf, lay, v = arena(np.float64, [("a", (2, 3)), ("b", (4,)), ("c", (2, 0, 3)), ("d", (1, 2, 2))])
    assert buf.size == 6 + 4 + 0 + 4
    assert lay.tolist() == [[0, 2, 3, -1], [6, 4, -1, -1], [10, 2, 0, 3], [10, 1, 2, 2]]
    v["a"][1, 2] = 5.0
    v["d"][0, 1, 0] = 7.0
    assert buf[5] == 5.0 and buf[12] == 7.0
    again = views(buf, lay, ("a", "b", "c", "d"))
    assert {k: a.shape for k, a in again.items()} == {k: a.shape for k, a in v.items()}
    assert np.shares_memory(again["d"], buf) and again["a"][1, 2] == 5.0


@numba.njit
def _roundtrip(buf, lay, plain):
    a, b, d = view2(buf, lay, 0), view1(buf, lay, 1), view3(buf, lay, 3)
    a[0, 1] += 1.0
    b[3] = a[1, 2] + d[0, 1, 1]
    p = bare(plain)
    p[1, 0] = -1
    return a.shape[0] * 100 + a.shape[1] * 10 + d.shape[2]


def test_kernel_views_read_and_write_the_arena():
    buf, lay, v = arena(np.float64, [("a", (2, 3)), ("b", (4,)), ("c", (2, 0, 3)),
                                     ("d", (1, 2, 2))])
    v["a"][1, 2], v["d"][0, 1, 1] = 2.0, 3.0
    plain = np.zeros((2, 2), dtype=np.int64)
    assert _roundtrip(buf, lay, plain) == 232
    assert v["a"][0, 1] == 1.0 and v["b"][3] == 5.0 and plain[1, 0] == -1


def test_bare_refuses_a_strided_array():
    buf, lay, _ = arena(np.float64, [("a", (2, 3)), ("b", (4,)), ("c", (2, 0, 3)),
                                     ("d", (1, 2, 2))])
    with pytest.raises(ValueError, match="C-contiguous"):
        _roundtrip(buf, lay, np.zeros((2, 4), dtype=np.int64)[:, ::2])


@numba.njit
def _record_roundtrip(buf, lay, w):
    a, t, p = rview2(buf, lay, 0, w), rview1(buf, lay, 1, w), rview3(buf, lay, 2, w)
    a[0, 2] = 9.0
    return p[2, 1, 2] + t[3] + a[1, 0], a.shape, p.shape


def test_record_arena_is_robot_major_and_kernel_views_match_python_views():
    buf, lay, width, v = record_arena(np.float64, 4, [("a", (3,)), ("t", ()), ("P", (3, 3))])
    assert width == 13 and lay.tolist() == [[0, 4, 3, -1], [3, 4, -1, -1], [4, 4, 3, 3]]
    assert v["a"].shape == (4, 3) and v["t"].shape == (4,) and v["P"].shape == (4, 3, 3)
    v["P"][2, 1, 2], v["t"][3], v["a"][1, 0] = 7.0, 5.0, 2.0
    assert buf[2 * 13 + 4 + 5] == 7.0 and buf[3 * 13 + 3] == 5.0  # robot 2's record, then 3's
    total, ashape, pshape = _record_roundtrip(buf, lay, width)
    assert total == 14.0 and ashape == (4, 3) and pshape == (4, 3, 3)
    assert v["a"][0, 2] == 9.0
    again = record_views(buf, lay, width, ("a", "t", "P"))
    assert all(np.shares_memory(again[k], buf) for k in again)
