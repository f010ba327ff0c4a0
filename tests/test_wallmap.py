"""The map from blocks (section IV.B): faces become lines, hidden faces go, collinear ones merge."""

from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omni_env.maze import maze_blocks, parse_maze
from omni_env.wallmap import HORIZONTAL, VERTICAL, walls_from_blocks
from omni_env.world import Block


def rows(walls):
    """Lines as a set of (axis, c, lo, hi, visible_from_low) rounded to 1e-9 m."""
    return {
        (int(a), round(c, 9), round(lo, 9), round(hi, 9), bool(v))
        for (a, c, lo, hi), v in zip(walls.lines, walls.visible_from_low)
    }


H, V = HORIZONTAL, VERTICAL


def test_single_block_faces_and_visibility():
    w = walls_from_blocks(np.array([[0.0, 0.0, 1.0, 0.5]]))
    assert rows(w) == {
        (H, 0.0, 0.0, 1.0, True),  # bottom face: seen by beams travelling +y (VFB2T)
        (H, 0.5, 0.0, 1.0, False),  # top face
        (V, 0.0, 0.0, 0.5, True),  # left face: seen by beams travelling +x (VFL2R)
        (V, 1.0, 0.0, 0.5, False),  # right face
    }
    np.testing.assert_array_equal(w.horizontal, [[0.0, 0.0, 1.0, 1.0], [0.5, 0.0, 1.0, 0.0]])


def test_blocks_and_array_give_the_same_map():
    blocks = [Block(cx=0.5, cy=0.05, sx=1.0, sy=0.1), Block(cx=1.0, cy=0.5, sx=0.1, sy=1.0)]
    arr = np.array([[b.xmin, b.ymin, b.xmax, b.ymax] for b in blocks])
    assert rows(walls_from_blocks(blocks)) == rows(walls_from_blocks(arr))


def test_two_touching_blocks_make_one_wall():
    w = walls_from_blocks(np.array([[0.0, 0.0, 1.0, 0.1], [1.0, 0.0, 2.0, 0.1]]))
    assert rows(w) == {
        (H, 0.0, 0.0, 2.0, True),
        (H, 0.1, 0.0, 2.0, False),
        (V, 0.0, 0.0, 0.1, True),
        (V, 2.0, 0.0, 0.1, False),
    }


def test_overlapping_blocks_leave_no_interior_lines():
    w = walls_from_blocks(np.array([[0.0, 0.0, 1.0, 1.0], [0.5, 0.5, 1.5, 1.5]]))
    assert rows(w) == {
        (H, 0.0, 0.0, 1.0, True),
        (V, 1.0, 0.0, 0.5, False),
        (H, 0.5, 1.0, 1.5, True),
        (V, 1.5, 0.5, 1.5, False),
        (H, 1.5, 0.5, 1.5, False),
        (V, 0.5, 1.0, 1.5, True),
        (H, 1.0, 0.0, 0.5, False),
        (V, 0.0, 0.0, 1.0, True),
    }


def test_collinear_overlapping_blocks_merge():
    w = walls_from_blocks(np.array([[0.0, 0.0, 1.5, 0.1], [1.0, 0.0, 2.0, 0.1]]))
    assert len(w) == 4 and (H, 0.0, 0.0, 2.0, True) in rows(w)


def test_t_junction():
    bar, stem = [0.0, 0.0, 2.0, 0.1], [0.95, 0.1, 1.05, 1.0]
    assert rows(walls_from_blocks(np.array([bar, stem]))) == {
        (H, 0.0, 0.0, 2.0, True),
        (H, 0.1, 0.0, 0.95, False),
        (H, 0.1, 1.05, 2.0, False),
        (V, 0.0, 0.0, 0.1, True),
        (V, 2.0, 0.0, 0.1, False),
        (V, 0.95, 0.1, 1.0, True),
        (V, 1.05, 0.1, 1.0, False),
        (H, 1.0, 0.95, 1.05, False),
    }


def test_l_junction_overlapping_at_the_corner():
    w = walls_from_blocks(np.array([[0.0, 0.0, 1.0, 0.1], [0.0, 0.0, 0.1, 1.0]]))
    assert rows(w) == {
        (H, 0.0, 0.0, 1.0, True),  # both bottoms, merged
        (V, 0.0, 0.0, 1.0, True),  # both left faces, merged
        (H, 0.1, 0.1, 1.0, False),
        (V, 1.0, 0.0, 0.1, False),
        (V, 0.1, 0.1, 1.0, False),
        (H, 1.0, 0.0, 0.1, False),
    }


@pytest.mark.parametrize(
    "inner", [[0.2, 0.2, 0.5, 0.5], [0.0, 0.0, 0.5, 0.5], [0.0, 0.3, 1.0, 0.6]]
)
def test_block_inside_block_adds_nothing(inner):
    outer = [0.0, 0.0, 1.0, 1.0]
    assert rows(walls_from_blocks(np.array([outer, inner]))) == rows(
        walls_from_blocks(np.array([outer])))


