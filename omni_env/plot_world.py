"""Matplotlib drawing of a world: blocks, merged map lines with their visible side, start, route.

Used by ``omni-nav show`` and by every figure that puts something over a world. Drawing only: no
physics module imports this.
"""

from __future__ import annotations

import math

import numpy as np

from .wallmap import HORIZONTAL
from .world import World

__all__ = ["draw_world", "route_length"]

BLOCK_COLOR = "#9a9a9a"
LINE_COLOR = "#1f4e9c"
ROUTE_COLOR = "#d62728"


def route_length(world: World) -> float:
    """Length [m] of the polyline from the start position through the route's waypoints."""
    if len(world.route) == 0:
        return 0.0
    pts = np.vstack([world.start[:2], world.route])
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))


def draw_world(ax, world: World, show_lines: bool = True, show_route: bool = True,
               tick: float = 0.03) -> None:
    """Draw ``world`` on the matplotlib axes ``ax`` (world frame, metres, equal aspect).

    Blocks are grey rectangles (in their own colour when they have one); map lines are drawn over
    them with a short tick at the middle of each line pointing to the side it is visible from; the
    start pose is an arrow, the route a dashed polyline with numbered waypoints, the goal a star.

    Args:
        ax: a matplotlib Axes.
        world: the world.
        show_lines: draw the merged map lines and their visibility ticks.
        show_route: draw the route and the goal.
        tick: length of the visibility ticks [m].
    """
    from matplotlib.patches import FancyArrow, Rectangle

    for b in world.blocks:
        color = BLOCK_COLOR if b.color is None else tuple(c / 255 for c in b.color)
        ax.add_patch(Rectangle((b.xmin, b.ymin), b.sx, b.sy, facecolor=color, edgecolor="none",
                               alpha=0.6, zorder=1))
    if show_lines and len(world.walls):
        seg = world.walls.segments()
        ax.plot(seg[:, :, 0].T, seg[:, :, 1].T, color=LINE_COLOR, lw=1.2, zorder=2)
        axis, c, lo, hi = world.walls.lines.T
        mid = (lo + hi) / 2
        # visible from low (VFB2T / VFL2R): seen from the -y / -x side, so the tick points there
        sign = np.where(world.walls.visible_from_low, -1.0, 1.0)
        h = axis == HORIZONTAL
        x0, y0 = np.where(h, mid, c), np.where(h, c, mid)
        x1, y1 = x0 + np.where(h, 0.0, sign * tick), y0 + np.where(h, sign * tick, 0.0)
        ax.plot(np.stack([x0, x1]), np.stack([y0, y1]), color=LINE_COLOR, lw=1.0, zorder=2)
        ax.plot([], [], color=LINE_COLOR, lw=1.2, label=f"map lines ({len(world.walls)}), "
                                                         f"tick = visible side")
    x, y, th = world.start
    size = 0.6 * world.robot.body_radius
    ax.add_patch(FancyArrow(x, y, size * math.cos(th), size * math.sin(th), width=0.02,
                            head_width=0.06, head_length=0.05, color="#2ca02c", zorder=4,
                            length_includes_head=True))
    ax.add_patch(plt_circle(x, y, world.robot.body_radius))
    ax.plot([], [], color="#2ca02c", lw=3, label="start pose")
    if show_route:
        if len(world.route):
            pts = np.vstack([world.start[:2], world.route])
            ax.plot(pts[:, 0], pts[:, 1], "--", color=ROUTE_COLOR, lw=1.2, zorder=3,
                    label=f"route ({route_length(world):.2f} m)")
            ax.plot(world.route[:, 0], world.route[:, 1], "o", color=ROUTE_COLOR, ms=4, zorder=3)
            for k, (wx, wy) in enumerate(world.route):
                ax.annotate(str(k + 1), (wx, wy), textcoords="offset points", xytext=(4, 4),
                            fontsize=7, color=ROUTE_COLOR)
        if world.goal is not None:
            ax.plot(*world.goal, "*", color="#ff7f0e", ms=14, zorder=5, label="goal")
    x0, y0, x1, y1 = world.bounds
    pad = 0.05
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(world.name)


def plt_circle(x: float, y: float, r: float):
    """The robot body outline at (x, y) with radius r [m]."""
    from matplotlib.patches import Circle

    return Circle((x, y), r, fill=False, edgecolor="#2ca02c", lw=1.0, zorder=4)
