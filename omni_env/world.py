"""World: the blocks of a scene, the wall map derived from them, the robot, start pose and task.

Built by ``omni_env.world_xml.load_world`` (XML in SimTwo's style, or micromouse maze text) and by
the maze generator (``omni_env.maze``). All coordinates in the world frame [m, rad].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import WorldFormatError
from .model.geometry import box_clearance
from .robot import RobotParams, default_robot
from .wallmap import WallMap

__all__ = ["Block", "World", "check_point"]


@dataclass(frozen=True)
class Block:
    """An axis-aligned cuboid: centre (cx, cy, cz) and full size (sx, sy, sz) after its rotation
    about z (a multiple of 90 degrees) has been applied [m]."""

    cx: float
    cy: float
    sx: float
    sy: float
    cz: float = 0.075
    sz: float = 0.15
    color: tuple[int, int, int] | None = None
    id: str | None = None
    line: int | None = None  # source line in the world file, for error messages

    @property
    def xmin(self) -> float:
        return self.cx - self.sx / 2

    @property
    def xmax(self) -> float:
        return self.cx + self.sx / 2

    @property
    def ymin(self) -> float:
        return self.cy - self.sy / 2

    @property
    def ymax(self) -> float:
        return self.cy + self.sy / 2


@dataclass(frozen=True, eq=False)
class World:
    """A scene ready to simulate and localize in.

    Attributes:
        name: scene name.
        blocks: the obstacles.
        walls: the map lines derived from the blocks (section IV.B).
        robot: robot parameters.
        start: (3,) start pose (x, y, theta) [m, m, rad].
        route: (n, 2) waypoints in order [m]; may be empty when only a goal is given.
        goal: (2,) goal position [m] or None.
        source: the file the world came from, if any.
    """

    name: str
    blocks: tuple[Block, ...]
    walls: WallMap
    robot: RobotParams = field(default_factory=default_robot)
    start: np.ndarray = field(default_factory=lambda: np.zeros(3))
    route: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    goal: np.ndarray | None = None
    source: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", np.asarray(self.start, dtype=np.float64).reshape(3))
        object.__setattr__(self, "route", np.asarray(self.route, dtype=np.float64).reshape(-1, 2))
        if self.goal is not None:
            object.__setattr__(self, "goal", np.asarray(self.goal, dtype=np.float64).reshape(2))

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of all blocks [m]."""
        if not self.blocks:
            return (0.0, 0.0, 0.0, 0.0)
        return (
            min(b.xmin for b in self.blocks),
            min(b.ymin for b in self.blocks),
            max(b.xmax for b in self.blocks),
            max(b.ymax for b in self.blocks),
        )

    def block_array(self) -> np.ndarray:
        """(n, 4) array of (xmin, ymin, xmax, ymax) per block [m]."""
        return np.array(
            [(b.xmin, b.ymin, b.xmax, b.ymax) for b in self.blocks], dtype=np.float64
        ).reshape(-1, 4)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance [m] from each point (..., 2) to the nearest block (0 inside a block)."""
        return box_clearance(points, self.block_array())

    def with_task(
        self, start: np.ndarray | None = None, route: np.ndarray | None = None
    ) -> World:
        """A copy with another start pose and/or route."""
        return World(
            self.name,
            self.blocks,
            self.walls,
            self.robot,
            self.start if start is None else start,
            self.route if route is None else route,
            self.goal,
            self.source,
        )


def check_point(
    path: Path | None,
    line: int | None,
    xy: tuple[float, float],
    what: str,
    radius: float,
    boxes: np.ndarray,
) -> None:
    """Raise WorldFormatError if ``xy`` lies outside the blocks' bounding box, or closer than
    ``radius`` [m] to a block (``boxes`` rows ``(xmin, ymin, xmax, ymax)``)."""
    x, y = float(xy[0]), float(xy[1])
    x0, y0 = boxes[:, 0].min(), boxes[:, 1].min()
    x1, y1 = boxes[:, 2].max(), boxes[:, 3].max()
    if not (x0 < x < x1 and y0 < y < y1):
        raise WorldFormatError(
            path, line, f"{what} ({x:g}, {y:g}) is outside the arena: the blocks span "
                        f"x in [{x0:g}, {x1:g}], y in [{y0:g}, {y1:g}]"
        )
    clearance = float(box_clearance((x, y), boxes))
    if clearance < radius - 1e-12:
        raise WorldFormatError(
            path, line, f"{what} ({x:g}, {y:g}) is inside a wall: {clearance:.3f} m from the "
                        f"nearest block, expected at least the robot body radius {radius:g} m"
        )
