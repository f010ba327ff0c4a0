"""Ray casting against the map lines (paper eq. 6-8) and swept-circle collisions.

One implementation serves the simulator (true IR distances), the localizer (expected distances and
walls from the prior pose) and the vector env (N robots at once).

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
- :func:`circle_clearance` is the distance from circle centres to the nearest line.

Walls are a :class:`~omni_env.wallmap.WallMap` shared by all rays, or a :class:`WallBatch`: one
map per environment, padded to a common line count, for a vector env whose robots live in
different mazes. With a ``WallBatch`` of B maps the inputs carry a leading dimension B (ray
``origins (B, ..., 2)``); line indices returned are rows of that environment's own map.

Backends: a numpy broadcasting version (rays x lines) and a numba ``@njit`` twin, chosen
automatically (``backend="auto"``) when numba is importable; ``backend="numpy"`` / ``"numba"``
force one. The two are tested equal. The numba kernels sort each map's lines once into four groups
(horizontal/vertical x visible side), each in the order its beams meet the lines, so a ray only
visits lines it can see and stops after its nearest hit; prepared maps are cached per
WallMap/WallBatch object (``WallBatch.replace_rows`` carries them over to a batch in which only
some environments got new maps). ``_cast_one`` (one beam) is shared with the fused plant kernel
of ``omni_env.sim_plant``.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .arena import uncounted as _nc
from .threads import run_ranges, split
from .wallmap import HORIZONTAL, WallMap

try:  # optional accelerator
    import numba as _numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is installed in the project venv
    _numba = None
    HAVE_NUMBA = False

__all__ = [
    "CONTACT_SKIN",
    "EXTENT_TOL",
    "HAVE_NUMBA",
    "PARALLEL_EPS",
    "WallBatch",
    "Walls",
    "cast_rays",
    "circle_clearance",
    "sensor_rays",
    "sweep_circle",
]

EXTENT_TOL = 1e-9  # [m] a hit this far beyond a line's end still counts (inclusive extent)
PARALLEL_EPS = 1e-12  # [-] direction components this small are parallel to the line: no hit
CONTACT_SKIN = 1e-9  # [m] a circle this close to (or this deep into) a wall counts as touching

# From this many rays the numba kernels run in threads (omni_env.threads); below, one call
# avoids the threads' start-up cost (the single-robot simulator casts 6 rays per step)
PARALLEL_MIN_RAYS = 4096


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
        O(k) in Python, and the numba kernels' prepared arrays of the unchanged rows are reused.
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
        if new_width == width:  # carry the kernels' per-row caches over
            prep = _PREP_CACHE.get(self)
            if prep is not None:
                fresh = _prepared(new)
                carried = tuple(a.copy() for a in prep)
                for a, f in zip(carried, fresh):
                    a[rows] = f
                _PREP_CACHE[out] = carried
            sel = _SEL_CACHE.get(self)
            if sel is not None:
                _, fsel, fn = _line_selection(new)
                s2, n2 = sel[1].copy(), sel[2].copy()
                s2[rows], n2[rows] = fsel, fn
                _SEL_CACHE[out] = (out.lines, s2, n2)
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
# helpers shared by the backends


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


def _resolve_backend(backend: str) -> str:
    if backend == "auto":
        return "numba" if HAVE_NUMBA else "numpy"
    if backend == "numba" and not HAVE_NUMBA:
        raise RuntimeError("backend='numba' but numba is not importable")
    if backend not in ("numpy", "numba"):
        raise ValueError(f"backend must be 'auto', 'numpy' or 'numba', got {backend!r}")
    return backend


# ---------------------------------------------------------------------------------------------
# ray cast (eq. 6-8)


def cast_rays(
    origins: np.ndarray,
    angles: np.ndarray,
    walls: Walls,
    max_range: float = np.inf,
    backend: str = "auto",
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
        backend: "auto" (numba when importable), "numpy" or "numba".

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
    if _resolve_backend(backend) == "numba":
        prep = _prepared(walls)
        dist = np.empty((b, r))
        line = np.empty((b, r), dtype=np.int64)
        run_ranges(_cast_nb, split(b * r, PARALLEL_MIN_RAYS), ox, oy, ux, uy, *prep,
                   float(max_range), dist, line)
    else:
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


# prepared maps for the numba kernels: per group g, lines sorted into four sets
# [0] horizontal seen from below (beam +y), [1] horizontal seen from above (beam -y),
# [2] vertical seen from the left (beam +x), [3] vertical seen from the right (beam -x),
# each in the order its beams meet them (c ascending for [0], [2], descending for [1], [3]);
# arrays c, lo, hi, index (B, L) and offsets (B, 5).
_PREP_CACHE: weakref.WeakKeyDictionary[object, tuple] = weakref.WeakKeyDictionary()


def _prepared(walls: Walls) -> tuple[np.ndarray, ...]:
    prep = _PREP_CACHE.get(walls)
    if prep is None:
        lines, vis, valid, _ = _as_batch(walls)
        b, n = valid.shape
        horiz = lines[..., 0] == HORIZONTAL
        key = np.where(valid, 2 * (~horiz) + (~vis), 4)  # set 0-3, padding last
        # within a set, in the order a beam of that set meets the lines (c ascending for the
        # beams towards +y / +x, descending for -y / -x; ties by row), so the cast can stop at
        # the first line beyond its best hit
        sc = np.where(key % 2 == 1, -lines[..., 1], lines[..., 1])
        rows = np.broadcast_to(np.arange(n), (b, n))
        order = np.lexsort((rows, np.where(valid, sc, 0.0), key), axis=-1)
        c = np.take_along_axis(lines[..., 1], order, 1)
        lo = np.take_along_axis(lines[..., 2], order, 1)
        hi = np.take_along_axis(lines[..., 3], order, 1)
        off = np.zeros((b, 5), dtype=np.int64)
        off[:, 1:] = np.cumsum((key[..., None] == np.arange(4)).sum(axis=1), axis=1)
        if n == 0:  # numba needs a non-empty second axis to index into
            c = lo = hi = np.zeros((b, 1))
            order = np.zeros((b, 1), dtype=np.int64)
        prep = tuple(np.ascontiguousarray(a) for a in (c, lo, hi, order.astype(np.int64), off))
        _PREP_CACHE[walls] = prep
    return prep


# sets of up to this many lines are scanned from their start: a binary search costs more there
# (the paper's maze: the same speed; a 16 x 16 maze, ~80 lines per set: 24 % faster casts)
_SCAN_LINES = 8


def _first_ahead_impl(c, g, k0, k1, s, p):  # pragma: no cover
    """numba: the first k in [k0, k1) of a cast set whose line is not behind a beam from
    coordinate p [m] (s = +1 for the sets in ascending c, -1 for descending). The lines before
    it have s c < s p - margin, so their distance is negative by at least the margin (no
    underflow to -0): exactly the lines the scan would skip, so the hits are unchanged."""
    if k1 - k0 <= _SCAN_LINES:
        return k0
    target = s * p - 1e-9 * (1.0 + abs(p))
    k = k0
    n = k1 - k0
    while n > 0:  # lower bound of target in s * c[g, k0:k1]
        half = n >> 1
        if s * c[g, k + half] < target:
            k += half + 1
            n -= half + 1
        else:
            n = half
    return k


def _cast_one_impl(px, py, dx, dy, c, lo, hi, idx, off, g):  # pragma: no cover
    """numba: (distance, line) of one beam of group g, no range limit (inf, -1 = no hit).

    A ray visits, per axis, only the visibility set its direction selects, in the order it meets
    those lines (see _prepared), from the first one not behind it (_first_ahead), and stops at
    the first line farther than its best hit (the distance is monotonic in c, also in floating
    point). The nearest hit wins, an exact tie the lower line index, whatever the visiting
    order. The two axes are written out (faster)."""
    best = np.inf
    bi = -1
    # horizontal lines (y = c): across = y, along = x
    if dy > PARALLEL_EPS or dy < -PARALLEL_EPS:
        j = 0 if dy > 0.0 else 1
        inv = 1.0 / dy
        k0 = _first_ahead(c, g, off[g, j], off[g, j + 1], 1.0 if dy > 0.0 else -1.0, py)
        for k in range(k0, off[g, j + 1]):
            d = (c[g, k] - py) * inv  # eq. 7 (for y)
            if d > best:
                break
            if d >= 0.0:
                along = px + d * dx  # eq. 8 (for x)
                inside = lo[g, k] - EXTENT_TOL <= along <= hi[g, k] + EXTENT_TOL
                if inside and (d < best or idx[g, k] < bi):
                    best = d
                    bi = idx[g, k]
    # vertical lines (x = c): across = x, along = y
    if dx > PARALLEL_EPS or dx < -PARALLEL_EPS:
        j = 2 if dx > 0.0 else 3
        inv = 1.0 / dx
        k0 = _first_ahead(c, g, off[g, j], off[g, j + 1], 1.0 if dx > 0.0 else -1.0, px)
        for k in range(k0, off[g, j + 1]):
            d = (c[g, k] - px) * inv  # eq. 7
            if d > best:
                break
            if d >= 0.0:
                along = py + d * dy  # eq. 8
                inside = lo[g, k] - EXTENT_TOL <= along <= hi[g, k] + EXTENT_TOL
                if inside and (d < best or idx[g, k] < bi):
                    best = d
                    bi = idx[g, k]
    return best, bi


def _cast_impl(q0, q1, ox, oy, ux, uy, c, lo, hi, idx, off, max_range, dist,
               line):  # pragma: no cover
    # numba twin of _cast_numpy (same arithmetic) for the flat rays q0..q1-1 (of (nb, nr)), on
    # views without a reference count (arena.uncounted: else threads contend on the counts)
    ox, oy, ux, uy, dist, line = _nc(ox), _nc(oy), _nc(ux), _nc(uy), _nc(dist), \
        _nc(line)
    c, lo, hi, idx, off = _nc(c), _nc(lo), _nc(hi), _nc(idx), _nc(off)
    nr = ox.shape[1]
    for q in range(q0, q1):
        g = q // nr
        r = q - g * nr
        best, bi = _cast_one(ox[g, r], oy[g, r], ux[g, r], uy[g, r], c, lo, hi, idx, off, g)
        if best <= max_range and bi >= 0:
            dist[g, r] = best
            line[g, r] = bi
        else:
            dist[g, r] = np.inf
            line[g, r] = -1


# ---------------------------------------------------------------------------------------------
# collisions: a circle swept along a displacement against the lines (capsules)


def sweep_circle(
    centres: np.ndarray,
    deltas: np.ndarray,
    radius: float,
    walls: Walls,
    backend: str = "auto",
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
    if _resolve_backend(backend) == "numba":
        lines, sel, nsel = _line_selection(walls)
        t = np.empty((b, r))
        nrm = np.empty((b, r, 2))
        run_ranges(_sweep_nb, split(b * r, PARALLEL_MIN_RAYS), px, py, qx, qy, float(radius),
                   lines, sel, nsel, t, nrm)
    else:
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


_SEL_CACHE: weakref.WeakKeyDictionary[object, tuple] = weakref.WeakKeyDictionary()


def readonly(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (its base keeps its flags). The kernels get the map's arrays
    read-only whatever their source (a WallMap's are read-only, a WallBatch's are not): numba
    compiles a kernel once per argument type, and read-only is part of the type (the fused
    kernel takes ~70 s to compile)."""
    v = a.view()
    v.flags.writeable = False
    return v


