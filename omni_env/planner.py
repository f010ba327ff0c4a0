"""Route planning: A* on an inflated occupancy grid, shortcut by line of sight (DESIGN section 8).

Used by the env (``omni_env.env.task_route``) when a world has a ``<goal>`` but no ``<route>``;
the maze generator gives its mazes a route of its own (the BFS solution's cell centres), which
this planner reproduces up to the corner rounding (tests/test_planner.py).

The grid covers the world's blocks; a cell is free when its centre is farther than
``robot.body_radius + margin`` from every block (the blocks inflated by the robot). The distance
to the blocks (an exact Euclidean distance transform, computed block by block in numpy) also gives
a cost term that keeps the path in the corridor centres, where the IR sensors (0.07-1.0 m) see the
walls. The A* path is then shortcut by line of sight: a shortcut is taken only while it stays out
of the inflated blocks *and* does not pass much closer to the walls than the grid path it replaces,
so straight corridors collapse to one segment while waypoints stay near the middle of each turn.
All coordinates are world frame [m].
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from .world import World

__all__ = ["NoPathError", "block_distance", "plan_route"]

_SQRT2 = math.sqrt(2.0)


class NoPathError(ValueError):
    """No collision-free path between start and goal at the requested inflation."""


def block_distance(blocks: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance [m] from each point (..., 2) to the nearest axis-aligned block, 0 inside one.

    ``blocks`` is (n, 4) of (xmin, ymin, xmax, ymax) [m], as ``World.block_array()``. Loops over
    the blocks (not over the points) so memory stays at the size of ``points``.
    """
    p = np.asarray(points, dtype=np.float64)
    best = np.full(p.shape[:-1], np.inf)
    px, py = p[..., 0], p[..., 1]
    for xmin, ymin, xmax, ymax in np.asarray(blocks, dtype=np.float64).reshape(-1, 4):
        dx = np.maximum(np.maximum(xmin - px, px - xmax), 0.0)
        dy = np.maximum(np.maximum(ymin - py, py - ymax), 0.0)
        np.minimum(best, np.hypot(dx, dy), out=best)
    return best


