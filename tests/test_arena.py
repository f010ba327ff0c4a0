"""omni_env.arena: the views of an arena, and arrays without reference counts."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from omni_env.arena import arena, bare, view1, view2, view3, views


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