def _line_selection(walls: Walls) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the numba sweeps: lines (B, L, 4) contiguous, the valid rows of each group first
    (B, L) int64, and their count (B,) int64 (cached per walls object)."""
    out = _SEL_CACHE.get(walls)
    if out is None:
        lines, _, valid, _ = _as_batch(walls)
        sel = np.ascontiguousarray(np.argsort(~valid, axis=1, kind="stable").astype(np.int64))
        out = (readonly(np.ascontiguousarray(lines)), sel, valid.sum(axis=1).astype(np.int64))
        _SEL_CACHE[walls] = out
    return out


def _sweep_sel_impl(px, py, qx, qy, radius, lines, g, sel, nsel):  # pragma: no cover
    """numba: (t, nx, ny) for one circle of group g against lines ``sel[:nsel]`` of that group
    (the scalar twin of _sweep_numpy)."""
    skin = CONTACT_SKIN
    best = np.inf
    bn_n = 0.0
    bn_a = 0.0
    bh = True
    reach = radius + abs(qx) + abs(qy) + skin
    for m in range(nsel):
        k = sel[m]
        horiz = lines[g, k, 0] == 0.0
        c = lines[g, k, 1]
        lo = lines[g, k, 2]
        hi = lines[g, k, 3]
        if horiz:
            pn, pa, dn, da = py, px, qy, qx
        else:
            pn, pa, dn, da = px, py, qx, qy
        # broad phase: the segment's box grown by the reach
        if abs(pn - c) > reach or pa < lo - reach or pa > hi + reach:
            continue
        side = 1.0 if pn >= c else -1.0
        gap = side * (pn - c) - radius
        rate = side * dn
        if rate < 0.0 and gap >= -skin:
            tf = (max(0.0, gap)) / -rate
            if tf <= 1.0:
                a_t = pa + tf * da
                if a_t >= lo and a_t <= hi and tf < best:
                    best = tf
                    bn_n = side
                    bn_a = 0.0
                    bh = horiz
        aa = dn * dn + da * da
        for e in range(2):
            end = lo if e == 0 else hi
            wn = pn - c
            wa = pa - end
            bq = wn * dn + wa * da
            cq = wn * wn + wa * wa - radius * radius
            if bq < 0.0 and cq >= -2.0 * radius * skin:
                disc = bq * bq - aa * cq
                if disc >= 0.0:
                    if cq > 0.0:
                        tc = (-bq - np.sqrt(max(0.0, disc))) / aa
                    else:
                        tc = 0.0
                    if tc <= 1.0 and tc < best:
                        cn = wn + tc * dn
                        ca = wa + tc * da
                        norm = np.hypot(cn, ca)
                        if norm <= 0.0:
                            norm = 1.0
                        best = tc
                        bn_n = cn / norm
                        bn_a = ca / norm
                        bh = horiz
    if best <= 1.0:
        t = max(0.0, best)
        if bh:
            return t, bn_a, bn_n
        return t, bn_n, bn_a
    return 1.0, 0.0, 0.0


def _sweep_impl(q0, q1, px, py, qx, qy, radius, lines, sel, nsel, t_out,
                nrm):  # pragma: no cover
    # numba twin of _sweep_numpy for the flat circles q0..q1-1 (of (nb, nr)), uncounted views
    px, py, qx, qy, t_out, nrm = _nc(px), _nc(py), _nc(qx), _nc(qy), _nc(t_out), \
        _nc(nrm)
    lines, sel, nsel = _nc(lines), _nc(sel), _nc(nsel)
    nr = px.shape[1]
    for q in range(q0, q1):
        g = q // nr
        r = q - g * nr
        t, nx, ny = _sweep_sel(px[g, r], py[g, r], qx[g, r], qy[g, r], radius, lines, g, sel[g],
                               nsel[g])
        t_out[g, r] = t
        nrm[g, r, 0] = nx
        nrm[g, r, 1] = ny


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


# ---------------------------------------------------------------------------------------------
# numba compilation

if HAVE_NUMBA:
    _first_ahead = _numba.njit(cache=True, inline="always")(_first_ahead_impl)
    _cast_one = _numba.njit(cache=True, inline="always")(_cast_one_impl)
    _cast_nb = _numba.njit(cache=True, nogil=True)(_cast_impl)
    _sweep_sel = _numba.njit(cache=True, inline="always")(_sweep_sel_impl)
    _sweep_nb = _numba.njit(cache=True, nogil=True)(_sweep_impl)
else:  # pragma: no cover
    _first_ahead = _cast_one = _cast_nb = _sweep_nb = _sweep_sel = None
