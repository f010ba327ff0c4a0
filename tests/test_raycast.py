"""Ray casting (eq. 6-8) and swept-circle collisions against wall lines: the model tier
(``model.geometry``, numpy) and the engine's per-beam and per-circle rows
(``engine.geometry._cast_one`` / ``_sweep_sel``, driven here by small compiled loops), each
against hand-computed values, a brute force written independently, and each other."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omni_env.engine.geometry import (
    _cast_one,
    _cast_three,
    _sweep_sel,
    line_selection,
    prepared,
)
from omni_env.model import geometry
from omni_env.model.geometry import WallBatch, circle_clearance, sensor_rays
from omni_env.wallmap import WallMap

BACKENDS = ["model", "engine"]


@numba.njit
def _engine_casts(ox, oy, ux, uy, c, lo, hi, idx, off, max_range, dist, line):
    for g in range(ox.shape[0]):
        for r in range(ox.shape[1]):
            best, bi = _cast_one(ox[g, r], oy[g, r], ux[g, r], uy[g, r], c, lo, hi, idx, off, g)
            ok = best <= max_range and bi >= 0
            dist[g, r] = best if ok else np.inf
            line[g, r] = bi if ok else -1


@numba.njit
def _engine_fans(ox, oy, ux, uy, c, lo, hi, idx, off, dist):
    # rays [3 i, 3 i + 3) of each group share their origin: cast together by _cast_three
    for g in range(ox.shape[0]):
        for r in range(0, ox.shape[1], 3):
            dist[g, r], dist[g, r + 1], dist[g, r + 2] = _cast_three(
                ox[g, r], oy[g, r], ux[g, r], uy[g, r], ux[g, r + 1], uy[g, r + 1], ux[g, r + 2],
                uy[g, r + 2], c, lo, hi, idx, off, g)


@numba.njit
def _engine_sweeps(px, py, qx, qy, radius, lines, sel, nsel, t, nrm):
    for g in range(px.shape[0]):
        for r in range(px.shape[1]):
            t[g, r], nrm[g, r, 0], nrm[g, r, 1] = _sweep_sel(px[g, r], py[g, r], qx[g, r],
                                                             qy[g, r], radius, lines, g, sel[g],
                                                             nsel[g])


def _groups(shape: tuple[int, ...], walls) -> tuple[int, int]:
    if isinstance(walls, WallBatch):
        if not shape or shape[0] != walls.n_envs:
            raise ValueError("a WallBatch needs a leading dimension of its size")
        return walls.n_envs, int(np.prod(shape[1:], dtype=np.int64))
    if not isinstance(walls, WallMap):
        raise TypeError("walls must be a WallMap or WallBatch")
    return 1, int(np.prod(shape, dtype=np.int64))


def cast_rays(origins, angles, walls, max_range=np.inf, backend="model"):
    """The model's cast_rays, or the same rays through the engine's _cast_one."""
    if backend == "model":
        return geometry.cast_rays(origins, angles, walls, max_range)
    o, a = np.asarray(origins, dtype=float), np.asarray(angles, dtype=float)
    if o.shape[:-1] != a.shape:
        raise ValueError("origins (..., 2) and angles (...)")
    b, r = _groups(a.shape, walls)
    dist, line = np.empty((b, r)), np.empty((b, r), dtype=np.int64)
    _engine_casts(o[..., 0].reshape(b, r), o[..., 1].reshape(b, r), np.cos(a).reshape(b, r),
                  np.sin(a).reshape(b, r), *prepared(walls), float(max_range), dist, line)
    return dist.reshape(a.shape), line.reshape(a.shape)


def sweep_circle(centres, deltas, radius, walls, backend="model"):
    """The model's sweep_circle, or the same circles through the engine's _sweep_sel."""
    if backend == "model":
        return geometry.sweep_circle(centres, deltas, radius, walls)
    p, dp = np.asarray(centres, dtype=float), np.asarray(deltas, dtype=float)
    shape = p.shape[:-1]
    b, r = _groups(shape, walls)
    t, nrm = np.empty((b, r)), np.empty((b, r, 2))
    _engine_sweeps(p[..., 0].reshape(b, r), p[..., 1].reshape(b, r), dp[..., 0].reshape(b, r),
                   dp[..., 1].reshape(b, r), float(radius), *line_selection(walls), t, nrm)
    return t.reshape(shape), nrm.reshape(shape + (2,))


def room_with_block() -> WallMap:
    """Room interior [0, 2] x [0, 2] and a block [0.8, 1.2]^2 (faces seen from outside)."""
    horizontal = [
        (0.0, 0.0, 2.0, 0),  # 0: floor wall's top face, seen by beams moving -y
        (2.0, 0.0, 2.0, 1),  # 1: top wall's bottom face, seen by beams moving +y
        (0.8, 0.8, 1.2, 1),  # 2: block bottom
        (1.2, 0.8, 1.2, 0),  # 3: block top
    ]
    vertical = [
        (0.0, 0.0, 2.0, 0),  # 4: left wall's right face, seen by beams moving -x
        (2.0, 0.0, 2.0, 1),  # 5: right wall's left face, seen by beams moving +x
        (0.8, 0.8, 1.2, 1),  # 6: block left
        (1.2, 0.8, 1.2, 0),  # 7: block right
    ]
    return WallMap.from_rows(horizontal, vertical)


WALLS = room_with_block()

# (origin, angle, expected distance, expected line)
CASES = [
    ((0.2, 1.0), 0.0, 0.6, 6),  # straight at the block's left face
    ((0.2, 0.2), 0.0, 1.8, 5),  # below the block: the right wall
    ((1.9, 1.0), math.pi, 0.7, 7),  # moving -x: the block's right face
    ((1.0, 0.2), math.pi / 2, 0.6, 2),  # straight up: the block's bottom
    ((1.0, 1.9), -math.pi / 2, 0.7, 3),  # straight down: the block's top
    ((0.2, 0.8), 0.0, 0.6, 6),  # along the bottom face's line: hits the left face's end
    ((0.2, 1.2 + 1e-6), 0.0, 1.8, 5),  # grazing just past the block's top corner
    ((0.2, 1.2 - 1e-6), 0.0, 0.6, 6),  # grazing just inside it
    ((0.5, 0.0), 0.0, 1.5, 5),  # along the floor line: parallel lines are never hit
    ((1.0, 1.0), 0.0, 1.0, 5),  # from inside the block: its faces are seen only from outside
    ((3.0, 1.0), math.pi, 1.8, 7),  # from outside the room: the room's walls are invisible
    ((0.8, 1.0), 0.0, 0.0, 6),  # sensor on the face, looking into it: distance 0
    ((0.2, 1.0), math.atan2(0.2, 0.6), math.hypot(0.6, 0.2), 6),  # oblique, hits the end y=1.2
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("origin,angle,dist,line", CASES)
def test_hand_computed_hits(backend, origin, angle, dist, line) -> None:
    d, k = cast_rays(np.array(origin), np.array(angle), WALLS, backend=backend)
    assert d.shape == () and k.shape == ()
    assert float(d) == pytest.approx(dist, abs=1e-12)
    assert int(k) == line


@pytest.mark.parametrize("backend", BACKENDS)
def test_corner_and_ties(backend) -> None:
    # into the block's corner (0.8, 0.8): either face, at the corner's distance
    d, k = cast_rays(np.array([0.2, 0.2]), np.array(math.pi / 4), WALLS, backend=backend)
    assert float(d) == pytest.approx(0.6 * math.sqrt(2)) and int(k) in (2, 6)
    # two coincident lines: an exact tie goes to the lower index
    twin = WallMap.from_rows(vertical=[(1.0, 0.0, 1.0, 1), (1.0, 0.5, 2.0, 1)])
    d, k = cast_rays(np.array([[0.0, 0.7], [0.0, 1.5]]), np.zeros(2), twin, backend=backend)
    np.testing.assert_allclose(d, [1.0, 1.0])
    np.testing.assert_array_equal(k, [0, 1])
    twin_h = WallMap.from_rows(horizontal=[(1.0, 0.0, 1.0, 1), (1.0, 0.5, 2.0, 1)])
    d, k = cast_rays(np.array([[0.7, 0.0], [1.5, 0.0]]), np.full(2, math.pi / 2), twin_h,
                     backend=backend)
    np.testing.assert_allclose(d, [1.0, 1.0])
    np.testing.assert_array_equal(k, [0, 1])
    # a horizontal and a vertical line through one point: the lower index, whatever the order
    cross = WallMap.from_rows(horizontal=[(1.0, 0.0, 2.0, 1)], vertical=[(1.0, 0.0, 2.0, 1)])
    d, k = cast_rays(np.array([0.0, 0.0]), np.array(math.pi / 4), cross, backend=backend)
    assert int(k) in (0, 1) and float(d) == pytest.approx(math.sqrt(2))


@pytest.mark.parametrize("backend", BACKENDS)
def test_no_hit_and_max_range(backend) -> None:
    d, k = cast_rays(np.array([[3.0, 1.0], [0.2, 0.2]]), np.array([0.0, 0.0]), WALLS,
                     backend=backend)
    assert d[0] == np.inf and k[0] == -1
    assert d[1] == pytest.approx(1.8)
    d, k = cast_rays(np.array([0.2, 0.2]), np.array(0.0), WALLS, max_range=1.0, backend=backend)
    assert d == np.inf and k == -1
    d, k = cast_rays(np.zeros((0, 2)), np.zeros(0), WALLS, backend=backend)
    assert d.shape == (0,) and k.dtype == np.int64
    d, k = cast_rays(np.array([0.5, 0.5]), np.array(0.3), WallMap.from_rows(), backend=backend)
    assert d == np.inf and k == -1


def test_visibility_flag_decides() -> None:
    # one vertical line x = 1; VFL2R: only beams moving +x see it
    seen_from_left = WallMap.from_rows(vertical=[(1.0, -1.0, 1.0, 1)])
    seen_from_right = WallMap.from_rows(vertical=[(1.0, -1.0, 1.0, 0)])
    o = np.array([[0.0, 0.0], [2.0, 0.0]])
    a = np.array([0.0, math.pi])
    d, _ = cast_rays(o, a, seen_from_left)
    assert d[0] == pytest.approx(1.0) and d[1] == np.inf
    d, _ = cast_rays(o, a, seen_from_right)
    assert d[0] == np.inf and d[1] == pytest.approx(1.0)


def test_sensor_rays_rotate_then_offset() -> None:
    mounts = np.array([[0.08, 0.03, 0.0], [0.0, 0.0, math.pi / 2]])
    o, a = sensor_rays(np.array([1.0, 2.0, math.pi / 2]), mounts)
    np.testing.assert_allclose(o, [[1.0 - 0.03, 2.0 + 0.08], [1.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(a, [math.pi / 2, math.pi])
    o, a = sensor_rays(np.zeros((4, 5, 3)), mounts)
    assert o.shape == (4, 5, 2, 2) and a.shape == (4, 5, 2)
    with pytest.raises(ValueError):
        sensor_rays(np.zeros(2), mounts)


def test_bad_shapes_raise() -> None:
    with pytest.raises(ValueError):
        cast_rays(np.zeros((3, 2)), np.zeros(4), WALLS)
    with pytest.raises(TypeError):
        cast_rays(np.zeros((3, 2)), np.zeros(3), "walls")  # type: ignore[arg-type]


# --- brute force, written independently: general 2-D ray/segment intersection by cross products


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def brute_force(origin, angle, walls: WallMap, shrink: float) -> float:
    """Lowest distance to a visible segment, each segment's extent changed by -shrink at both ends."""
    p = np.asarray(origin, dtype=float)
    r = np.array([math.cos(angle), math.sin(angle)])
    best = math.inf
    for seg, vis, row in zip(walls.segments(), walls.visible_from_low, walls.lines):
        q0, q1 = np.array(seg[0]), np.array(seg[1])
        s = q1 - q0
        length = float(np.hypot(*s))
        # normal of the side the beam must come from: -e_normal if visible from low
        e_normal = np.array([0.0, 1.0]) if row[0] == 0 else np.array([1.0, 0.0])
        facing = -e_normal if vis else e_normal
        if float(np.dot(r, facing)) >= -1e-12:
            continue
        denom = _cross(r, s)
        if abs(denom) < 1e-12 * length:
            continue
        t = _cross(q0 - p, s) / denom
        u = _cross(q0 - p, r) / denom  # fraction along the segment
        along = u * length
        if t >= 0.0 and shrink <= along <= length - shrink:
            best = min(best, t)
    return best


