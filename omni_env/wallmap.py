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
    ) -> WallMap:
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
    nb = len(b)
    if nb:
        # the faces of block i: 4 i + (bottom, top, left, right)
        axis = np.tile([HORIZONTAL, HORIZONTAL, VERTICAL, VERTICAL], nb)
        vis = np.tile([True, False, True, False], nb)
        c = np.column_stack([b[:, 1], b[:, 3], b[:, 0], b[:, 2]]).ravel()
        f, p_lo, p_hi = _face_pieces_numpy(b)
        rows = list(zip(axis[f].tolist(), vis[f].tolist(), c[f].tolist(), p_lo.tolist(),
                        p_hi.tolist()))
    merged = _merge(rows)
    if not merged:
        return WallMap(np.zeros((0, 4)), np.zeros(0, dtype=bool))
    lines = np.array([(axis, c, lo, hi) for axis, _, c, lo, hi in merged], dtype=np.float64)
    vis = np.array([v for _, v, _, _, _ in merged], dtype=bool)
    return WallMap(lines, vis)


def _face_pieces_numpy(b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(face, lo, hi) of the uncovered pieces of every face of boxes b (n, 4), in face order,
    then along the face. Every face at once, against every other block (faces x blocks)."""
    nb = len(b)
    x0, y0, x1, y1 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    axis = np.tile([HORIZONTAL, HORIZONTAL, VERTICAL, VERTICAL], nb)
    c = np.column_stack([y0, y1, x0, x1]).ravel()
    lo = np.column_stack([x0, x0, y0, y0]).ravel()
    hi = np.column_stack([x1, x1, y1, y1]).ravel()
    up = np.tile([False, True, False, True], nb)[:, None]  # outward sign > 0
    horiz = (axis == HORIZONTAL)[:, None]
    n_lo = np.where(horiz, y0, x0)  # (faces, blocks): the others' extents across the face
    n_hi = np.where(horiz, y1, x1)
    t_lo = np.where(horiz, x0, y0)  # and along it
    t_hi = np.where(horiz, x1, y1)
    cc = c[:, None]
    covers = np.where(up, (n_lo <= cc + TOL) & (n_hi > cc + TOL),
                      (n_hi >= cc - TOL) & (n_lo < cc - TOL))
    covers &= (t_hi > lo[:, None] + TOL) & (t_lo < hi[:, None] - TOL)
    covers[np.arange(4 * nb), np.repeat(np.arange(nb), 4)] = False  # not by itself
    # the covering intervals of each face in sorted (lo, hi) order, then the pieces of the face
    # between them: cur = the running max of the covered ends; a piece starts where a cut begins
    # beyond it
    a_all = np.where(covers, t_lo, np.inf)
    z_all = np.where(covers, t_hi, -np.inf)
    order = np.lexsort((z_all, a_all), axis=-1)
    a_s = np.take_along_axis(a_all, order, 1)
    z_s = np.take_along_axis(z_all, order, 1)
    lo_c, hi_c = lo[:, None], hi[:, None]
    cur = np.concatenate([lo_c, np.maximum(lo_c, np.maximum.accumulate(z_s, axis=1))], 1)
    live = cur < hi_c - TOL  # before the cut that reaches the end of the face
    gap = np.isfinite(a_s) & live[:, :-1] & (a_s > cur[:, :-1] + TOL)
    p_lo = cur  # piece k < nb: [cur_k, min(a_k, hi)]; the last slot: [cur_end, hi]
    p_hi = np.concatenate([np.minimum(a_s, hi_c), hi_c], 1)
    keep = np.concatenate([gap, live[:, -1:]], 1) & (p_hi - p_lo > TOL)
    f, k = np.nonzero(keep)  # face order, then piece order
    return f, p_lo[f, k], p_hi[f, k]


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
