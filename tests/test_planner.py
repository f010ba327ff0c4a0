"""omni_env.planner.plan_route: hand-made cases, then every shipped world and suite maze."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import WORLDS

from omni_env.planner import NoPathError, block_distance, plan_route
from omni_env.wallmap import WallMap
from omni_env.world import Block, World

T = 0.02  # [m] wall thickness
MARGIN = 0.05


def box(x0: float, y0: float, x1: float, y1: float) -> list[Block]:
    """Four walls of thickness T centred on the rectangle's edges."""
    return [
        Block((x0 + x1) / 2, y0, x1 - x0 + T, T),
        Block((x0 + x1) / 2, y1, x1 - x0 + T, T),
        Block(x0, (y0 + y1) / 2, T, y1 - y0 + T),
        Block(x1, (y0 + y1) / 2, T, y1 - y0 + T),
    ]


def world(blocks: list[Block], start, goal) -> World:
    return World("test", tuple(blocks), WallMap.from_rows(), start=[*start, 0.0], goal=goal)


def min_clearance(w: World, route: np.ndarray, start: np.ndarray) -> float:
    """Smallest World.clearance along the polyline start -> route, sampled every 5 mm."""
    pts = np.vstack([start[None, :2], route])
    worst = np.inf
    for a, b in itertools.pairwise(pts):
        n = max(2, int(np.hypot(*(b - a)) / 0.005) + 1)
        seg = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        worst = min(worst, float(w.clearance(seg).min()))
    return worst


def test_block_distance_matches_world_clearance():
    w = world(box(0, 0, 1, 1) + [Block(0.5, 0.3, 0.2, 0.1)], (0.2, 0.2), (0.8, 0.8))
    pts = np.random.default_rng(0).uniform(-0.2, 1.2, size=(500, 2))
    np.testing.assert_allclose(block_distance(w.block_array(), pts), w.clearance(pts), atol=1e-12)
    # hand value: 0.1 m right of the inner block's right face (x = 0.6)
    assert block_distance(w.block_array(), np.array([0.7, 0.3])) == pytest.approx(0.1)


def test_straight_corridor_is_one_segment():
    w = world(box(0, 0, 2, 0.4), (0.2, 0.2), (1.8, 0.2))
    route = plan_route(w)
    np.testing.assert_allclose(route, [[1.8, 0.2]])


def test_u_turn_goes_over_the_inner_wall_with_clearance():
    # 2 x 1 m box, inner wall from the floor to y = 0.6 at x = 1: the gap above it is 0.38 m wide
    w = world(box(0, 0, 2, 1) + [Block(1.0, 0.3, T, 0.6)], (0.5, 0.2), (1.5, 0.2))
    route = plan_route(w, margin=MARGIN)
    np.testing.assert_allclose(route[-1], [1.5, 0.2])
    assert len(route) >= 2
    # the robot must cross x = 1 above the wall top (0.61) + inflation (0.14)
    pts = np.vstack([w.start[:2], route])
    for a, b in itertools.pairwise(pts):
        if (a[0] - 1.0) * (b[0] - 1.0) < 0:
            y = a[1] + (1.0 - a[0]) / (b[0] - a[0]) * (b[1] - a[1])
            assert y > 0.61 + 0.14 - 0.01
    assert min_clearance(w, route, w.start) >= w.robot.body_radius + MARGIN / 2


def test_l_corridor_turns_near_the_corridor_centre():
    # L-shaped corridor 0.4 m wide: along y = 0.2 from x = 0 to 1.6, then up along x = 1.4
    blocks = [
        Block(0.8, 0.0, 1.6 + T, T),  # floor
        Block(0.6, 0.4, 1.2 + T, T),  # ceiling of the horizontal leg, up to x = 1.2
        Block(1.6, 0.8, T, 1.6 + T),  # right wall
        Block(1.2, 1.0, T, 1.2 + T),  # left wall of the vertical leg, from y = 0.4 to 1.6
        Block(0.0, 0.2, T, 0.4 + T),  # left end
        Block(1.4, 1.6, 0.4 + T, T),  # top end
    ]
    w = world(blocks, (0.2, 0.2), (1.4, 1.4))
    route = plan_route(w)
    # one turn (one waypoint, or two where the grid path rounds the corner), then the goal
    assert len(route) in (2, 3)
    np.testing.assert_allclose(route[-1], [1.4, 1.4])
    turn = np.hypot(*(route[:-1] - [1.4, 0.2]).T)  # from the corner of the centrelines
    assert np.all(turn < 0.25)
    assert min_clearance(w, route, w.start) >= 0.17  # near the 0.19 m of the centreline


