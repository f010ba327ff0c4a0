"""Expected IR readings from the prior pose (paper section IV.C, eq. 6-8).

Each sensor is put into the world frame from the pose estimate (mount offset rotated by the heading,
plus the position; beam angle = mount angle + heading) and cast against the map with the simulator's
own ray caster (:mod:`omni_env.model.geometry`, one copy): the lowest positive distance over the visible
lines gives the expected distance and the expected wall.
"""

from __future__ import annotations

import numpy as np

from .geometry import Walls, cast_rays, sensor_rays

__all__ = ["expected_readings"]


def expected_readings(
    pose: np.ndarray, mounts: np.ndarray, walls: Walls, max_range: float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """Expected distance and wall per sensor.

    Args:
        pose: (..., 3) prior pose (x, y, theta), world frame [m, m, rad].
        mounts: (n, 3) sensor mounts (x, y, angle), robot frame [m, m, rad].
        walls: the map (a WallMap, or a WallBatch with a leading env dimension on ``pose``).
        max_range: farther hits count as none [m].

    Returns:
        ``(dist (..., n) [m], line (..., n) int64)``; ``inf`` / ``-1`` where no wall is expected.
    """
    origins, angles = sensor_rays(pose, mounts)  # section IV.C: offset, rotate, add the angle
    return cast_rays(origins, angles, walls, max_range=max_range)  # eq. 6-8
