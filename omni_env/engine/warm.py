"""Compile the engine's kernels for a robot layout ahead of use: ``python -m omni_env.engine.warm``.

numba compiles each kernel once per robot layout (the record dtypes of ``engine.schema``: the
IR sensor and pair counts) and caches it on disk, beside the code (or in numba's user cache
where that is read-only). ``make install`` runs this for the paper's robot and for the layout
every other robot of up to 8 sensors shares (``engine.schema.capacity``), so the first
``gym.make`` of a fresh install loads the kernels instead of compiling them (about a minute on
two cores). Any robot file can be warmed the same way::

    python -m omni_env.engine.warm                   # the paper's robot and the shared layout
    python -m omni_env.engine.warm my_robot.xml ...  # other layouts
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from ..model.task import TaskParams
from ..robot import RobotParams, default_robot
from .core import SimCore

__all__ = ["warm"]


def warm(robot: RobotParams | None = None) -> float:
    """Compile (or load) every kernel a simulated env runs for ``robot``'s layout; returns the
    seconds it took."""
    from ..maze import generate_maze

    robot = robot or default_robot()
    start = time.perf_counter()
    world = generate_maze(np.random.default_rng(0), 2, 2, robot=robot)
    core = SimCore(2, robot, TaskParams())
    core.set_walls(world.walls)
    rows = np.arange(2)
    core.set_routes(rows, [np.asarray(world.route, dtype=np.float64)] * 2)
    rng = np.random.default_rng(1)
    core.reset_rows(rows, np.tile(world.start, (2, 1)), rng)  # the reset kernel
    core.outputs()  # the copy kernel (the vector env's info after a reset)
    core.step(np.zeros((2, 3)), rng, rng, gather=True)  # the period kernel
    return time.perf_counter() - start


def shared_layout_robot() -> RobotParams:
    """A robot in the layout every robot other than the paper's shares (engine.schema.capacity):
    the default robot's first two pairs."""
    robot = default_robot()
    return dataclasses.replace(robot, name="omni3-two-pairs", sensors=robot.sensors[:4],
                               pairs=robot.pairs[:2])


def main(argv: list[str] | None = None) -> int:
    from ..robot_xml import load_robot

    paths = sys.argv[1:] if argv is None else argv
    robots = [load_robot(p) for p in paths] or [default_robot(), shared_layout_robot()]
    for robot in robots:
        seconds = warm(robot)
        print(f"omni-nav: engine kernels ready for robot {robot.name!r} "
              f"({robot.n_sensors} IR sensors, {len(robot.pairs)} pairs) in {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
