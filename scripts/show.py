"""``omni-nav show WORLD -o picture.png``: load any world, print a summary and draw it.

    omni-nav show worlds/paper_maze.xml -o out/paper_maze.png
    omni-nav show mazes/classic_6x6.txt -o out/classic.png   # a shipped world, from any folder

WORLD is a scene XML file or a micromouse maze text (``.txt``/``.maze``), or the name of a
shipped world (``paper_maze.xml``; a path that exists wins). The picture shows the
blocks, the merged map lines with a tick on their visible side, the start pose, the route and the
goal (``omni_env.plot_world.draw_world``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

__all__ = ["Args", "main", "summary"]


@dataclass
class Args:
    """Options of ``omni-nav show``."""

    world: tyro.conf.Positional[Path]
    """world file (scene XML or micromouse maze text) or a shipped world's name"""
    output: Annotated[Path | None, tyro.conf.arg(aliases=("-o",))] = None
    """picture to write (PNG); none: only print the summary"""
    lines: bool = True
    """draw the merged map lines (--no-lines leaves them out)"""
    dpi: int = 150
    """resolution of the picture [dots per inch]"""


def summary(world) -> str:
    """One paragraph about a world: blocks, map lines, start, route, goal."""
    from omni_env.plot_world import route_length

    x0, y0, x1, y1 = world.bounds
    n_h = int((world.walls.lines[:, 0] == 0).sum())
    lines = [
        f"world {world.name!r} ({world.source})",
        f"  blocks: {len(world.blocks)}, arena x [{x0:.3f}, {x1:.3f}] m, y [{y0:.3f}, {y1:.3f}] m",
        (f"  merged wall lines: {len(world.walls)} ({n_h} horizontal, "
         f"{len(world.walls) - n_h} vertical)"),
        (f"  start pose: x {world.start[0]:.3f} m, y {world.start[1]:.3f} m, "
         f"theta {world.start[2]:.4f} rad"),
        f"  route: {len(world.route)} waypoints, {route_length(world):.3f} m from the start",
        "  goal: " + ("none" if world.goal is None
                      else f"({world.goal[0]:.3f}, {world.goal[1]:.3f}) m"),
        (f"  robot: {world.robot.name}, body radius {world.robot.body_radius} m, "
         f"{world.robot.n_sensors} IR sensors"),
    ]
    return "\n".join(lines)


def draw(world, output: Path, show_lines: bool = True, dpi: int = 150) -> Path:
    """Draw ``world`` into the PNG ``output``; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omni_env.plot_world import draw_world

    x0, y0, x1, y1 = world.bounds
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    fig, ax = plt.subplots(figsize=(7.0, max(3.0, min(9.0, 7.0 * aspect)) + 0.6))
    draw_world(ax, world, show_lines=show_lines)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return output


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav show")
    from omni_env.world_xml import load_world

    from .cli import check_world

    world = load_world(check_world(args.world))  # a format error: one line (scripts.cli)
    print(summary(world))
    if args.output is not None:
        print(f"wrote {draw(world, args.output, args.lines, args.dpi)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
