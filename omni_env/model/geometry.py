"""Geometry of the maze: ray casting (paper eq. 6-8), swept-circle collisions, clearance.

The numba-free reference of every geometric model; the compiled engine has its own twins
(``omni_env.engine.geometry``), held equal to these by tests/test_engine_equality.py.

- :func:`sensor_rays` puts the sensors into the world frame (section IV.C): the mount offset
  rotated by the heading plus the robot position; beam angle = mount angle + heading.
- :func:`cast_rays` intersects every ray with every line (eq. 6-8) and keeps the lowest
  non-negative distance. A line is hit only from its visible side (VFB2T: the beam moves towards
  +y; VFL2R: towards +x); its extent is inclusive with a tolerance of ``EXTENT_TOL``; beams
  parallel to a line (|direction component| <= ``PARALLEL_EPS``) never hit it; a sensor lying
  exactly on a face and looking into it reads 0. Ties (a beam into a corner) go to the lower line
  index. No hit within ``max_range``: distance ``inf``, line ``-1``.
- :func:`sweep_circle` is the collision test: the robot circle moving by a displacement against
  the same lines (two-sided segments: the capsule of each segment), returning the fraction of the
  move before contact.
- :func:`circle_clearance` is the distance from circle centres to the nearest line, and
  :func:`box_clearance` the distance from points to the nearest axis-aligned box (the one
  point-to-box clearance: ``World.clearance``, the maze generator's start check).

Walls are a :class:`~omni_env.wallmap.WallMap` shared by all rays, or a :class:`WallBatch`: one
map per environment, padded to a common line count, for a vector env whose robots live in
different mazes. With a ``WallBatch`` of B maps the inputs carry a leading dimension B (ray
``origins (B, ..., 2)``); line indices returned are rows of that environment's own map.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..wallmap import HORIZONTAL, WallMap

__all__ = [
    "CONTACT_SKIN",
    "EXTENT_TOL",
    "PARALLEL_EPS",
    "WallBatch",
    "Walls",
    "box_clearance",
    "cast_rays",
    "circle_clearance",
    "sensor_rays",
    "sweep_circle",
]

EXTENT_TOL = 1e-9  # [m] a hit this far beyond a line's end still counts (inclusive extent)
PARALLEL_EPS = 1e-12  # [-] direction components this small are parallel to the line: no hit
CONTACT_SKIN = 1e-9  # [m] a circle this close to (or this deep into) a wall counts as touching


@dataclass(frozen=True, eq=False)
class WallBatch:
    """One wall map per environment, padded to a common line count.

    Attributes:
        lines: (B, L, 4) float64 rows ``(axis, c, lo, hi)`` as in WallMap.lines; padding rows are
            ``(0, 0, inf, -inf)`` (an empty extent that no ray or circle can touch).
        visible_from_low: (B, L) bool visibility flags (VFB2T / VFL2R).
        valid: (B, L) bool, False on padding rows.
    """

    lines: np.ndarray
    visible_from_low: np.ndarray
    valid: np.ndarray

    def __post_init__(self) -> None:
        lines = np.asarray(self.lines, dtype=np.float64)
        if lines.ndim != 3 or lines.shape[2] != 4:
            raise ValueError(f"WallBatch.lines must be (B, L, 4), got {lines.shape}")
        vis = np.asarray(self.visible_from_low, dtype=bool)
        valid = np.asarray(self.valid, dtype=bool)
        if vis.shape != lines.shape[:2] or valid.shape != lines.shape[:2]:
            raise ValueError("WallBatch.visible_from_low and .valid must be (B, L)")
        lines = np.where(valid[..., None], lines, np.array([0.0, 0.0, np.inf, -np.inf]))
        for a in (lines, vis, valid):
            a.setflags(write=False)
        object.__setattr__(self, "lines", lines)
        object.__setattr__(self, "visible_from_low", vis)
        object.__setattr__(self, "valid", valid)

    @property
    def n_envs(self) -> int:
        return self.lines.shape[0]

    def __len__(self) -> int:
        return self.lines.shape[0]

    @classmethod
    def stack(cls, maps: Sequence[WallMap], n_lines: int | None = None) -> WallBatch:
        """Pad ``maps`` to ``n_lines`` (default: the longest map) and stack them."""
        maps = list(maps)
        if not maps:
            raise ValueError("WallBatch.stack needs at least one WallMap")
        width = max(len(m) for m in maps) if n_lines is None else int(n_lines)
        if any(len(m) > width for m in maps):
            raise ValueError(f"a map has more than n_lines={width} lines")
        lines = np.tile(np.array([0.0, 0.0, np.inf, -np.inf]), (len(maps), width, 1))
        vis = np.zeros((len(maps), width), dtype=bool)
        valid = np.zeros((len(maps), width), dtype=bool)
        for i, m in enumerate(maps):
            lines[i, : len(m)] = m.lines
            vis[i, : len(m)] = m.visible_from_low
            valid[i, : len(m)] = True
        return cls(lines, vis, valid)

    def replace_rows(self, rows: np.ndarray, maps: Sequence[WallMap]) -> WallBatch:
        """A new batch with environments ``rows`` (k,) holding ``maps`` (k maps), the others
        unchanged (the padding grows when a map is longer). Equal to restacking every map, but
        O(k) in Python; ``derived_from`` (old batch, rows, the new rows' batch) lets the engine
        reuse what it prepared for the unchanged rows.
        """
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        maps = list(maps)
        if len(maps) != len(rows):
            raise ValueError(f"replace_rows got {len(rows)} rows and {len(maps)} maps")
        b, width = self.lines.shape[:2]
        new_width = max([width] + [len(m) for m in maps])
        lines, vis, valid = self.lines, self.visible_from_low, self.valid
        if new_width > width:  # padding rows appended: the line indices stay those of each map
            extra = new_width - width
            lines = np.concatenate([lines, np.broadcast_to(_PAD_ROW, (b, extra, 4))], axis=1)
            vis = np.concatenate([vis, np.zeros((b, extra), dtype=bool)], axis=1)
            valid = np.concatenate([valid, np.zeros((b, extra), dtype=bool)], axis=1)
        else:
            lines, vis, valid = lines.copy(), vis.copy(), valid.copy()
        if len(rows) == 0:
            return WallBatch._trusted(lines, vis, valid)
        new = WallBatch.stack(maps, n_lines=new_width)
        lines[rows], vis[rows], valid[rows] = new.lines, new.visible_from_low, new.valid
        out = WallBatch._trusted(lines, vis, valid)
        if new_width == width:  # the engine may reuse the unchanged rows of its prepared arrays
            object.__setattr__(out, "derived_from", (weakref.ref(self), rows, new))
        return out

    @classmethod
    def _trusted(cls, lines: np.ndarray, vis: np.ndarray, valid: np.ndarray) -> WallBatch:
        """A batch from arrays already in canonical form (padding rows set), not checked."""
        out = object.__new__(cls)
        for name, a in (("lines", lines), ("visible_from_low", vis), ("valid", valid)):
            a = np.ascontiguousarray(a)
            a.setflags(write=False)
            object.__setattr__(out, name, a)
        return out

    def map(self, i: int) -> WallMap:
        """Environment ``i``'s map without the padding."""
        v = self.valid[i]
        return WallMap(self.lines[i][v], self.visible_from_low[i][v])


Walls = WallMap | WallBatch
_PAD_ROW = np.array([0.0, 0.0, np.inf, -np.inf])  # a padding line: an empty extent


# ---------------------------------------------------------------------------------------------
# sensors in the world frame (section IV.C)


def sensor_rays(pose: np.ndarray, mounts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sensor origins and beam angles in the world frame (section IV.C).

    Args:
        pose: (..., 3) robot poses (x, y, theta) in the world frame [m, m, rad].
        mounts: (n, 3) sensor mounts (x, y, angle) in the robot frame [m, m, rad].

    Returns:
        origins (..., n, 2) [m] (the mount offset rotated by theta plus the robot position) and
        beam angles (..., n) [rad] (mount angle + theta, not wrapped).
    """
    p = np.asarray(pose, dtype=np.float64)
    m = np.asarray(mounts, dtype=np.float64)
    if p.shape[-1:] != (3,) or m.ndim != 2 or m.shape[1] != 3:
        raise ValueError(f"sensor_rays needs pose (..., 3) and mounts (n, 3), got {p.shape}, "
                         f"{m.shape}")
    th = p[..., 2:3]
    c, s = np.cos(th), np.sin(th)
    ox = p[..., 0:1] + c * m[:, 0] - s * m[:, 1]
    oy = p[..., 1:2] + s * m[:, 0] + c * m[:, 1]
    return np.stack([ox, oy], -1), th + m[:, 2]


# ---------------------------------------------------------------------------------------------
# helpers


def _as_batch(walls: Walls) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """(B, L, 4) lines, (B, L) visibility, (B, L) valid and whether walls is per-env."""
    if isinstance(walls, WallBatch):
        return walls.lines, walls.visible_from_low, walls.valid, True
    if isinstance(walls, WallMap):
        n = len(walls)
        return walls.lines[None], walls.visible_from_low[None], np.ones((1, n), bool), False
    raise TypeError(f"walls must be a WallMap or WallBatch, got {type(walls).__name__}")


def _group_rays(shape: tuple[int, ...], walls: Walls, what: str) -> tuple[int, int]:
    """(B, R): number of wall groups and rays per group for inputs of ``shape``."""
    if isinstance(walls, WallBatch):
        if len(shape) == 0 or shape[0] != walls.n_envs:
            raise ValueError(f"with a WallBatch of {walls.n_envs} maps, {what} need a leading "
                             f"dimension {walls.n_envs}, got shape {shape}")
        b = walls.n_envs
        return b, int(np.prod(shape[1:], dtype=np.int64))
    return 1, int(np.prod(shape, dtype=np.int64))


# ---------------------------------------------------------------------------------------------
# ray cast (eq. 6-8)


def cast_rays(
    origins: np.ndarray,
    angles: np.ndarray,
    walls: Walls,
    max_range: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """Distance along each beam to the nearest visible map line, and that line (eq. 6-8).

    For a vertical line x = x_l: ``d = (x_l - x_s) / u`` (eq. 7) and the hit is on the line if
    ``y_l = y_s + d v`` (eq. 8) lies in its extent; horizontal lines likewise with x and y swapped;
    ``(u, v) = (cos phi, sin phi)`` (eq. 6). The lowest non-negative distance over all lines wins.

    Args:
        origins: (..., 2) beam origins in the world frame [m].
        angles: (...) beam angles phi in the world frame [rad].
        walls: a WallMap (shared) or a WallBatch (leading dimension of the inputs = its B).
        max_range: hits farther than this [m] count as no hit.

    Returns:
        dist (...) float64 [m], ``inf`` where nothing is hit, and line (...) int64, the hit row of
        the map (``-1`` for no hit).
    """
    o = np.asarray(origins, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    if o.shape[-1:] != (2,) or o.shape[:-1] != a.shape:
        raise ValueError(f"cast_rays needs origins (..., 2) and angles (...), got {o.shape}, "
                         f"{a.shape}")
    shape = a.shape
    b, r = _group_rays(shape, walls, "origins and angles")
    ox = np.ascontiguousarray(o[..., 0]).reshape(b, r)
    oy = np.ascontiguousarray(o[..., 1]).reshape(b, r)
    ux = np.cos(a).reshape(b, r)
    uy = np.sin(a).reshape(b, r)
    dist, line = _cast_numpy(ox, oy, ux, uy, walls, float(max_range))
    return dist.reshape(shape), line.reshape(shape)


def _cast_numpy(
    ox: np.ndarray, oy: np.ndarray, ux: np.ndarray, uy: np.ndarray, walls: Walls, max_range: float
) -> tuple[np.ndarray, np.ndarray]:
    lines, vis, valid, _ = _as_batch(walls)
    b, r = ox.shape
    dist = np.full((b, r), np.inf)
    line = np.full((b, r), -1, dtype=np.int64)
    n_lines = lines.shape[1]
    if n_lines == 0 or r == 0:
        return dist, line
    horiz = (lines[:, None, :, 0] == HORIZONTAL)  # (B, 1, L)
    c = lines[:, None, :, 1]
    lo = lines[:, None, :, 2] - EXTENT_TOL
    hi = lines[:, None, :, 3] + EXTENT_TOL
    sgn = np.where(vis, 1.0, -1.0)[:, None, :]
    ok_line = valid[:, None, :]
    chunk = max(1, (1 << 20) // max(1, b * n_lines))  # bound the (B, chunk, L) temporaries
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for s in range(0, r, chunk):
            sl = slice(s, s + chunk)
            px, py = ox[:, sl, None], oy[:, sl, None]
            dx, dy = ux[:, sl, None], uy[:, sl, None]
            pn = np.where(horiz, py, px)  # coordinate across the line
            pa = np.where(horiz, px, py)  # coordinate along the line
            dn = np.where(horiz, dy, dx)
            da = np.where(horiz, dx, dy)
            d = (c - pn) * (1.0 / dn)  # eq. 7
            along = pa + d * da  # eq. 8
            hit = (sgn * dn > PARALLEL_EPS) & (d >= 0.0) & (along >= lo) & (along <= hi) & ok_line
            d = np.where(hit, d, np.inf)
            k = np.argmin(d, axis=-1)
            best = np.take_along_axis(d, k[..., None], -1)[..., 0]
            found = (best <= max_range) & (k >= 0) & np.isfinite(best)
            dist[:, sl] = np.where(found, best, np.inf)
            line[:, sl] = np.where(found, k, -1)
    return dist, line


# ---------------------------------------------------------------------------------------------
# collisions: a circle swept along a displacement against the lines (capsules)


def sweep_circle(
    centres: np.ndarray,
    deltas: np.ndarray,
    radius: float,
    walls: Walls,
) -> tuple[np.ndarray, np.ndarray]:
    """How far a circle can move along a displacement before it touches a wall line.

    Each line is a two-sided segment; the circle touches it when its centre reaches the segment's
    capsule (the flat faces at distance ``radius`` or the end caps). The test is continuous, so no
    displacement, however long, passes through a wall. A circle already touching (within
    ``CONTACT_SKIN``) may slide along or leave a wall but not move into it; a circle deeper than
    that inside a wall (an invalid start) may move freely to get out.

    Args:
        centres: (..., 2) circle centres in the world frame [m].
        deltas: (..., 2) displacements [m].
        radius: circle radius [m].
        walls: WallMap, or WallBatch with a leading dimension B on the inputs.

    Returns:
        t (...) in [0, 1], the fraction of the displacement before contact (1 = free), and
        normal (..., 2), the unit contact normal pointing from the wall towards the centre
        (zeros where free).
    """
    p = np.asarray(centres, dtype=np.float64)
    dp = np.asarray(deltas, dtype=np.float64)
    if p.shape[-1:] != (2,) or p.shape != dp.shape:
        raise ValueError(f"sweep_circle needs centres and deltas of one shape (..., 2), got "
                         f"{p.shape}, {dp.shape}")
    shape = p.shape[:-1]
    b, r = _group_rays(shape, walls, "centres and deltas")
    px = np.ascontiguousarray(p[..., 0]).reshape(b, r)
    py = np.ascontiguousarray(p[..., 1]).reshape(b, r)
    qx = np.ascontiguousarray(dp[..., 0]).reshape(b, r)
    qy = np.ascontiguousarray(dp[..., 1]).reshape(b, r)
    t, nrm = _sweep_numpy(px, py, qx, qy, float(radius), walls)
    return t.reshape(shape), nrm.reshape(shape + (2,))


def _sweep_numpy(px, py, qx, qy, radius, walls):
    lines, _, valid, _ = _as_batch(walls)
    b, r = px.shape
    t_out = np.ones((b, r))
    nrm = np.zeros((b, r, 2))
    if lines.shape[1] == 0 or r == 0:
        return t_out, nrm
    horiz = (lines[:, None, :, 0] == HORIZONTAL)
    c = lines[:, None, :, 1]
    lo = lines[:, None, :, 2]
    hi = lines[:, None, :, 3]
    ok_line = valid[:, None, :]
    skin = CONTACT_SKIN
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        pn = np.where(horiz, py[..., None], px[..., None])
        pa = np.where(horiz, px[..., None], py[..., None])
        dn = np.where(horiz, qy[..., None], qx[..., None])
        da = np.where(horiz, qx[..., None], qy[..., None])
        # flat face on the centre's side of the line
        side = np.where(pn >= c, 1.0, -1.0)
        gap = side * (pn - c) - radius
        rate = side * dn
        t_face = np.where(gap > 0.0, gap, 0.0) / -rate
        a_t = pa + t_face * da
        face = (rate < 0.0) & (gap >= -skin) & (t_face <= 1.0) & (a_t >= lo) & (a_t <= hi)
        t_face = np.where(face & ok_line, t_face, np.inf)
        best = t_face
        n_n = np.where(face, side, 0.0)  # normal (across, along) in line coordinates
        n_a = np.zeros_like(best)
        aa = dn * dn + da * da
        for end in (lo, hi):
            wn = pn - c
            wa = pa - end
            bq = wn * dn + wa * da
            cq = wn * wn + wa * wa - radius * radius
            disc = bq * bq - aa * cq
            t_cap = np.where(cq > 0.0, (-bq - np.sqrt(np.maximum(disc, 0.0))) / aa, 0.0)
            cap = ((bq < 0.0) & (cq >= -2.0 * radius * skin) & (disc >= 0.0) & (t_cap <= 1.0)
                   & ok_line)
            t_cap = np.where(cap, t_cap, np.inf)
            better = t_cap < best
            # normal at contact: from the end point to the centre at time t
            cn = wn + np.where(better, t_cap, 0.0) * dn
            ca = wa + np.where(better, t_cap, 0.0) * da
            norm = np.hypot(cn, ca)
            norm = np.where(norm > 0.0, norm, 1.0)
            n_n = np.where(better, cn / norm, n_n)
            n_a = np.where(better, ca / norm, n_a)
            best = np.where(better, t_cap, best)
        k = np.argmin(best, axis=-1)[..., None]
        tb = np.take_along_axis(best, k, -1)[..., 0]
        hb = np.take_along_axis(np.broadcast_to(horiz, best.shape), k, -1)[..., 0]
        nnb = np.take_along_axis(n_n, k, -1)[..., 0]
        nab = np.take_along_axis(n_a, k, -1)[..., 0]
    hit = tb <= 1.0
    t_out[:] = np.where(hit, np.maximum(tb, 0.0), 1.0)
    nrm[..., 0] = np.where(hit, np.where(hb, nab, nnb), 0.0)
    nrm[..., 1] = np.where(hit, np.where(hb, nnb, nab), 0.0)
    return t_out, nrm


def circle_clearance(centres: np.ndarray, walls: Walls) -> np.ndarray:
    """Distance [m] from each centre (..., 2) to the nearest wall line (inf with no lines).

    A circle of radius r at a centre touches or overlaps a wall where this is <= r.
    """
    p = np.asarray(centres, dtype=np.float64)
    if p.shape[-1:] != (2,):
        raise ValueError(f"circle_clearance needs centres (..., 2), got {p.shape}")
    shape = p.shape[:-1]
    lines, _, valid, _ = _as_batch(walls)
    b, r = _group_rays(shape, walls, "centres")
    px = p[..., 0].reshape(b, r, 1)
    py = p[..., 1].reshape(b, r, 1)
    horiz = lines[:, None, :, 0] == HORIZONTAL
    c, lo, hi = lines[:, None, :, 1], lines[:, None, :, 2], lines[:, None, :, 3]
    pn = np.where(horiz, py, px)
    pa = np.where(horiz, px, py)
    with np.errstate(invalid="ignore"):
        da = np.maximum(np.maximum(lo - pa, pa - hi), 0.0)
        d = np.where(valid[:, None, :], np.hypot(pn - c, da), np.inf)
    out = d.min(axis=-1) if d.shape[-1] else np.full((b, r), np.inf)
    return out.reshape(shape)


def box_clearance(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance [m] from each point (..., 2) to the nearest axis-aligned box (0 inside one;
    inf with no boxes). ``boxes`` (n, 4) rows ``(xmin, ymin, xmax, ymax)`` [m]."""
    p = np.asarray(points, dtype=np.float64)[..., None, :]
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if len(b) == 0:
        return np.full(p.shape[:-2], np.inf)
    dx = np.maximum(np.maximum(b[:, 0] - p[..., 0], p[..., 0] - b[:, 2]), 0.0)
    dy = np.maximum(np.maximum(b[:, 1] - p[..., 1], p[..., 1] - b[:, 3]), 0.0)
    return np.min(np.hypot(dx, dy), axis=-1)