def test_planned_route_is_centred_not_wall_hugging():
    # wide room 2 x 2 m, goal behind a partition: the centring cost keeps 0.2 m+ where it can
    w = world(box(0, 0, 2, 2) + [Block(1.0, 0.7, T, 1.4)], (0.5, 0.5), (1.5, 0.5))
    plain = plan_route(w, prefer_clearance=0.0, centre_weight=0.0)
    centred = plan_route(w)
    assert min_clearance(w, centred, w.start) > min_clearance(w, plain, w.start) + 0.03


def test_no_path_through_a_closed_wall():
    w = world(box(0, 0, 2, 1) + [Block(1.0, 0.5, T, 1.0)], (0.5, 0.5), (1.5, 0.5))
    with pytest.raises(NoPathError, match="no path"):
        plan_route(w)


def test_gap_narrower_than_the_inflated_robot():
    # gap of 0.30 m: a 0.18 m robot fits with margin 0.05 (needs 0.28) but not with 0.08 (0.34)
    blocks = box(0, 0, 2, 1) + [Block(1.0, 0.15, T, 0.3), Block(1.0, 0.8, T, 0.4)]
    w = world(blocks, (0.5, 0.5), (1.5, 0.5))
    route = plan_route(w, margin=0.05, resolution=0.01)
    assert min_clearance(w, route, w.start) >= w.robot.body_radius + 0.05 / 2
    with pytest.raises(NoPathError):
        plan_route(w, margin=0.08)


def test_goal_inside_a_block_is_a_clear_error():
    w = world(box(0, 0, 2, 1) + [Block(1.5, 0.5, 0.3, 0.3)], (0.5, 0.5), (1.5, 0.5))
    with pytest.raises(NoPathError, match=r"goal \(1\.500, 0\.500\) m is within 0\.140 m"):
        plan_route(w)


def test_bad_arguments():
    w = world(box(0, 0, 1, 1), (0.3, 0.3), (0.7, 0.7))
    with pytest.raises(ValueError, match="resolution"):
        plan_route(w, resolution=0.0)
    with pytest.raises(ValueError, match="margin"):
        plan_route(w, margin=-0.1)
    nogoal = World("g", w.blocks, w.walls, start=[0.3, 0.3, 0.0])
    with pytest.raises(ValueError, match="neither a goal nor a route"):
        plan_route(nogoal)
    # explicit start and goal override the world's
    np.testing.assert_allclose(plan_route(nogoal, start=[0.3, 0.7], goal=[0.7, 0.7]), [[0.7, 0.7]])


WORLD_FILES = (
    sorted(WORLDS.glob("*.xml"))
    + sorted(WORLDS.glob("mazes/*.txt"))
    + sorted(WORLDS.glob("suites/*/*.xml"))
)


def test_worlds_are_shipped():
    assert any(p.parent == WORLDS for p in WORLD_FILES), "no worlds/*.xml"
    assert any("suites" in p.parts for p in WORLD_FILES), "no worlds/suites/*/*.xml"


@pytest.mark.parametrize("path", WORLD_FILES, ids=lambda p: str(p.relative_to(WORLDS)))
def test_every_shipped_world_has_a_clear_route(path):
    from omni_env.world_xml import load_world

    w = load_world(path)
    # to the goal; for a world with only a route (the paper's closed loop), leg by leg
    targets = [w.goal] if w.goal is not None else list(w.route)
    start = w.start[:2]
    for goal in targets:
        route = plan_route(w, margin=MARGIN, start=start, goal=goal)
        np.testing.assert_allclose(route[-1], goal)
        assert min_clearance(w, route, start) >= w.robot.body_radius + MARGIN / 2
        start = goal


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_mazes_route_through_the_generator_solution(seed):
    from omni_env.maze import generate_maze

    w = generate_maze(np.random.default_rng(seed), 5, 6, loops=0.0)  # a perfect maze: one path
    route = plan_route(w)
    np.testing.assert_allclose(route[-1], w.goal)
    assert min_clearance(w, route, w.start) >= 0.165  # corridor centre 0.19 m, corners rounded
    # the generator's turn points (cell centres) all lie within 0.25 m of the planned path
    pts = np.vstack([w.start[None, :2], route])
    dense = np.vstack([a + np.linspace(0, 1, 50)[:, None] * (b - a)
                       for a, b in itertools.pairwise(pts)])
    gap = np.min(np.hypot(*(dense[None] - w.route[:, None]).transpose(2, 0, 1)), axis=1)
    assert np.all(gap < 0.25)


def test_start_equal_to_goal_is_one_waypoint():
    w = world(box(0, 0, 1, 1), (0.5, 0.5), (0.5, 0.5))
    np.testing.assert_allclose(plan_route(w), [[0.5, 0.5]])
