"""Micromouse mazes (omni_env.maze): the text format, the generator, routes, the fixed suites."""

import dataclasses
import math
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from omni_env.errors import WorldFormatError
from omni_env.maze import (
    Maze,
    generate_maze,
    maze_to_text,
    parse_maze,
    parse_maze_text,
    random_maze,
    solve,
)
from omni_env.robot import default_robot
from omni_env.world_xml import load_world, write_world_xml

ROOT = Path(__file__).resolve().parents[1]

TEXT = """\

o---o---o---o
|   |     G |
o   o   o---o
|           |
o   o---o   o
| S |       |
o---o---o---o
"""


def test_parse_walls_marks_and_geometry():
    m = parse_maze(TEXT)
    assert (m.rows, m.cols) == (3, 3)
    assert m.h.tolist() == [[1, 1, 1], [0, 0, 1], [0, 1, 0], [1, 1, 1]]
    assert m.v.tolist() == [[1, 1, 0, 1], [1, 0, 0, 1], [1, 1, 0, 1]]
    assert m.start == (2, 0) and m.goals == ((0, 2),)
    w = parse_maze_text(TEXT, cell=0.5, wall=0.04, name="m")
    assert w.name == "m"
    assert w.bounds == pytest.approx((-0.02, -0.02, 1.52, 1.52))
    # start: centre of the bottom-left cell, facing north (its only opening)
    assert w.start.tolist() == [0.25, 0.25, pytest.approx(math.pi / 2)]
    assert w.goal.tolist() == [1.25, 1.25]
    # solution: north, east, north, east, one cell each; every cell centre is a turn
    assert w.route.tolist() == [[0.25, 0.75], [0.75, 0.75], [0.75, 1.25], [1.25, 1.25]]


def test_text_round_trip():
    m = parse_maze(TEXT)
    assert maze_to_text(m) == TEXT.lstrip("\n")
    r = random_maze(np.random.default_rng(3), 5, 7, loops=0.2)
    assert parse_maze(maze_to_text(r)) == r


def test_default_start_and_goals():
    # no marks: start bottom-left, goal the opposite corner when there is no classic centre
    m = parse_maze(TEXT.replace("S", " ").replace("G", " "))
    assert m.start_cell() == (2, 0) and m.goal_cells() == ((0, 2),)
    # a 4 x 4 maze whose 2 x 2 centre is open: the goal is the middle of the centre
    text = ("o---o---o---o---o\n|               |\no   o---o---o   o\n|   |       |   |\n"
            "o   o   o   o   o\n|   |       |   |\no   o---o   o   o\n|               |\n"
            "o---o---o---o---o\n")
    m = parse_maze(text)
    assert m.classic_centre() == ((1, 1), (1, 2), (2, 1), (2, 2))
    w = parse_maze_text(text)
    assert w.goal.tolist() == [0.8, 0.8]
    assert w.route[-1].tolist() == [0.8, 0.8]
    assert w.start.tolist() == [0.2, 0.2, 0.0]  # faces east along the bottom corridor


def test_isolated_posts_are_left_out_and_corners_closed():
    w = parse_maze_text("o---o---o\n|       |\no   o   o\n|       |\no---o---o\n")
    assert len(w.blocks) == 4  # the middle post touches no wall
    # a closed square: 4 outer and 4 inner lines, nothing else
    assert len(w.walls) == 8


@pytest.mark.parametrize(
    ("text", "line", "fragment"),
    [
        ("o---o\n|   |\no---o\n|   |\n", 4, "odd number of lines"),
        ("o---o\n| x |\no---o\n", 2, "expected 'S', 'G' or spaces"),
        ("o---o\n|   |\no-- o\n", 3, "expected '---' (wall) or three spaces"),
        ("\n\no---o---o\n|       |\no---o---o---o\n", 5, "at most 9"),
        ("o---o\n    |\no---o\n", 2, "outer wall is open"),
        ("o---o\n|   |\no   o\n", 3, "outer wall is open"),
        ("o---o---o\n| S   S |\no---o---o\n", 2, "a second start"),
        ("o---o---o\n| S | G |\no---o---o\n", 2, "cannot be reached"),
        ("x---o\n|   |\no---o\n", 1, "expected a wall line"),
        ("o---o\n/   |\no---o\n", 2, "expected '|' (wall) or a space"),
        ("   \n\n", 1, "empty maze"),
    ],
)
def test_text_errors_name_the_line(tmp_path, text, line, fragment):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(WorldFormatError) as info:
        load_world(path)
    assert (info.value.path, info.value.line) == (path, line), str(info.value)
    assert fragment in str(info.value)


def test_robot_too_big_for_the_cells():
    big = dataclasses.replace(default_robot(), body_radius=0.3)
    with pytest.raises(WorldFormatError, match="inside a wall"):
        parse_maze_text(TEXT, robot=big)