def _astar(
    free: np.ndarray, penalty: np.ndarray, start: int, goal: int, weight: float
) -> list[int] | None:
    """8-connected A* over a (rows, cols) grid in flat indices; no diagonal corner cutting.

    Step cost = step length (in cells) * (1 + weight * mean penalty of the two cells); the
    Euclidean heuristic (in cells) is admissible because the factor is >= 1.
    """
    rows, cols = free.shape
    free_f = free.ravel().tolist()
    pen = penalty.ravel().tolist()
    gr, gc = divmod(goal, cols)
    g = {start: 0.0}
    parent = {start: -1}
    closed = set()
    heap = [(math.hypot(start // cols - gr, start % cols - gc), 0.0, start)]
    moves = (
        (-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
        (-1, -1, _SQRT2), (-1, 1, _SQRT2), (1, -1, _SQRT2), (1, 1, _SQRT2),
    )  # fmt: skip
    while heap:
        _, gcur, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == goal:
            path = []
            while cur != -1:
                path.append(cur)
                cur = parent[cur]
            return path[::-1]
        closed.add(cur)
        r, c = divmod(cur, cols)
        for dr, dc, length in moves:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < rows and 0 <= nc < cols):
                continue
            nxt = nr * cols + nc
            if not free_f[nxt] or nxt in closed:
                continue
            if dr and dc and not (free_f[r * cols + nc] and free_f[nr * cols + c]):
                continue
            ng = gcur + length * (1.0 + weight * 0.5 * (pen[cur] + pen[nxt]))
            if ng < g.get(nxt, math.inf):
                g[nxt] = ng
                parent[nxt] = cur
                heapq.heappush(heap, (ng + math.hypot(nr - gr, nc - gc), ng, nxt))
    return None


def _segment_points(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    n = max(2, math.ceil(float(np.hypot(*(b - a))) / step) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return a + t * (b - a)


def plan_route(
    world: World,
    margin: float = 0.05,
    resolution: float = 0.02,
    start: np.ndarray | None = None,
    goal: np.ndarray | None = None,
    *,
    prefer_clearance: float = 0.25,
    centre_weight: float = 4.0,
) -> np.ndarray:
    """Plan waypoints from ``start`` to ``goal`` through ``world`` [m, world frame].

    Args:
        world: the scene; its ``robot.body_radius`` sets the inflation.
        margin: extra clearance beyond the body radius [m]; blocks are inflated by
            ``body_radius + margin``.
        resolution: grid cell size [m].
        start: (2,) or (3,) start position; defaults to ``world.start``.
        goal: (2,) goal position; defaults to ``world.goal``, else the last route waypoint.
        prefer_clearance: wall distance [m] beyond which the centring cost vanishes.
        centre_weight: weight of the centring cost (0 = shortest path).

    Returns:
        (n, 2) waypoints, the start excluded, one where the path turns, the last one the goal.

    Raises:
        ValueError: bad arguments, or no goal in the world.
        NoPathError: start or goal inside the inflated blocks, or no path between them.
    """
    if not (resolution > 0 and math.isfinite(resolution)):
        raise ValueError(f"resolution must be a positive number of metres, got {resolution!r}")
    if not (margin >= 0 and math.isfinite(margin)):
        raise ValueError(f"margin must be >= 0 m, got {margin!r}")
    p0 = np.asarray(world.start if start is None else start, dtype=np.float64).reshape(-1)[:2]
    if goal is None:
        if world.goal is not None:
            goal = world.goal
        elif len(world.route):
            goal = world.route[-1]
        else:
            raise ValueError(f"world {world.name!r} has neither a goal nor a route to plan to")
    p1 = np.asarray(goal, dtype=np.float64).reshape(2)
    if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(p1))):
        raise ValueError(f"start {p0} and goal {p1} must be finite")

    inflate = world.robot.body_radius + margin
    blocks = world.block_array()
    # grid: the blocks' extent plus the start and goal, padded by the inflation
    pad = inflate + 2 * resolution
    xs = [p0[0], p1[0]] + ([blocks[:, 0].min(), blocks[:, 2].max()] if len(blocks) else [])
    ys = [p0[1], p1[1]] + ([blocks[:, 1].min(), blocks[:, 3].max()] if len(blocks) else [])
    x0, y0 = min(xs) - pad, min(ys) - pad
    cols = math.ceil((max(xs) + pad - x0) / resolution)
    rows = math.ceil((max(ys) + pad - y0) / resolution)
    if rows * cols > 4_000_000:
        raise ValueError(f"grid of {rows}x{cols} cells is too large; use a coarser resolution")
    cx = x0 + (np.arange(cols) + 0.5) * resolution
    cy = y0 + (np.arange(rows) + 0.5) * resolution
    centres = np.stack(np.meshgrid(cx, cy), -1)  # (rows, cols, 2), row = y index
    clear = block_distance(blocks, centres)
    free = clear >= inflate
    span = max(prefer_clearance - inflate, 1e-9)
    penalty = np.clip((prefer_clearance - clear) / span, 0.0, 1.0)

    def cell_of(p: np.ndarray, what: str) -> int:
        c = int(np.clip((p[0] - x0) // resolution, 0, cols - 1))
        r = int(np.clip((p[1] - y0) // resolution, 0, rows - 1))
        if free[r, c]:
            return r * cols + c
        # snap to the nearest free cell within one margin (the point itself may sit on the edge)
        reach = max(1, math.ceil((margin + resolution) / resolution))
        r0, r1 = max(0, r - reach), min(rows, r + reach + 1)
        c0, c1 = max(0, c - reach), min(cols, c + reach + 1)
        sub = free[r0:r1, c0:c1]
        if not sub.any():
            raise NoPathError(
                f"world {world.name!r}: {what} ({p[0]:.3f}, {p[1]:.3f}) m is within "
                f"{inflate:.3f} m (body radius + margin) of a block"
            )
        rr, cc = np.nonzero(sub)
        k = int(np.argmin((rr + r0 - r) ** 2 + (cc + c0 - c) ** 2))
        return int((rr[k] + r0) * cols + cc[k] + c0)

    s_cell, g_cell = cell_of(p0, "start"), cell_of(p1, "goal")
    cells = _astar(free, penalty, s_cell, g_cell, centre_weight)
    if cells is None:
        raise NoPathError(
            f"world {world.name!r}: no path from ({p0[0]:.3f}, {p0[1]:.3f}) to "
            f"({p1[0]:.3f}, {p1[1]:.3f}) m keeping {inflate:.3f} m from the blocks"
        )
    if len(cells) == 1:  # start and goal in one cell
        return p1.reshape(1, 2).copy()
    rr, cc = np.divmod(np.asarray(cells), cols)
    path = np.column_stack([cx[cc], cy[rr]])
    path[0], path[-1] = p0, p1
    path_clear = clear[rr, cc]
    path_clear[0] = block_distance(blocks, p0)
    path_clear[-1] = block_distance(blocks, p1)

    # line-of-sight shortcut, greedy: extend each segment while it keeps out of the inflated
    # blocks and within one cell of the clearance of the grid path it replaces (capped at the
    # preferred clearance), so corners are not cut
    step = resolution / 2
    tol = resolution
    waypoints = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = i + 1
        while j + 1 < len(path):
            seg = _segment_points(path[i], path[j + 1], step)
            seg_clear = block_distance(blocks, seg)
            need = min(float(path_clear[i : j + 2].min()), prefer_clearance) - tol
            inner = seg_clear[1:-1] if len(seg) > 2 else seg_clear
            if inner.min() < max(need, inflate):
                break
            j += 1
        waypoints.append(path[j])
        i = j
    route = np.asarray(waypoints[1:], dtype=np.float64).reshape(-1, 2)
    route[-1] = p1
    # drop waypoints within a cell of the previous one (artefacts of snapping start and goal)
    kept: list[np.ndarray] = []
    prev = p0
    for k, w in enumerate(route):
        if np.hypot(*(w - prev)) > resolution or k == len(route) - 1:
            if k == len(route) - 1 and kept and np.hypot(*(w - kept[-1])) <= resolution:
                kept.pop()
            kept.append(w)
            prev = w
    return np.asarray(kept, dtype=np.float64).reshape(-1, 2)
