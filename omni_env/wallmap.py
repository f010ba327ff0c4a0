"""The robot's map: horizontal and vertical wall lines (paper section IV.B).

A horizontal line is ``(y, xmin, xmax, VFB2T)``: visible from bottom to top means a beam travelling
in +y hits it (it is the bottom face of a block). A vertical line is ``(x, ymin, ymax, VFL2R)``: a
beam travelling in +x hits it (the left face of a block). Both kinds live in one array so a ray cast
is one vectorized pass; line indices are rows of ``lines``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["HORIZONTAL", "VERTICAL", "WallMap", "walls_from_blocks"]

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


# --- map from blocks (section IV.B) -------------------------------------------------------------

TOL = 1e-9  # [m] coordinates closer than this are the same


def walls_from_blocks(blocks) -> WallMap:
    """The robot's map from axis-aligned blocks (paper section IV.B).

    Every block face becomes a line: the bottom face (y = ymin) a horizontal line with VFB2T set,
    the top face one without; the left face (x = xmin) a vertical line with VFL2R set, the right
    face one without. The part of a face that another block covers on its outer side (the face is
    inside that block, or touches it) is removed by interval subtraction, and collinear segments
    with the same visibility that overlap or touch are merged into one line, so a long wall built
    of several blocks is one line. Coordinates within ``TOL`` (1e-9 m) count as equal.

    Args:
        blocks: a sequence of objects with ``xmin, xmax, ymin, ymax`` [m] (``world.Block``), or an
            (n, 4) array of rows ``(xmin, ymin, xmax, ymax)`` [m].

    Returns:
        A WallMap with lines sorted by (axis, visibility, c, lo).
    """
    b = _block_boxes(blocks)
    rows: list[tuple[int, bool, float, float, float]] = []  # (axis, vis, c, lo, hi)
    for i in range(len(b)):
        x0, y0, x1, y1 = b[i]
        others = np.delete(b, i, axis=0)
        # (axis, visible_from_low, c, lo, hi, outward sign): bottom, top, left, right faces
        for axis, vis, c, lo, hi, sign in (
            (HORIZONTAL, True, y0, x0, x1, -1.0),
            (HORIZONTAL, False, y1, x0, x1, +1.0),
            (VERTICAL, True, x0, y0, y1, -1.0),
            (VERTICAL, False, x1, y0, y1, +1.0),
        ):
            for lo_, hi_ in _visible_parts(others, axis, c, lo, hi, sign):
                rows.append((axis, vis, c, lo_, hi_))
    merged = _merge(rows)
    if not merged:
        return WallMap(np.zeros((0, 4)), np.zeros(0, dtype=bool))
    lines = np.array([(axis, c, lo, hi) for axis, _, c, lo, hi in merged], dtype=np.float64)
    vis = np.array([v for _, v, _, _, _ in merged], dtype=bool)
    return WallMap(lines, vis)


def _block_boxes(blocks) -> np.ndarray:
    if isinstance(blocks, np.ndarray):
        b = np.asarray(blocks, dtype=np.float64).reshape(-1, 4)
    else:
        b = np.array(
            [(k.xmin, k.ymin, k.xmax, k.ymax) for k in blocks], dtype=np.float64
        ).reshape(-1, 4)
    if not np.all(np.isfinite(b)):
        raise ValueError("block coordinates must be finite")
    if np.any(b[:, 2] - b[:, 0] <= TOL) or np.any(b[:, 3] - b[:, 1] <= TOL):
        raise ValueError("every block needs a positive size in x and y")
    return b


def _visible_parts(
    others: np.ndarray, axis: int, c: float, lo: float, hi: float, sign: float
) -> list[tuple[float, float]]:
    """Pieces of the face ``c, [lo, hi]`` not covered on its outer side (``sign``) by ``others``."""
    if axis == HORIZONTAL:
        n_lo, n_hi, t_lo, t_hi = others[:, 1], others[:, 3], others[:, 0], others[:, 2]
    else:
        n_lo, n_hi, t_lo, t_hi = others[:, 0], others[:, 2], others[:, 1], others[:, 3]
    # the strip just outside the face is inside block k
    if sign > 0:
        covers = (n_lo <= c + TOL) & (n_hi > c + TOL)
    else:
        covers = (n_hi >= c - TOL) & (n_lo < c - TOL)
    covers &= (t_hi > lo + TOL) & (t_lo < hi - TOL)
    cuts = sorted(zip(t_lo[covers].tolist(), t_hi[covers].tolist()))
    parts = []
    cur = lo
    for a, z in cuts:
        if a > cur + TOL:
            parts.append((cur, min(a, hi)))
        cur = max(cur, z)
        if cur >= hi - TOL:
            break
    if cur < hi - TOL:
        parts.append((cur, hi))
    return [(a, z) for a, z in parts if z - a > TOL]


def _merge(rows: list[tuple[int, bool, float, float, float]]):
    """Join collinear segments with the same axis and visibility that overlap or touch."""
    # cluster the constant coordinate so values within TOL share one canonical c
    rows = sorted(rows, key=lambda r: (r[0], not r[1], r[2]))
    keyed = []
    start = None
    for axis, vis, c, lo, hi in rows:
        if start is None or start[:2] != (axis, vis) or c - start[2] > TOL:
            start = (axis, vis, c)
        keyed.append((start, lo, hi))
    keyed.sort(key=lambda r: (r[0][0], not r[0][1], r[0][2], r[1]))
    out: list[list] = []
    for (axis, vis, c), lo, hi in keyed:
        if out:
            p = out[-1]
            if (p[0], p[1], p[2]) == (axis, vis, c) and lo <= p[4] + TOL:
                p[4] = max(p[4], hi)
                continue
        out.append([axis, vis, c, lo, hi])
    return [tuple(r) for r in out]
