"""``omni-nav demo --out out``: load the paper's maze, print its summary, draw it.

    omni-nav demo --out out      # prints blocks / merged wall lines / route length,
                                 # writes out/paper_maze.png
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro

ROOT = Path(__file__).resolve().parent.parent

__all__ = ["Args", "main"]


@dataclass
class Args:
    """Options of ``omni-nav demo``."""

    out: Path = Path("out")
    """output directory"""
    world: Path = ROOT / "worlds" / "paper_maze.xml"
    """world to show"""


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav demo")
    from omni_env.world_xml import load_world
    from scripts.show import draw, summary

    world = load_world(args.world)
    print(summary(world))
    png = draw(world, Path(args.out) / f"{world.name}.png")
    print(f"wrote {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
