"""Micromouse mazes: the common text format, a seeded generator, and their worlds.

Text format (as in the usual micromouse maze files): each row of cells is two text lines, a wall
line of corner posts ``o`` with ``---`` (wall) or three spaces (open) between them, and a cell
line with ``|`` (wall) or a space between cells, each cell three characters wide; the last line is
a wall line. A cell may hold ``S`` (start) or ``G`` (goal)::

    o---o---o---o
    | G         |
    o   o---o   o
    |   |       |
    o   o   o---o
    | S |       |
    o---o---o---o

World frame: x to the right along the columns, y up; the first text row is the top of the maze.
Post (i, j) (post row i from the top, post column j) sits at (j * cell, (rows - i) * cell); walls
are blocks ``wall`` thick centred on the post grid. Each straight run of walls becomes one block
from post to post (posts included, so corners are closed); posts that touch no wall are left out.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import WorldFormatError
from .model.geometry import box_clearance
from .robot import RobotParams, default_robot
from .wallmap import walls_from_blocks
from .world import Block, World, check_point

__all__ = [
    "Maze",
    "draw_start_goal",
    "generate_maze",
    "maze_to_text",
    "maze_to_world",
    "parse_maze",
    "parse_maze_text",
    "random_maze",
    "size_range",
    "solve",
]

DEFAULT_CELL = 0.40  # [m] cell pitch (post to post)
DEFAULT_WALL = 0.02  # [m] wall thickness
DEFAULT_HEIGHT = 0.15  # [m] wall height
POSTS = "o+*."
_MOVES = ((0, 1, 0.0), (-1, 0, math.pi / 2), (0, -1, math.pi), (1, 0, -math.pi / 2))  # E N W S


@dataclass(frozen=True, eq=False)
class Maze:
    """The walls of a rows x cols maze. Cell (i, j): row i from the top, column j from the left.

    Attributes:
        h: (rows + 1, cols) bool; ``h[i, j]`` is the wall above cell (i, j) (below is h[i + 1, j]).
        v: (rows, cols + 1) bool; ``v[i, j]`` is the wall left of cell (i, j) (right: v[i, j + 1]).
        start: start cell (row, col), None for the default (bottom-left).
        goals: goal cells; empty for the default (the classic centre, else the top-right cell).
    """

    h: np.ndarray
    v: np.ndarray
    start: tuple[int, int] | None = None
    goals: tuple[tuple[int, int], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        h = np.array(self.h, dtype=bool)
        v = np.array(self.v, dtype=bool)
        fits = h.ndim == v.ndim == 2 and h.shape[0] == v.shape[0] + 1
        if not fits or v.shape[1] != h.shape[1] + 1:
            raise ValueError(f"wall arrays of shapes {h.shape} and {v.shape} do not fit one maze")
        h.setflags(write=False)
        v.setflags(write=False)
        object.__setattr__(self, "h", h)
        object.__setattr__(self, "v", v)
        object.__setattr__(self, "goals", tuple(tuple(map(int, g)) for g in self.goals))
        if self.start is not None:
            object.__setattr__(self, "start", tuple(map(int, self.start)))

    @property
    def rows(self) -> int:
        return self.v.shape[0]

    @property
    def cols(self) -> int:
        return self.h.shape[1]

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Maze)
            and np.array_equal(self.h, other.h)
            and np.array_equal(self.v, other.v)
            and self.start == other.start
            and self.goals == other.goals
        )

    def start_cell(self) -> tuple[int, int]:
        """The start cell: ``start`` or the bottom-left cell."""
        return self.start if self.start is not None else (self.rows - 1, 0)

    def classic_centre(self) -> tuple[tuple[int, int], ...]:
        """The 2 x 2 centre cells if rows and cols are even and no wall divides them, else ()."""
        r, c = self.rows, self.cols
        if r < 2 or c < 2 or r % 2 or c % 2:
            return ()
        i, j = r // 2, c // 2
        if self.h[i, j - 1] or self.h[i, j] or self.v[i - 1, j] or self.v[i, j]:
            return ()
        return ((i - 1, j - 1), (i - 1, j), (i, j - 1), (i, j))

    def goal_cells(self) -> tuple[tuple[int, int], ...]:
        """``goals``, or the classic centre, or the top-right cell."""
        return self.goals or self.classic_centre() or ((0, self.cols - 1),)

    def neighbours(self, cell: tuple[int, int]):
        """Open neighbours of ``cell`` as (cell, heading [rad]) in the order E, N, W, S."""
        i, j = cell
        for di, dj, heading in _MOVES:
            if di == -1 and self.h[i, j] or di == 1 and self.h[i + 1, j]:
                continue
            if dj == -1 and self.v[i, j] or dj == 1 and self.v[i, j + 1]:
                continue
            ni, nj = i + di, j + dj
            if 0 <= ni < self.rows and 0 <= nj < self.cols:
                yield (ni, nj), heading


def solve(maze: Maze, start: tuple[int, int], goals) -> list[tuple[int, int]] | None:
    """Shortest cell path (BFS, neighbours in the order E, N, W, S) from ``start`` to the nearest
    of ``goals``; None if no goal is reachable."""
    goals = set(goals)
    prev: dict[tuple[int, int], tuple[int, int] | None] = {start: None}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if cell in goals:
            path = [cell]
            while prev[path[-1]] is not None:
                path.append(prev[path[-1]])
            return path[::-1]
        for nxt, _ in maze.neighbours(cell):
            if nxt not in prev:
                prev[nxt] = cell
                queue.append(nxt)
    return None


# --- text ----------------------------------------------------------------------------------------


def maze_to_text(maze: Maze) -> str:
    """The maze in the micromouse text format, with ``S`` and ``G`` marks when set."""
    marks = {}
    if maze.start is not None:
        marks[maze.start] = " S "
    for g in maze.goals:
        marks[g] = " G "
    lines = []
    for i in range(maze.rows + 1):
        lines.append("o" + "o".join("---" if w else "   " for w in maze.h[i]) + "o")
        if i < maze.rows:
            row = ""
            for j in range(maze.cols):
                row += ("|" if maze.v[i, j] else " ") + marks.get((i, j), "   ")
            lines.append(row + ("|" if maze.v[i, maze.cols] else " "))
    return "\n".join(lines) + "\n"


def parse_maze(text: str, path: str | Path | None = None) -> Maze:
    """The Maze of a micromouse text; blank lines before and after are skipped.

    Raises:
        WorldFormatError: a line that is not a wall or cell line of the expected width, a character
            other than posts, ``---``, ``|``, spaces, ``S`` and ``G``, an open outer wall, or more
            than one ``S``; each naming its line.
    """
    raw = text.splitlines()
    first = next((k for k, s in enumerate(raw) if s.strip()), None)
    if first is None:
        raise WorldFormatError(path, 1, "empty maze: expected lines of 'o---o' posts and walls")
    last = max(k for k, s in enumerate(raw) if s.strip())
    body = [s.rstrip() for s in raw[first:last + 1]]

    def err(k: int, what: str) -> WorldFormatError:
        return WorldFormatError(path, first + k + 1, what)

    width = len(body[0])
    if width < 5 or (width - 1) % 4 or body[0][0] not in POSTS:
        raise err(0, "expected a wall line like 'o---o---o' (posts every 4 characters)")
    if len(body) < 3 or len(body) % 2 == 0:
        raise err(len(body) - 1, f"expected an odd number of lines (a wall line, then a cell line "
                                 f"and a wall line per row), got {len(body)}")
    cols, rows = (width - 1) // 4, (len(body) - 1) // 2
    h = np.zeros((rows + 1, cols), dtype=bool)
    v = np.zeros((rows, cols + 1), dtype=bool)
    start, goals = None, []
    for k, s in enumerate(body):
        if len(s) > width:
            raise err(k, f"line is {len(s)} characters long, expected at most {width} "
                         f"({cols} cells as in the first line)")
        s = s.ljust(width)
        i = k // 2
        if k % 2 == 0:
            for j in range(cols + 1):
                if s[4 * j] not in POSTS + " ":
                    raise err(k, f"column {4 * j + 1}: expected a post 'o', got {s[4 * j]!r}")
            for j in range(cols):
                seg = s[4 * j + 1:4 * j + 4]
                if seg not in ("---", "   "):
                    raise err(k, f"column {4 * j + 2}: expected '---' (wall) or three spaces "
                                 f"between posts, got {seg!r}")
                h[i, j] = seg == "---"
        else:
            for j in range(cols + 1):
                ch = s[4 * j]
                if ch not in "| ":
                    raise err(k, f"column {4 * j + 1}: expected '|' (wall) or a space, got {ch!r}")
                v[i, j] = ch == "|"
            for j in range(cols):
                mark = s[4 * j + 1:4 * j + 4].strip().upper()
                if mark == "S":
                    if start is not None:
                        raise err(k, "a second start 'S': expected one at most")
                    start = (i, j)
                elif mark == "G":
                    goals.append((i, j))
                elif mark:
                    raise err(k, f"column {4 * j + 2}: expected 'S', 'G' or spaces in a cell, "
                                 f"got {s[4 * j + 1:4 * j + 4]!r}")
    for i in (0, rows):
        if not h[i].all():
            j = int(np.argmin(h[i]))
            raise err(2 * i, f"the outer wall is open at column {4 * j + 2}: expected '---'")
    for j in (0, cols):
        if not v[:, j].all():
            i = int(np.argmin(v[:, j]))
            raise err(2 * i + 1, f"the outer wall is open at column {4 * j + 1}: expected '|'")
    return Maze(h, v, start, tuple(goals))


def parse_maze_text(
    text: str,
    cell: float = DEFAULT_CELL,
    wall: float = DEFAULT_WALL,
    path: str | Path | None = None,
    robot: RobotParams | None = None,
    name: str | None = None,
) -> World:
    """A World from a micromouse maze text: walls as blocks, start in the ``S`` cell (default the
    bottom-left) facing its first move, goal the ``G`` cells (default the classic centre, else the
    top-right cell) and the BFS solution route (see ``maze_to_world``).

    Args:
        text: the maze text.
        cell: cell pitch [m]. wall: wall thickness [m].
        path: the file, for errors and the world's name and source.
        robot: robot parameters (default ``default_robot()``).
        name: world name (default the file stem, else "maze").
    """
    maze = parse_maze(text, path)
    if name is None:
        name = Path(path).stem if path is not None else "maze"
    return maze_to_world(
        maze, cell, wall, robot=robot, name=name, path=path, first_line=_first(text)
    )


def _first(text: str) -> int:
    lines = text.splitlines()
    return next((k for k, s in enumerate(lines) if s.strip()), 0) + 1


# --- world ---------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=8192)  # a maze repeats few coordinates; round() is slow
def _r(x: float) -> float:
    """Coordinates rounded to 1e-9 m so that written XML reads back to the same floats."""
    return round(float(x), 9) + 0.0


def maze_blocks(maze: Maze, cell: float = DEFAULT_CELL, wall: float = DEFAULT_WALL,
                height: float = DEFAULT_HEIGHT) -> tuple[Block, ...]:
    """Blocks of the maze walls: one per straight run of walls, from post to post [m]."""
    if not (cell > 0 and wall > 0 and wall < cell):
        raise ValueError(f"need 0 < wall < cell, got cell={cell} wall={wall}")
    rows, half = maze.rows, wall / 2
    boxes = []
    for i in range(rows + 1):  # horizontal runs along post row i
        j = 0
        while j < maze.cols:
            if maze.h[i, j]:
                j0 = j
                while j < maze.cols and maze.h[i, j]:
                    j += 1
                y = (rows - i) * cell
                boxes.append((j0 * cell - half, y - half, j * cell + half, y + half))
            else:
                j += 1
    for j in range(maze.cols + 1):  # vertical runs along post column j
        i = 0
        while i < rows:
            if maze.v[i, j]:
                i0 = i
                while i < rows and maze.v[i, j]:
                    i += 1
                x = j * cell
                y0, y1 = (rows - i) * cell - half, (rows - i0) * cell + half
                boxes.append((x - half, y0, x + half, y1))
            else:
                i += 1
    out = []
    for x0, y0, x1, y1 in boxes:
        x0, y0, x1, y1 = map(_r, (x0, y0, x1, y1))
        out.append(Block(cx=_r((x0 + x1) / 2), cy=_r((y0 + y1) / 2), sx=_r(x1 - x0),
                         sy=_r(y1 - y0), cz=_r(height / 2), sz=_r(height)))
    return tuple(out)


def cell_centre(maze: Maze, cell_ij: tuple[int, int], cell: float = DEFAULT_CELL) -> np.ndarray:
    """World position [m] of the centre of cell (row, col)."""
    i, j = cell_ij
    return np.array([_r((j + 0.5) * cell), _r((maze.rows - i - 0.5) * cell)])


def maze_to_world(
    maze: Maze,
    cell: float = DEFAULT_CELL,
    wall: float = DEFAULT_WALL,
    robot: RobotParams | None = None,
    name: str = "maze",
    path: str | Path | None = None,
    first_line: int = 1,
) -> World:
    """The World of a maze: blocks (``maze_blocks``), start at the centre of the start cell facing
    the first move of the solution, goal at the centre of the goal cells (the middle of the classic
    2 x 2 centre), and the route: the BFS solution's cell centres where the path turns, then the
    last cell and the goal.

    Raises:
        WorldFormatError: no goal reachable from the start, or the robot does not fit the cells.
    """
    robot = default_robot() if robot is None else robot
    start = maze.start_cell()
    goals = maze.goal_cells()
    path_cells = solve(maze, start, goals)

    def line_of(ij: tuple[int, int]) -> int:  # the text line of a cell
        return first_line + 2 * ij[0] + 1

    if path_cells is None:
        raise WorldFormatError(path, line_of(goals[0]), f"goal cell {goals[0]} cannot be reached "
                                                        f"from the start cell {start}")
    blocks = maze_blocks(maze, cell, wall)
    centres = [cell_centre(maze, c, cell) for c in path_cells]
    goal = np.mean([cell_centre(maze, g, cell) for g in goals], axis=0)
    goal = np.array([_r(goal[0]), _r(goal[1])])
    boxes = np.array([(b.xmin, b.ymin, b.xmax, b.ymax) for b in blocks])
    if float(box_clearance(goal, boxes)) < robot.body_radius:
        goal = centres[-1]
    heading = 0.0
    route: list[np.ndarray] = []
    if len(path_cells) > 1:
        heading = _heading(path_cells[0], path_cells[1])
        for k in range(1, len(path_cells) - 1):
            a, b, c = path_cells[k - 1], path_cells[k], path_cells[k + 1]
            if _heading(a, b) != _heading(b, c):
                route.append(centres[k])
        route.append(centres[-1])
    if not np.array_equal(goal, centres[-1]):
        route.append(goal)

    s = centres[0]
    if not _points_clear([s, *route], boxes, robot.body_radius):
        for p, what in [(s, "start pose")] + [(p, "waypoint") for p in route]:
            # only a cell too small for the robot body can fail here
            check_point(path, line_of(start), p, what, robot.body_radius, boxes)
    return World(
        name=name,
        blocks=blocks,
        walls=walls_from_blocks(boxes),  # the blocks' (xmin, ymin, xmax, ymax), as computed there
        robot=robot,
        start=np.array([s[0], s[1], heading]),
        route=np.array(route, dtype=np.float64).reshape(-1, 2),
        goal=goal,
        source=None if path is None else Path(path),
    )


def _heading(a: tuple[int, int], b: tuple[int, int]) -> float:
    di, dj = b[0] - a[0], b[1] - a[1]
    for mi, mj, heading in _MOVES:
        if (di, dj) == (mi, mj):
            return heading
    raise ValueError(f"cells {a} and {b} are not neighbours")


def _points_clear(points: list[np.ndarray], boxes: np.ndarray, radius: float) -> bool:
    """Whether every point passes ``world.check_point`` (the same tests, all points at once;
    when one fails the caller runs check_point point by point for its error)."""
    p = np.array([(float(q[0]), float(q[1])) for q in points])
    x, y = p[:, 0:1], p[:, 1:2]
    inside = ((boxes[:, 0].min() < x) & (x < boxes[:, 2].max()) & (boxes[:, 1].min() < y)
              & (y < boxes[:, 3].max()))
    clearance = box_clearance(p, boxes)
    return bool(np.all(inside) and np.all(clearance >= radius - 1e-12))


# --- generator -----------------------------------------------------------------------------------


def random_maze(rng: np.random.Generator, rows: int, cols: int, loops: float = 0.0) -> Maze:
    """A perfect maze by the recursive backtracker (iterative, from the bottom-left cell), then
    ``round(loops * n)`` of its n remaining inner walls removed at random to open loops.

    Args:
        rng: the only source of randomness.
        rows, cols: maze size in cells (>= 1).
        loops: fraction in [0, 1] of the inner walls to remove after carving.
    """
    if rows < 1 or cols < 1:
        raise ValueError(f"need rows, cols >= 1, got {rows} x {cols}")
    if not 0.0 <= loops <= 1.0:
        raise ValueError(f"loops must be in [0, 1], got {loops}")
    h = np.ones((rows + 1, cols), dtype=bool)
    v = np.ones((rows, cols + 1), dtype=bool)
    start = (rows - 1, 0)
    seen = np.zeros((rows, cols), dtype=bool)
    seen[start] = True
    stack = [start]
    while stack:
        i, j = stack[-1]
        options = [(i + di, j + dj) for di, dj, _ in _MOVES
                   if 0 <= i + di < rows and 0 <= j + dj < cols and not seen[i + di, j + dj]]
        if not options:
            stack.pop()
            continue
        ni, nj = options[int(rng.integers(len(options)))]
        if ni != i:
            h[max(i, ni), j] = False
        else:
            v[i, max(j, nj)] = False
        seen[ni, nj] = True
        stack.append((ni, nj))
    if loops > 0:
        inner = [("h", i, j) for i in range(1, rows) for j in range(cols) if h[i, j]]
        inner += [("v", i, j) for i in range(rows) for j in range(1, cols) if v[i, j]]
        k = round(loops * len(inner))
        for idx in rng.choice(len(inner), size=k, replace=False) if k else ():
            kind, i, j = inner[int(idx)]
            (h if kind == "h" else v)[i, j] = False
    return Maze(h, v, start=start, goals=((0, cols - 1),))


def size_range(value: int | tuple[int, int] | list[int], name: str = "size") -> tuple[int, int]:
    """An inclusive range of maze sizes in cells, ``(lo, hi)`` with ``1 <= lo <= hi``; an int
    ``n`` is the range ``(n, n)``.

    Raises:
        ValueError: not an int or a pair of ints, or out of order.
    """
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        lo = hi = int(value)
    else:
        try:
            lo, hi = (int(v) for v in value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be an int or a (lo, hi) pair of ints, "
                             f"got {value!r}") from None
    if not 1 <= lo <= hi:
        raise ValueError(f"{name} range must satisfy 1 <= lo <= hi, got {(lo, hi)}")
    return lo, hi


def draw_start_goal(rng: np.random.Generator, maze: Maze) -> Maze:
    """The maze with a start cell and a different goal cell drawn uniformly (a 1 x 1 maze keeps
    its one cell for both)."""
    n = maze.rows * maze.cols
    k = rng.choice(n, size=min(2, n), replace=False)
    start = divmod(int(k[0]), maze.cols)
    goal = divmod(int(k[-1]), maze.cols)
    return Maze(maze.h, maze.v, start=start, goals=(goal,))


def generate_maze(
    rng: np.random.Generator,
    rows: int,
    cols: int,
    cell: float = DEFAULT_CELL,
    wall: float = DEFAULT_WALL,
    loops: float = 0.0,
    robot: RobotParams | None = None,
    name: str | None = None,
    random_cells: bool = False,
) -> World:
    """A seeded random maze world: ``random_maze`` walls, start at the centre of the bottom-left
    cell facing its open corridor, goal the top-right cell, and the BFS solution as the route.

    Args:
        rng: the only source of randomness.
        rows, cols: size in cells. cell: cell pitch [m]. wall: wall thickness [m].
        loops: fraction of inner walls removed after carving (0 = a perfect maze).
        robot: robot parameters (default ``default_robot()``).
        name: world name (default ``maze_{rows}x{cols}``).
        random_cells: draw the start and goal cells uniformly (different cells) instead of the
            bottom-left and top-right ones; the start still faces the route's first move.
    """
    maze = random_maze(rng, rows, cols, loops)
    if random_cells:
        maze = draw_start_goal(rng, maze)
    return maze_to_world(maze, cell, wall, robot=robot, name=name or f"maze_{rows}x{cols}")