coord = st.floats(0.0, 2.0, allow_nan=False).map(lambda v: round(v, 2))


@st.composite
def wall_maps(draw, max_lines=8):
    n = draw(st.integers(1, max_lines))
    h, v = [], []
    for _ in range(n):
        c, a, b = draw(coord), draw(coord), draw(coord)
        lo, hi = min(a, b), max(a, b) + 0.05
        row = (c, lo, hi, draw(st.booleans()))
        (h if draw(st.booleans()) else v).append(row)
    return WallMap.from_rows(h, v)


@settings(max_examples=150, deadline=None)
@given(
    walls=wall_maps(),
    ox=st.floats(-0.5, 2.5),
    oy=st.floats(-0.5, 2.5),
    angle=st.floats(-math.pi, math.pi),
)
def test_property_vs_brute_force(walls, ox, oy, angle) -> None:
    for backend in BACKENDS:
        d, k = cast_rays(np.array([ox, oy]), np.array(angle), walls, backend=backend)
        loose = brute_force((ox, oy), angle, walls, -1e-7)  # extents grown: lower bound
        strict = brute_force((ox, oy), angle, walls, 1e-7)  # extents shrunk: upper bound
        assert loose - 1e-9 <= float(d) <= strict + 1e-9
        if math.isfinite(float(d)):
            only = WallMap(walls.lines[[int(k)]], walls.visible_from_low[[int(k)]])
            assert brute_force((ox, oy), angle, only, -1e-7) == pytest.approx(float(d), abs=1e-9)
        else:
            assert int(k) == -1