def test_hand_drawn_maze_line_count():
    # 2 x 2 cells of 0.4 m, walls 0.02 m: a closed square with a spur from the west wall.
    # Outer boundary 4 lines; inner: south, north, east faces, the west face in 2 pieces;
    # the spur: its top, bottom and tip (its back merges with the west wall's outer face).
    maze = parse_maze("o---o---o\n|       |\no---o   o\n|       |\no---o---o\n")
    blocks = maze_blocks(maze, cell=0.4, wall=0.02)
    assert len(blocks) == 5
    w = walls_from_blocks(blocks)
    assert len(w) == 12
    assert (V, 0.01, 0.01, 0.39, False) in rows(w) and (V, 0.01, 0.41, 0.79, False) in rows(w)
    assert (H, 0.39, 0.01, 0.41, True) in rows(w) and (V, 0.41, 0.39, 0.41, False) in rows(w)


def test_tolerance_joins_nearly_touching_blocks():
    w = walls_from_blocks(np.array([[0.0, 0.0, 1.0, 0.1], [1.0 + 1e-12, 1e-12, 2.0, 0.1]]))
    assert len(w) == 4


def test_bad_blocks():
    with pytest.raises(ValueError, match="positive size"):
        walls_from_blocks(np.array([[0.0, 0.0, 0.0, 1.0]]))
    assert len(walls_from_blocks(np.zeros((0, 4)))) == 0


# --- property: merged lines are exactly the boundary of the union of blocks ----------------------

grid_block = st.tuples(
    st.integers(0, 8), st.integers(0, 8), st.integers(1, 5), st.integers(1, 5)
).map(lambda t: [t[0] / 10, t[1] / 10, (t[0] + t[2]) / 10, (t[1] + t[3]) / 10])

FRACTIONS = (0.0, 0.137, 0.513, 0.871, 1.0)
EPS = 1e-6


def _inside_open(p, b):
    return (b[:, 0] + 1e-9 < p[0]) & (p[0] < b[:, 2] - 1e-9) & (b[:, 1] + 1e-9 < p[1]) & (
        p[1] < b[:, 3] - 1e-9)


def _inside_closed(p, b):
    return (b[:, 0] <= p[0]) & (p[0] <= b[:, 2]) & (b[:, 1] <= p[1]) & (p[1] <= b[:, 3])


def _on_face(p, b):
    on_x = (np.abs(p[0] - b[:, 0]) < 1e-9) | (np.abs(p[0] - b[:, 2]) < 1e-9)
    on_y = (np.abs(p[1] - b[:, 1]) < 1e-9) | (np.abs(p[1] - b[:, 3]) < 1e-9)
    in_x = (b[:, 0] - 1e-9 <= p[0]) & (p[0] <= b[:, 2] + 1e-9)
    in_y = (b[:, 1] - 1e-9 <= p[1]) & (p[1] <= b[:, 3] + 1e-9)
    return (on_x & in_y) | (on_y & in_x)


@settings(max_examples=150, deadline=None)
@given(st.lists(grid_block, min_size=1, max_size=7))
def test_merged_lines_lie_on_faces_and_never_inside_a_block(boxes):
    b = np.array(boxes)
    w = walls_from_blocks(b)
    for (axis, c, lo, hi), vis in zip(w.lines, w.visible_from_low):
        assert hi - lo > 1e-9
        for f in FRACTIONS:
            t = lo + f * (hi - lo)
            p = (t, c) if axis == H else (c, t)
            assert _on_face(p, b).any()
            assert not _inside_open(p, b).any()
            if 0 < f < 1:  # the visible side is free space, the other side is a block
                n = np.array((0, -1) if axis == H else (-1, 0)) * (1 if vis else -1)
                assert not _inside_closed(np.add(p, EPS * n), b).any()
                assert _inside_closed(np.subtract(p, EPS * n), b).any()
    # merged: no two collinear lines of the same visibility overlap or touch
    r = sorted(rows(w))
    for a, z in pairwise(r):
        if (a[0], a[1], a[4]) == (z[0], z[1], z[4]):
            assert z[2] > a[3] + 1e-9


@settings(max_examples=100, deadline=None)
@given(st.lists(grid_block, min_size=1, max_size=7))
def test_every_exposed_face_point_is_on_a_line(boxes):
    b = np.array(boxes)
    w = walls_from_blocks(b)
    seg = w.lines
    for x0, y0, x1, y1 in b:
        for axis, c, lo, hi, n in (
            (H, y0, x0, x1, (0, -1)), (H, y1, x0, x1, (0, 1)),
            (V, x0, y0, y1, (-1, 0)), (V, x1, y0, y1, (1, 0)),
        ):
            for f in FRACTIONS[1:-1]:
                t = lo + f * (hi - lo)
                p = np.array((t, c) if axis == H else (c, t))
                if _inside_closed(p + EPS * np.array(n), b).any():
                    continue  # hidden by a block on its outer side
                vis = n[0] + n[1] < 0
                hit = ((seg[:, 0] == axis) & (np.abs(seg[:, 1] - c) < 1e-9)
                       & (seg[:, 2] - 1e-9 <= t) & (t <= seg[:, 3] + 1e-9)
                       & (w.visible_from_low == vis))
                assert hit.any(), (p, n)