def test_generator_is_deterministic_and_seeded():
    a = generate_maze(np.random.default_rng(7), 6, 5)
    b = generate_maze(np.random.default_rng(7), 6, 5)
    c = generate_maze(np.random.default_rng(8), 6, 5)
    assert a.blocks == b.blocks and np.array_equal(a.route, b.route)
    assert a.blocks != c.blocks
    assert a.name == "maze_6x5"


@pytest.mark.parametrize("seed", range(6))
def test_perfect_maze_is_a_spanning_tree(seed):
    rng = np.random.default_rng(seed)
    rows, cols = (int(v) for v in rng.integers(4, 9, size=2))
    m = random_maze(rng, rows, cols)
    open_inner = (~m.h[1:-1]).sum() + (~m.v[:, 1:-1]).sum()
    assert open_inner == rows * cols - 1
    assert m.h[0].all() and m.h[-1].all() and m.v[:, 0].all() and m.v[:, -1].all()
    for cell in [(i, j) for i in range(rows) for j in range(cols)]:
        assert solve(m, m.start_cell(), [cell]) is not None
    loopy = random_maze(np.random.default_rng(seed), rows, cols, loops=0.3)
    assert (~loopy.h[1:-1]).sum() + (~loopy.v[:, 1:-1]).sum() > open_inner


def segment_clearance(world, a, b, n=60):
    t = np.linspace(0.0, 1.0, n)[:, None]
    return float(world.clearance(a + (b - a) * t).min())


@pytest.mark.parametrize("seed", range(12))
def test_route_is_valid(seed):
    rng = np.random.default_rng(100 + seed)
    rows, cols = (int(v) for v in rng.integers(4, 9, size=2))
    w = generate_maze(rng, rows, cols, loops=float(seed % 3) / 10)
    r = w.robot.body_radius
    pts = np.vstack([w.start[:2], w.route])
    for a, b in pairwise(pts):
        assert segment_clearance(w, a, b) >= r
        assert a[0] == b[0] or a[1] == b[1]  # straight along a corridor
    np.testing.assert_array_equal(w.route[-1], w.goal)
    assert w.goal.tolist() == pytest.approx([(cols - 0.5) * 0.4, (rows - 0.5) * 0.4])
    # the start heading points along the first leg
    d = pts[1] - pts[0]
    assert math.isclose(w.start[2], math.atan2(d[1], d[0]), abs_tol=1e-12)
    # consecutive legs turn (only turning points are kept)
    legs = np.diff(pts, axis=0)
    for u, v in pairwise(legs):
        assert abs(u[0] * v[1] - u[1] * v[0]) > 0


def test_generated_maze_round_trips_through_xml(tmp_path):
    w = generate_maze(np.random.default_rng(11), 7, 8, loops=0.1, name="rt")
    w2 = load_world(write_world_xml(w, tmp_path / "rt.xml"))
    assert [dataclasses.replace(b, line=None) for b in w2.blocks] == list(w.blocks)
    np.testing.assert_array_equal(w2.walls.lines, w.walls.lines)
    np.testing.assert_array_equal(w2.walls.visible_from_low, w.walls.visible_from_low)
    for f in ("start", "route", "goal"):
        np.testing.assert_array_equal(getattr(w2, f), getattr(w, f))
    assert w2.name == "rt" and w2.robot == w.robot


def test_suites_regenerate_byte_for_byte(tmp_path):
    from scripts.make_suites import SUITES, make_suites

    written = make_suites(tmp_path)
    assert len(written) == sum(n for _, n in SUITES.values()) == 30
    for p in written:
        shipped = ROOT / "worlds" / "suites" / p.relative_to(tmp_path)
        assert shipped.read_bytes() == p.read_bytes(), p.name
    for suite, (_, n) in SUITES.items():
        assert len(list((ROOT / "worlds" / "suites" / suite).glob("*.xml"))) == n


def test_suite_sizes_in_range():
    for p in sorted((ROOT / "worlds" / "suites").glob("*/*.xml")):
        w = load_world(p)
        x0, y0, x1, y1 = w.bounds
        cols, rows = round((x1 - x0 - 0.02) / 0.4), round((y1 - y0 - 0.02) / 0.4)
        assert 4 <= rows <= 8 and 4 <= cols <= 8, p
        assert len(w.route) >= 1 and w.goal is not None


def test_maze_validation():
    with pytest.raises(ValueError):
        random_maze(np.random.default_rng(0), 0, 3)
    with pytest.raises(ValueError):
        random_maze(np.random.default_rng(0), 3, 3, loops=1.5)
    with pytest.raises(ValueError):
        Maze(np.ones((3, 2)), np.ones((3, 3)))
