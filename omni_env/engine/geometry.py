"""The compiled geometry: one beam's ray cast (eq. 6-8), one circle's swept collision and clearance.

numba twins of :mod:`omni_env.model.geometry` for one beam or one circle, inlined into the fused
core, plus the per-map arrays they search (prepared once per wall object and cached):

- cast sets (:func:`prepared`): per wall group g, the lines sorted into four sets by axis and
  visible side, each in the order its beams meet them, so a ray visits only lines it can see,
  from the first one not behind it, and stops after its nearest hit (:func:`_cast_one`); the
  rays of a beam cone, which share their origin, three at a time in one pass
  (:func:`_cast_three`);
- the sweep selection (:func:`line_selection`): the valid lines of each group first, which the
  plant narrows to the lines a robot can reach in one period before it sweeps
  (:func:`_sweep_sel`), and over which :func:`_nearest2` finds the nearest wall (the body's
  clearance).

A ``WallBatch`` made by ``replace_rows`` reuses the prepared rows of the batch it came from.
"""

from __future__ import annotations

import weakref

import numba
import numpy as np

from ..model.geometry import CONTACT_SKIN, EXTENT_TOL, PARALLEL_EPS, Walls, _as_batch
from ..wallmap import HORIZONTAL

__all__ = ["line_selection", "prepared", "readonly"]


def _carried(walls: Walls, cache: weakref.WeakKeyDictionary, build, part: slice) -> tuple | None:
    """The cached arrays of the batch ``walls`` was derived from (``WallBatch.replace_rows``),
    with the replaced rows rebuilt; None when there is nothing to carry over."""
    origin = getattr(walls, "derived_from", None)
    if origin is None:
        return None
    parent, rows, new = origin[0](), origin[1], origin[2]
    old = None if parent is None else cache.get(parent)
    if old is None:
        return None
    fresh = build(new)[part]
    carried = tuple(a.copy() for a in old[part])
    for a, f in zip(carried, fresh):
        a[rows] = f
    if part == slice(None):
        cache[walls] = carried
    return carried


# prepared maps for the numba kernels: per group g, lines sorted into four sets
# [0] horizontal seen from below (beam +y), [1] horizontal seen from above (beam -y),
# [2] vertical seen from the left (beam +x), [3] vertical seen from the right (beam -x),
# each in the order its beams meet them (c ascending for [0], [2], descending for [1], [3]);
# arrays c, lo, hi, index (B, L) and offsets (B, 5).
_PREP_CACHE: weakref.WeakKeyDictionary[object, tuple] = weakref.WeakKeyDictionary()


def prepared(walls: Walls) -> tuple[np.ndarray, ...]:
    """The cast sets of ``walls`` (c, lo, hi, idx, off), cached per walls object."""
    prep = _PREP_CACHE.get(walls)
    if prep is None:
        prep = _carried(walls, _PREP_CACHE, prepared, slice(None))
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
    those lines (see prepared), from the first one not behind it (_first_ahead), and stops at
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


def _side_impl(u):  # pragma: no cover
    # numba: the cast set side a direction component u selects: +1, -1, or 0 (parallel)
    if u > PARALLEL_EPS:
        return 1
    if u < -PARALLEL_EPS:
        return -1
    return 0


def _fan_axis_impl(pn, pa, dn0, da0, dn1, da1, dn2, da2, c, lo, hi, idx, off, g, j, b0, i0,
                   b1, i1, b2, i2):  # pragma: no cover
    """numba: three rays from one origin against cast set j of group g, the best hits
    (distance, line) (b0, i0, b1, i1, b2, i2) so far updated. pn, pa: the origin across and
    along the set's lines; (dn_q, da_q): ray q's direction across and along, all three of the
    sign set j sees (dn_q beyond PARALLEL_EPS).

    One pass for the three rays, the same visits and arithmetic per ray as _cast_one's for that
    axis: the rays share the origin, so the first line not behind them (_first_ahead) and the
    lines' coordinates across (c - pn); the pass stops when every ray has met a line farther
    than its best hit. A ray past its own stop is not updated (d > best: the lines after it are
    farther still, the distance being monotonic in c), so each ray's hit is the one _cast_one
    finds."""
    inv0 = 1.0 / dn0
    inv1 = 1.0 / dn1
    inv2 = 1.0 / dn2
    k0 = _first_ahead(c, g, off[g, j], off[g, j + 1], 1.0 if dn0 > 0.0 else -1.0, pn)
    for k in range(k0, off[g, j + 1]):
        gap = c[g, k] - pn
        d0 = gap * inv0  # eq. 7
        d1 = gap * inv1
        d2 = gap * inv2
        if d0 > b0 and d1 > b1 and d2 > b2:
            break
        low = lo[g, k] - EXTENT_TOL
        high = hi[g, k] + EXTENT_TOL
        line = idx[g, k]
        if 0.0 <= d0 <= b0:
            along = pa + d0 * da0  # eq. 8
            if low <= along <= high and (d0 < b0 or line < i0):
                b0 = d0
                i0 = line
        if 0.0 <= d1 <= b1:
            along = pa + d1 * da1
            if low <= along <= high and (d1 < b1 or line < i1):
                b1 = d1
                i1 = line
        if 0.0 <= d2 <= b2:
            along = pa + d2 * da2
            if low <= along <= high and (d2 < b2 or line < i2):
                b2 = d2
                i2 = line
    return b0, i0, b1, i1, b2, i2