@settings(max_examples=80, deadline=None)
@given(
    walls=wall_maps(max_lines=40),  # sets of more than 8 lines: the cast's binary search
    ox=coord,  # on the 1 cm grid of the lines: beams from exactly on a line's coordinate
    oy=coord,
    angle=st.floats(-math.pi, math.pi),
)
def test_property_many_lines_engine_equals_model(walls, ox, oy, angle) -> None:
    d_np, k_np = cast_rays(np.array([ox, oy]), np.array(angle), walls, backend="model")
    for backend in BACKENDS:
        d, k = cast_rays(np.array([ox, oy]), np.array(angle), walls, backend=backend)
        assert int(k) == int(k_np) and float(d) == pytest.approx(float(d_np), abs=1e-12)
        loose = brute_force((ox, oy), angle, walls, -1e-7)
        strict = brute_force((ox, oy), angle, walls, 1e-7)
        assert loose - 1e-9 <= float(d) <= strict + 1e-9


def test_engine_equals_model_big_maze() -> None:
    # a 14 x 14 maze: ~70 lines per cast set, the binary search to the first line ahead
    from omni_env.maze import maze_to_world, random_maze

    walls = maze_to_world(random_maze(np.random.default_rng(3), 14, 14, 0.1)).walls
    rng = np.random.default_rng(4)
    o = rng.uniform(-0.1, 2.6, (3000, 2))
    o[:1000] = np.round(o[:1000], 2)  # many beams from exactly on a line's coordinate
    o[1000:1200, 0] = walls.lines[rng.integers(0, len(walls.lines), 200), 1]
    a = rng.uniform(-4, 4, 3000)
    a[:300] = rng.integers(-4, 5, 300) * (math.pi / 2)  # axis-parallel beams
    d_np, k_np = cast_rays(o, a, walls, backend="model")
    d_nb, k_nb = cast_rays(o, a, walls, backend="engine")
    np.testing.assert_array_equal(k_np, k_nb)
    np.testing.assert_allclose(d_np, d_nb, rtol=0, atol=1e-12)


