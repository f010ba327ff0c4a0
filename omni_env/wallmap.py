"""The robot's map: horizontal and vertical wall lines (paper section IV.B).

A horizontal line is ``(y, xmin, xmax, VFB2T)``: visible from bottom to top means a beam travelling
in +y hits it (it is the bottom face of a block). A vertical line is ``(x, ymin, ymax, VFL2R)``: a
beam travelling in +x hits it (the left face of a block). Both kinds live in one array so a ray cast
is one vectorized pass; line indices are rows of ``lines``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["HORIZONTAL", "VERTICAL", "WallMap"]

HORIZONTAL = 0  # y = c, x in [lo, hi]
VERTICAL = 1  # x = c, y in [lo, hi]


@dataclass(frozen=True, eq=False)
class WallMap:
    """Wall lines in the world frame [m].

    Attributes:
        lines: (N, 4) float64 rows ``(axis, c, lo, hi)``; axis is HORIZONTAL or VERTICAL, c the
            constant coordinate, [lo, hi] the extent along the line.
        visible_from_low: (N,) bool; VFB2T for horizontal lines, VFL2R for vertical lines: the line
            is hit only by beams travelling towards increasing y (resp. x).
    """

    lines: np.ndarray
    visible_from_low: np.ndarray

    def __post_init__(self) -> None:
        lines = np.asarray(self.lines, dtype=np.float64).reshape(-1, 4)
        vis = np.asarray(self.visible_from_low, dtype=bool).reshape(-1)
        if len(vis) != len(lines):
            raise ValueError(f"{len(lines)} lines but {len(vis)} visibility flags")
        lines.setflags(write=False)
        vis.setflags(write=False)
        object.__setattr__(self, "lines", lines)
        object.__setattr__(self, "visible_from_low", vis)

    def __len__(self) -> int:
        return len(self.lines)

    @property
    def horizontal(self) -> np.ndarray:
        """(n, 4) rows ``(y, xmin, xmax, VFB2T)`` as in section IV.B."""
        m = self.lines[:, 0] == HORIZONTAL
        return np.column_stack([self.lines[m, 1:], self.visible_from_low[m]])

    @property
    def vertical(self) -> np.ndarray:
        """(n, 4) rows ``(x, ymin, ymax, VFL2R)`` as in section IV.B."""
        m = self.lines[:, 0] == VERTICAL
        return np.column_stack([self.lines[m, 1:], self.visible_from_low[m]])

    def segments(self) -> np.ndarray:
        """(N, 2, 2) segment end points ``[[x0, y0], [x1, y1]]`` [m]."""
        axis, c, lo, hi = self.lines.T
        h = axis == HORIZONTAL
        x0 = np.where(h, lo, c)
        y0 = np.where(h, c, lo)
        x1 = np.where(h, hi, c)
        y1 = np.where(h, c, hi)
        return np.stack([np.stack([x0, y0], -1), np.stack([x1, y1], -1)], 1)

    @classmethod
    def from_rows(
        cls, horizontal: np.ndarray | list = (), vertical: np.ndarray | list = ()
    ) -> "WallMap":
        """Build from section IV.B rows: horizontal ``(y, xmin, xmax, VFB2T)``, vertical
        ``(x, ymin, ymax, VFL2R)``."""
        h = np.asarray(horizontal, dtype=np.float64).reshape(-1, 4)
        v = np.asarray(vertical, dtype=np.float64).reshape(-1, 4)
        lines = np.vstack(
            [
                np.column_stack([np.full(len(h), HORIZONTAL), h[:, :3]]),
                np.column_stack([np.full(len(v), VERTICAL), v[:, :3]]),
            ]
        )
        vis = np.concatenate([h[:, 3] != 0, v[:, 3] != 0])
        return cls(lines, vis)