def _cast_three_impl(px, py, dx0, dy0, dx1, dy1, dx2, dy2, c, lo, hi, idx, off,
                     g):  # pragma: no cover
    """numba: the distances (d0, d1, d2) of three rays of group g from one origin (px, py),
    each exactly _cast_one's (no range limit, inf = no hit): a beam cone's rays in one pass
    over each axis's lines (_fan_axis). On an axis where the rays do not all select the same
    cast set (a cone across an axis direction), each ray passes alone (its direction three
    times)."""
    b0 = b1 = b2 = np.inf
    i0 = i1 = i2 = -1
    for axis in range(2):  # horizontal lines (y = c), then vertical lines (x = c)
        if axis == 0:
            pn, pa, n0, a0, n1, a1, n2, a2 = py, px, dy0, dx0, dy1, dx1, dy2, dx2
        else:
            pn, pa, n0, a0, n1, a1, n2, a2 = px, py, dx0, dy0, dx1, dy1, dx2, dy2
        s0, s1, s2 = _side(n0), _side(n1), _side(n2)
        if s0 == s1 == s2:
            if s0 != 0:
                b0, i0, b1, i1, b2, i2 = _fan_axis(pn, pa, n0, a0, n1, a1, n2, a2, c, lo, hi,
                                                   idx, off, g, 2 * axis + (1 if s0 < 0 else 0),
                                                   b0, i0,
                                                   b1, i1, b2, i2)
            continue
        for q in range(3):
            s, dn, da, b, i = (s0, n0, a0, b0, i0) if q == 0 else (
                (s1, n1, a1, b1, i1) if q == 1 else (s2, n2, a2, b2, i2))
            if s != 0:
                b, i, _, _, _, _ = _fan_axis(pn, pa, dn, da, dn, da, dn, da, c, lo, hi, idx,
                                             off, g, 2 * axis + (1 if s < 0 else 0), b, i, b, i,
                                             b, i)
            if q == 0:
                b0, i0 = b, i
            elif q == 1:
                b1, i1 = b, i
            else:
                b2, i2 = b, i
    return b0, b1, b2


_SEL_CACHE: weakref.WeakKeyDictionary[object, tuple] = weakref.WeakKeyDictionary()


def readonly(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (its base keeps its flags). The kernels get the map's arrays
    read-only whatever their source (a WallMap's are read-only, a WallBatch's are not): numba
    compiles a kernel once per argument type, and read-only is part of the type (the fused
    kernel takes ~70 s to compile)."""
    v = a.view()
    v.flags.writeable = False
    return v


def line_selection(walls: Walls) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For the numba sweeps: lines (B, L, 4) contiguous, the valid rows of each group first
    (B, L) int64, and their count (B,) int64 (cached per walls object)."""
    out = _SEL_CACHE.get(walls)
    if out is None:
        carried = _carried(walls, _SEL_CACHE, line_selection, slice(1, 3))
        if carried is not None:
            out = (readonly(np.ascontiguousarray(walls.lines)), *carried)
            _SEL_CACHE[walls] = out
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


def _nearest2_impl(px, py, lines, g, rows, nrows):  # pragma: no cover
    """numba: the squared distance [m^2] from the point (px, py) to the nearest of the lines
    ``rows[:nrows]`` of group g (inf with none), the scalar twin of
    ``model.geometry.circle_clearance`` squared. A segment at c across, [lo, hi] along, is
    sqrt(across^2 + beyond^2) away, ``beyond`` the distance along it past its nearer end (0
    between its ends). Squares are compared and the caller takes one root (a hypot per line
    cost the step ~10 %; the root of the sum differs from hypot by an ulp at most)."""
    best = np.inf
    for m in range(nrows):
        k = rows[m]
        if lines[g, k, 0] == 0.0:  # horizontal: across = y, along = x
            across, along = py - lines[g, k, 1], px
        else:
            across, along = px - lines[g, k, 1], py
        beyond = max(max(lines[g, k, 2] - along, along - lines[g, k, 3]), 0.0)
        best = min(best, across * across + beyond * beyond)
    return best


_inline = numba.njit(cache=True, inline="always")
_first_ahead = _inline(_first_ahead_impl)
_cast_one = _inline(_cast_one_impl)
_side = _inline(_side_impl)
_fan_axis = _inline(_fan_axis_impl)
_cast_three = _inline(_cast_three_impl)
_sweep_sel = _inline(_sweep_sel_impl)
_nearest2 = _inline(_nearest2_impl)