@pytest.mark.parametrize("big", [False, True])
def test_three_rays_from_one_origin_equal_single_casts(big) -> None:
    # a beam cone's rays cast together (_cast_three): each exactly _cast_one's distance, and
    # the model's; cones across an axis direction (rays selecting different cast sets), exact
    # axis rays, repeated rays and origins on a line's coordinate included
    from omni_env.maze import maze_to_world, random_maze

    walls = maze_to_world(random_maze(np.random.default_rng(3), 14, 14, 0.1)).walls if big \
        else WALLS
    rng = np.random.default_rng(6)
    n = 3000
    o = rng.uniform(-0.1, 2.3, (n, 2))
    o[: n // 4] = np.round(o[: n // 4], 2)
    axis = rng.uniform(-4, 4, n)
    axis[: n // 3] = rng.integers(-4, 5, n // 3) * (math.pi / 2) + rng.uniform(-0.03, 0.03, n // 3)
    half = rng.choice([0.0, 1e-13, 0.01, 0.026, 0.05], n)
    a = axis[:, None] + half[:, None] * np.array([-1.0, 0.0, 1.0])
    a[::7, 2] = a[::7, 1]  # a cone's last three repeating its last ray
    origins = np.repeat(o[:, None], 3, axis=1).reshape(1, -1, 2)
    angles = a.reshape(1, -1)
    ux, uy = np.cos(angles), np.sin(angles)
    fan = np.empty(angles.shape)
    _engine_fans(origins[..., 0].copy(), origins[..., 1].copy(), ux, uy, *prepared(walls), fan)
    single, _ = cast_rays(origins, angles, walls, backend="engine")
    model, _ = cast_rays(origins, angles, walls, backend="model")
    np.testing.assert_array_equal(fan, single)
    np.testing.assert_allclose(fan, model, rtol=0, atol=1e-12)
    assert np.isfinite(fan).mean() > 0.5


def random_rays(rng: np.random.Generator, shape: tuple[int, ...]) -> tuple[np.ndarray, ...]:
    return rng.uniform(-0.2, 2.2, shape + (2,)), rng.uniform(-4, 4, shape)


def test_engine_equals_model_large_batch() -> None:
    rng = np.random.default_rng(5)
    o, a = random_rays(rng, (700, 6))
    d_np, k_np = cast_rays(o, a, WALLS, backend="model")
    d_nb, k_nb = cast_rays(o, a, WALLS, backend="engine")
    np.testing.assert_array_equal(k_np, k_nb)
    np.testing.assert_allclose(d_np, d_nb, rtol=0, atol=1e-12)
    d, _ = cast_rays(o, a, WALLS, max_range=0.5, backend="engine")
    assert np.all((d <= 0.5) | np.isinf(d))


@pytest.mark.parametrize("backend", BACKENDS)
def test_wall_batch_matches_per_map(backend) -> None:
    rng = np.random.default_rng(6)
    maps = [WALLS, WallMap.from_rows([(1.0, 0.0, 2.0, 1)], [(1.5, 0.0, 2.0, 0)]), WallMap.from_rows()]
    batch = WallBatch.stack(maps)
    assert batch.lines.shape == (3, 8, 4)
    o, a = random_rays(rng, (3, 50))
    d, k = cast_rays(o, a, batch, backend=backend)
    for i, m in enumerate(maps):
        di, ki = cast_rays(o[i], a[i], m, backend=backend)
        np.testing.assert_array_equal(k[i], ki)
        np.testing.assert_allclose(d[i], di, atol=1e-12)
        assert len(batch.map(i)) == len(m)
    with pytest.raises(ValueError):
        cast_rays(o[:2], a[:2], batch, backend=backend)


# --- collisions


@pytest.mark.parametrize("backend", BACKENDS)
def test_sweep_face_contact(backend) -> None:
    # radius 0.1 moving +x towards the block's left face x = 0.8: contact at centre x = 0.7
    t, n = sweep_circle(np.array([0.5, 1.0]), np.array([1.0, 0.0]), 0.1, WALLS, backend=backend)
    assert float(t) == pytest.approx(0.2)
    np.testing.assert_allclose(n, [-1.0, 0.0])
    # moving away, or no wall within reach: free
    t, n = sweep_circle(np.array([0.5, 1.0]), np.array([-0.1, 0.0]), 0.1, WALLS, backend=backend)
    assert float(t) == 1.0 and np.all(n == 0.0)
    # touching: sliding along is free, pushing in is blocked at once
    p = np.array([0.7, 1.0])
    t, _ = sweep_circle(p, np.array([0.0, 0.1]), 0.1, WALLS, backend=backend)
    assert float(t) == 1.0
    t, _ = sweep_circle(p, np.array([0.05, 0.05]), 0.1, WALLS, backend=backend)
    assert float(t) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sweep_corner_and_long_moves(backend) -> None:
    # diagonal towards the block's corner (0.8, 0.8): contact on the end cap
    t, n = sweep_circle(np.array([0.7, 0.7]), np.array([0.1, 0.1]), 0.1, WALLS, backend=backend)
    assert float(t) == pytest.approx(1.0 - math.sqrt(0.5))
    np.testing.assert_allclose(n, [-math.sqrt(0.5), -math.sqrt(0.5)], atol=1e-9)
    # a 2 cm wall and a 1.5 m move in one step: stopped in front of it (no tunnelling)
    thin = WallMap.from_rows(vertical=[(1.0, 0.0, 1.0, 1), (1.02, 0.0, 1.0, 0)],
                             horizontal=[(0.0, 1.0, 1.02, 1), (1.0, 1.0, 1.02, 0)])
    t, n = sweep_circle(np.array([0.5, 0.5]), np.array([1.5, 0.0]), 0.09, thin, backend=backend)
    assert 0.5 + float(t) * 1.5 == pytest.approx(1.0 - 0.09)
    np.testing.assert_allclose(n, [-1.0, 0.0])


def test_sweep_engine_equals_model() -> None:
    rng = np.random.default_rng(7)
    p = rng.uniform(0.0, 2.0, (5000, 2))
    dp = rng.normal(scale=0.3, size=(5000, 2))
    t_np, n_np = sweep_circle(p, dp, 0.09, WALLS, backend="model")
    t_nb, n_nb = sweep_circle(p, dp, 0.09, WALLS, backend="engine")
    assert 100 < np.sum(t_np < 1.0) < 5000
    np.testing.assert_allclose(t_np, t_nb, atol=1e-12)
    np.testing.assert_allclose(n_np, n_nb, atol=1e-12)
    # after moving by t * dp no circle starting outside is closer than the radius
    start_ok = circle_clearance(p, WALLS) > 0.09
    end = p + t_np[:, None] * dp
    assert np.all(circle_clearance(end[start_ok], WALLS) >= 0.09 - 1e-9)


def test_circle_clearance() -> None:
    c = circle_clearance(np.array([[1.0, 0.5], [0.3, 1.0], [0.7, 0.7], [1.0, 1.0]]), WALLS)
    np.testing.assert_allclose(c, [0.3, 0.3, math.hypot(0.1, 0.1), 0.2])


@pytest.mark.parametrize("backend", BACKENDS)
def test_wall_batch_replace_rows_equals_restacking(backend) -> None:
    rng = np.random.default_rng(7)
    small = WallMap.from_rows([(1.0, 0.0, 2.0, 1)], [(1.5, 0.0, 2.0, 0)])
    big = WallMap(np.concatenate([WALLS.lines, [[1.0, 0.3, 0.0, 0.5]] * 3]),
                  np.concatenate([WALLS.visible_from_low, [True, False, True]]))
    maps = [WALLS, small, WallMap.from_rows(), small, WALLS]
    old = WallBatch.stack(maps)
    o, a = random_rays(rng, (5, 40))
    cast_rays(o, a, old, backend=backend)  # fill the kernel caches of the old batch
    sweep_circle(o, np.zeros_like(o), 0.1, old, backend=backend)
    for rows, new_maps in (([1, 2], [WALLS, small]), ([0], [big]), ([], [])):
        new = old.replace_rows(np.array(rows, dtype=np.int64), new_maps)
        full = list(maps)
        for i, m in zip(rows, new_maps):
            full[i] = m
        ref = WallBatch.stack(full, n_lines=max(old.lines.shape[1], *map(len, full)))
        np.testing.assert_array_equal(new.lines, ref.lines)
        np.testing.assert_array_equal(new.visible_from_low, ref.visible_from_low)
        np.testing.assert_array_equal(new.valid, ref.valid)
        d, k = cast_rays(o, a, new, backend=backend)
        d_ref, k_ref = cast_rays(o, a, ref, backend=backend)
        np.testing.assert_array_equal(k, k_ref)
        np.testing.assert_array_equal(d, d_ref)
        t, nrm = sweep_circle(o, o[::-1] - o, 0.1, new, backend=backend)
        t_ref, nrm_ref = sweep_circle(o, o[::-1] - o, 0.1, ref, backend=backend)
        np.testing.assert_array_equal(t, t_ref)
        np.testing.assert_array_equal(nrm, nrm_ref)
        assert not new.lines.flags.writeable
    with pytest.raises(ValueError):
        old.replace_rows(np.array([0, 1]), [WALLS])
