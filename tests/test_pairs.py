"""Pair estimates: eq. 9, 10 (generalized), 12 and the gates of section IV.D."""

import math

import numpy as np
import pytest

from omni_env.model.pairs import (
    PairGates,
    PairGeometry,
    pair_derivatives,
    pair_estimates,
    pair_solve,
)
from omni_env.robot import default_robot
from omni_env.wallmap import WallMap

LS = 0.03
# Fig. 16: one pair at angle 0 in the robot frame, sensor 1 at (0, +Ls), sensor 2 at (0, -Ls)
FIG16 = PairGeometry.from_mounts(np.array([[0.0, LS, 0.0], [0.0, -LS, 0.0]]), ((0, 1),))
# a vertical wall x = 1 seen from its left (VFL2R)
WALL_X1 = WallMap.from_rows(vertical=[(1.0, -5.0, 5.0, 1)])


def _estimate(d1, d2, walls=WALL_X1, geom=FIG16, expected=None, lines=(0, 0), var=(1e-6, 4e-6),
              gates=None):
    meas = np.array([d1, d2], dtype=float)
    exp = meas.copy() if expected is None else np.asarray(expected, dtype=float)
    return pair_estimates(meas, np.array(var), exp, np.array(lines), walls, geom,
                          PairGates() if gates is None else gates)


def test_fig16_square_to_wall():
    est = _estimate(0.30, 0.30)
    # eq. 9: theta = atan(0 / 0.06) = 0; eq. 10: x = 1 - 0.3 cos 0 = 0.7; y not observable
    np.testing.assert_allclose(est.z[0, [0, 2]], [0.7, 0.0], atol=1e-15)
    assert np.isnan(est.z[0, 1]) and est.var[0, 1] == np.inf
    assert est.accept[0].tolist() == [True, True]
    # eq. 12 at beta = 0: dtheta/dd = +-1/(2Ls), dx/dd = -1/2
    np.testing.assert_allclose(est.var[0, 2], (1e-6 + 4e-6) / 0.06**2, rtol=1e-12)
    np.testing.assert_allclose(est.var[0, 0], (1e-6 + 4e-6) / 4, rtol=1e-12)


def test_fig16_tilted_by_hand():
    # d1 - d2 = 0.06 = 2 Ls: theta = atan(1) = pi/4; x = 1 - 0.30 cos(pi/4) = 0.787868
    est = _estimate(0.33, 0.27)
    np.testing.assert_allclose(est.z[0, 2], math.pi / 4, rtol=1e-12)
    np.testing.assert_allclose(est.z[0, 0], 1.0 - 0.30 / math.sqrt(2), rtol=1e-12)
    # eq. 12 by hand: dtheta/dd1 = cos^2 / (2 Ls) = 0.5 / 0.06 = 8.3333
    # dx/dd1 = -cos/2 + dbar sin dtheta/dd1 = -0.353553 + 0.3 * 0.707107 * 8.3333 = 1.414214
    # dx/dd2 = -0.353553 - 1.767767 = -2.121320
    np.testing.assert_allclose(est.var[0, 2], 8.333333333**2 * (1e-6 + 4e-6), rtol=1e-9)
    np.testing.assert_allclose(est.var[0, 0], 1.4142136**2 * 1e-6 + 2.1213203**2 * 4e-6, rtol=1e-6)


def test_innovation_gate_by_hand():
    """Square to the wall at 0.30 m: x = 0.7 with var (1e-6 + 4e-6) / 4 = 1.25e-6 m^2, theta 0
    with var 5e-6 / 0.06^2 = 1.389e-3 rad^2. A prior x of 0.7 + 0.0032 with var 1e-6 gives a
    difference of 0.0032 against sqrt(2.25e-6) = 0.0015 (2.13 sigma): kept at 3 sigma, out at 2;
    a prior heading 0.12 rad off (3.22 sigma of sqrt(1.389e-3)) is out at 3 sigma while its
    position stays; inf (the default, the paper) gates nothing and needs no prior."""
    est = _estimate(0.30, 0.30, gates=PairGates(innovation=np.inf))
    assert est.accept[0].tolist() == [True, True]
    prior, pvar = np.array([0.7032, 5.0, 0.0]), np.array([1e-6, 1e-6, 0.0])

    def gated(g, prior=prior):
        meas = np.array([0.30, 0.30])
        return pair_estimates(meas, np.array([1e-6, 4e-6]), meas, np.array([0, 0]), WALL_X1,
                              FIG16, PairGates(innovation=g), prior, pvar)

    kept = gated(3.0)
    assert kept.accept[0].tolist() == [True, True]
    np.testing.assert_allclose(kept.z[0, [0, 2]], [0.7, 0.0], atol=1e-15)
    out = gated(2.0)
    assert out.accept[0].tolist() == [True, False]  # (angle, position)
    assert np.isnan(out.z[0, 0]) and out.var[0, 0] == np.inf and out.cross[0] == 0.0
    turned = gated(3.0, np.array([0.7, 5.0, 0.12]))
    assert turned.accept[0].tolist() == [False, True]
    assert np.isnan(turned.z[0, 2]) and turned.var[0, 2] == np.inf
    with pytest.raises(ValueError, match="innovation needs the prior"):
        pair_estimates(np.array([0.3, 0.3]), np.array([1e-6, 4e-6]), np.array([0.3, 0.3]),
                       np.array([0, 0]), WALL_X1, FIG16, PairGates(innovation=3.0))
    with pytest.raises(ValueError, match="positive"):
        PairGates(innovation=0.0)


def _rot(p, k):
    a = k * math.pi / 2
    c, s = round(math.cos(a)), round(math.sin(a))
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


# the Fig. 16 wall rotated by k * 90 degrees about the origin: (map row kind, row)
ROTATED_WALLS = {
    0: WallMap.from_rows(vertical=[(1.0, -5.0, 5.0, 1)]),  # x = 1, hit towards +x
    1: WallMap.from_rows(horizontal=[(1.0, -5.0, 5.0, 1)]),  # y = 1, hit towards +y
    2: WallMap.from_rows(vertical=[(-1.0, -5.0, 5.0, 0)]),  # x = -1, hit towards -x
    3: WallMap.from_rows(horizontal=[(-1.0, -5.0, 5.0, 0)]),  # y = -1, hit towards -y
}


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_fig16_rotated_to_each_wall(k):
    # the Fig. 16 robot at (0.7, 0.2, 0.1) rotated with its wall: the readings do not change
    theta = 0.1
    d1 = (0.3 + LS * math.sin(theta)) / math.cos(theta)
    d2 = (0.3 - LS * math.sin(theta)) / math.cos(theta)
    est = _estimate(d1, d2, walls=ROTATED_WALLS[k])
    pos = _rot((0.7, 0.2), k)
    comp = 0 if k % 2 == 0 else 1  # the coordinate normal to the wall
    np.testing.assert_allclose(est.z[0, comp], pos[comp], atol=1e-12)
    assert np.isnan(est.z[0, 1 - comp]) and est.var[0, 1 - comp] == np.inf
    want = math.remainder(theta + k * math.pi / 2, 2 * math.pi)
    np.testing.assert_allclose(math.remainder(est.z[0, 2] - want, 2 * math.pi), 0.0, atol=1e-12)


def _exact_distances(pose, mounts, axis, c, vis_low):
    """Independent ray / infinite-line intersection for each mount (world frame)."""
    x, y, th = pose
    out = []
    for mx, my, ma in mounts:
        px = x + math.cos(th) * mx - math.sin(th) * my
        py = y + math.sin(th) * mx + math.cos(th) * my
        u = (math.cos(th + ma), math.sin(th + ma))
        p, uu = (px, u[0]) if axis == 1 else (py, u[1])
        d = (c - p) / uu
        assert d > 0 and (uu > 0) == vis_low
        out.append(d)
    return out


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_off_centre_pairs_at_any_angle_recover_the_pose(k):
    rng = np.random.default_rng(k)
    walls = ROTATED_WALLS[k]
    axis, c = walls.lines[0, 0], walls.lines[0, 1]
    vis = bool(walls.visible_from_low[0])
    psi = k * math.pi / 2
    for _ in range(50):
        a = rng.uniform(-math.pi, math.pi)  # pair axis in the robot frame
        e, w = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
        centre = rng.uniform(-0.1, 0.1, 2)  # off-centre, both along and across the axis
        ls = rng.uniform(0.01, 0.05)
        l1, l2 = rng.uniform(-0.01, 0.01, 2)  # sensors staggered along the beam
        mounts = np.array([[*(centre + ls * w + l1 * e), a], [*(centre - ls * w + l2 * e), a]])
        geom = PairGeometry.from_mounts(mounts, ((0, 1),))
        beta = rng.uniform(-0.6, 0.6)
        theta = psi - a + beta
        pos = _rot((0.5, rng.uniform(-0.5, 0.5)), k)  # 0.5 m from the wall
        pose = (pos[0], pos[1], theta)
        d = _exact_distances(pose, mounts, axis, c, vis)
        est = pair_estimates(
            np.array(d), np.full(2, 1e-6), np.array(d), np.zeros(2, int), walls, geom
        )
        comp = 1 - int(axis)  # vertical wall -> x, horizontal -> y
        np.testing.assert_allclose(est.z[0, comp], pose[comp], atol=1e-12)
        dth = math.remainder(est.z[0, 2] - theta, 2 * math.pi)
        assert abs(dth) < 1e-12


def test_default_robot_geometry():
    g = PairGeometry.from_robot(default_robot())
    np.testing.assert_allclose(g.axis, np.radians([0, 120, -120]), atol=1e-15)
    np.testing.assert_allclose(g.half_spacing, LS, rtol=1e-12)
    np.testing.assert_allclose(g.centre_along, 0.08, rtol=1e-12)
    np.testing.assert_allclose(g.centre_lateral, 0.0, atol=1e-15)
    np.testing.assert_allclose([g.along_first, g.along_second], 0.0, atol=1e-15)


def test_bad_geometry_is_rejected():
    with pytest.raises(ValueError, match="parallel"):
        PairGeometry.from_mounts(np.array([[0, 0.03, 0.0], [0, -0.03, 0.1]]), ((0, 1),))
    with pytest.raises(ValueError, match="laterally"):
        PairGeometry.from_mounts(np.array([[0, 0.0, 0.0], [0.01, 0.0, 0.0]]), ((0, 1),))
    with pytest.raises(ValueError, match="out of range"):
        PairGeometry.from_mounts(np.zeros((2, 3)), ((0, 2),))


def test_corner_two_walls_rejected():
    # an inner corner: sensor 1 expects the wall x = 1 (line 0), sensor 2 y = -0.02 (line 1)
    walls = WallMap.from_rows(horizontal=[(-0.02, 0.0, 1.0, 0)], vertical=[(1.0, -0.02, 2.0, 1)])
    est = _estimate(0.3, 0.3, walls=walls, lines=(1, 0))
    assert not est.accept.any()
    assert np.all(est.var == np.inf) and np.all(np.isnan(est.z))
    assert est.line[0] == -1


def test_no_wall_or_invalid_reading_rejected():
    assert not _estimate(0.3, 0.3, lines=(-1, -1)).accept.any()
    assert not _estimate(0.3, np.nan, expected=(0.3, 0.3)).accept.any()
    assert not _estimate(0.3, 0.3, expected=(0.3, np.inf)).accept.any()


@pytest.mark.parametrize("sensor", [0, 1])
def test_paper_gates_just_over_each(sensor):
    gates = PairGates()  # the default: the paper's two gates, independent
    assert not gates.position_needs_angle
    eps = 1e-6
    for offset, want in [
        (gates.angle - eps, [True, True]),
        (gates.angle + eps, [False, True]),  # just over the 1.2 cm gate: angle rejected
        (-(gates.angle + eps), [False, True]),
        (gates.position - eps, [False, True]),
        (gates.position + eps, [False, False]),  # just over the 5 cm gate: both rejected
        (-(gates.position + eps), [False, False]),
    ]:
        expected = np.array([0.3, 0.3])
        meas = expected.copy()
        meas[sensor] += offset
        est = pair_estimates(
            meas, np.full(2, 1e-6), expected, np.zeros(2, int), WALL_X1, FIG16, gates
        )
        assert est.accept[0].tolist() == want, offset
        assert np.isfinite(est.var[0, 2]) == want[0]
        assert np.isfinite(est.var[0, 0]) == want[1]


@pytest.mark.parametrize("sensor", [0, 1])
def test_position_needs_angle_option(sensor):
    eps = 1e-6
    for offset, want in [
        (0.012 - eps, [True, True]),
        (0.012 + eps, [False, False]),
        (0.03, [False, False]),
        (0.05 + eps, [False, False]),
    ]:
        expected = np.array([0.3, 0.3])
        meas = expected.copy()
        meas[sensor] -= offset
        est = _estimate(*meas, expected=expected, gates=PairGates(position_needs_angle=True))
        assert est.accept[0].tolist() == want, offset
        assert np.all(np.isfinite(est.var[0, [0, 2]]) == want[0])


def test_gates_must_be_positive():
    with pytest.raises(ValueError):
        PairGates(angle=0.0)


def test_eq12_derivatives_vs_finite_differences():
    rng = np.random.default_rng(7)
    h = 1e-7
    for _ in range(200):
        d1, d2 = rng.uniform(0.07, 1.0, 2)
        geo = (
            rng.uniform(0.01, 0.05) * rng.choice([-1, 1]),  # Ls
            *rng.uniform(-0.01, 0.01, 2),  # l1, l2
            *rng.uniform(-0.1, 0.1, 2),  # c_e, c_w
            rng.choice([-1.0, 1.0]),  # s
        )
        db1, db2, dq1, dq2 = pair_derivatives(d1, d2, *geo)
        b_p1, q_p1 = pair_solve(d1 + h, d2, *geo, 0.5)
        b_m1, q_m1 = pair_solve(d1 - h, d2, *geo, 0.5)
        b_p2, q_p2 = pair_solve(d1, d2 + h, *geo, 0.5)
        b_m2, q_m2 = pair_solve(d1, d2 - h, *geo, 0.5)
        np.testing.assert_allclose(db1, (b_p1 - b_m1) / (2 * h), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(db2, (b_p2 - b_m2) / (2 * h), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(dq1, (q_p1 - q_m1) / (2 * h), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(dq2, (q_p2 - q_m2) / (2 * h), rtol=1e-6, atol=1e-7)


def test_batched_over_robots_equals_one_at_a_time():
    rng = np.random.default_rng(3)
    robot = default_robot()
    geom = PairGeometry.from_robot(robot)
    walls = WallMap.from_rows(
        horizontal=[(0.0, 0.0, 2.0, 0), (1.0, 0.0, 2.0, 1)],
        vertical=[(0.0, 0.0, 1.0, 0), (2.0, 0.0, 1.0, 1)],
    )
    shape = (4, 5)
    exp = rng.uniform(0.1, 0.5, shape + (6,))
    meas = exp + rng.normal(0, 0.01, exp.shape)
    meas[0, 0, 3] = np.nan
    lines = rng.integers(0, 4, shape + (6,))
    lines[..., 1] = lines[..., 0]  # pair 0 always agrees on its wall
    var = rng.uniform(1e-7, 1e-5, exp.shape)
    est = pair_estimates(meas, var, exp, lines, walls, geom)
    assert est.z.shape == shape + (3, 3) and est.accept.shape == shape + (3, 2)
    for idx in np.ndindex(*shape):
        one = pair_estimates(meas[idx], var[idx], exp[idx], lines[idx], walls, geom)
        np.testing.assert_array_equal(one.z, est.z[idx])
        np.testing.assert_array_equal(one.var, est.var[idx])
        np.testing.assert_array_equal(one.accept, est.accept[idx])
    assert est.accept[..., 0, 1].any()


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match="shape mismatch"):
        pair_estimates(np.zeros(2), np.zeros(3), np.zeros(2), np.zeros(2, int), WALL_X1, FIG16)


def test_expected_readings_and_a_real_corner_in_paper_maze():
    from conftest import WORLDS

    from omni_env.localization import LocalizerModel, absolute_pose, expected_readings
    from omni_env.world_xml import load_world

    world = load_world(WORLDS / "paper_maze.xml")
    mounts = world.robot.sensor_array()
    # at (0.5, 0.5, 0) pair 0's sensors sit at (0.58, 0.53) and (0.58, 0.47), beams along +x:
    # sensor 0 hits the island tab's left face x = 0.9 (y 0.5..0.6) at 0.32 m, sensor 1 passes
    # under the tab and hits the east wall x = 2.0 at 1.42 m: a corner, two walls
    d, line = expected_readings(np.array([0.5, 0.5, 0.0]), mounts, world.walls)
    np.testing.assert_allclose(d[:2], [0.32, 1.42], atol=1e-12)
    rows = world.walls.lines[line[:2]]
    np.testing.assert_array_equal(rows[:, :2], [[1, 0.9], [1, 2.0]])
    # pair 2 (-120 deg) sees the south wall y = 0 from above: sensor 4 at y = 0.5 - 0.0843 -> d =
    # 0.4157 / cos(30 deg) = 0.48
    a = math.radians(-120)
    y4 = 0.5 + 0.08 * math.sin(a) + 0.03 * math.cos(a)  # centre + Ls * lateral (-sin a, cos a)
    np.testing.assert_allclose(d[4], y4 / math.cos(math.radians(30)), atol=1e-12)
    from omni_env.localization import LocalizerConfig

    ungated = LocalizerConfig(gates=PairGates(noise_ratio=np.inf))  # every valid reading
    model = LocalizerModel.from_robot(world.robot, ungated)
    fix = absolute_pose(np.array([0.5, 0.5, 0.0]), d, world.walls, model)
    assert fix.pairs.line[0] == -1 and not fix.pairs.accept[0].any()  # the corner: rejected
    assert np.all(fix.pairs.var[0] == np.inf)
    assert fix.pairs.accept[2].all()  # the south wall pair: exact readings, accepted
    np.testing.assert_allclose(fix.pairs.z[2, [1, 2]], [0.5, 0.0], atol=1e-12)
    # the default noise gate: 0.48 m is beyond the ~0.40 m where eq. 5's std reaches 6 mm
    default = LocalizerModel.from_robot(world.robot)
    assert 0.39 < default.d_fix[4] < 0.41
    assert not absolute_pose(np.array([0.5, 0.5, 0.0]), d, world.walls,
                             default).pairs.accept[2].any()


def test_wall_batch_one_map_per_robot():
    from omni_env.model.geometry import WallBatch

    maps = [
        ROTATED_WALLS[1],
        ROTATED_WALLS[2],
        WallMap.from_rows(
            horizontal=[(0.0, 0.0, 2.0, 0), (3.0, 0.0, 2.0, 1)], vertical=[(-1.0, -5.0, 5.0, 0)]
        ),
    ]
    batch = WallBatch.stack(maps)
    rng = np.random.default_rng(2)
    meas = rng.uniform(0.25, 0.35, (3, 4, 2))
    lines = np.zeros((3, 4, 2), dtype=np.int64)
    lines[2] = 2  # the third map's wall x = -1 is its row 2
    var = np.full(meas.shape, 1e-6)
    est = pair_estimates(meas, var, meas, lines, batch, FIG16)
    for b, m in enumerate(maps):
        one = pair_estimates(meas[b], var[b], meas[b], lines[b], m, FIG16)
        np.testing.assert_array_equal(one.z, est.z[b])
        np.testing.assert_array_equal(one.var, est.var[b])


def test_empty_map_rejects_everything():
    empty = WallMap.from_rows()
    est = pair_estimates(
        np.full(2, 0.3), np.full(2, 1e-6), np.full(2, np.inf), np.full(2, -1), empty, FIG16
    )
    assert not est.accept.any() and np.all(est.var == np.inf)


def test_eq12_cross_term_vs_numerical_jacobian():
    rng = np.random.default_rng(4)
    h = 1e-7
    for k in range(4):
        walls = ROTATED_WALLS[k]
        for _ in range(20):
            d = rng.uniform(0.15, 0.5, 2)
            v = rng.uniform(1e-7, 1e-5, 2)
            est = pair_estimates(d, v, d, np.zeros(2, int), walls, FIG16)
            comp = 0 if k % 2 == 0 else 1
            J = np.zeros((2, 2))  # rows (q, theta), columns (d1, d2)
            for j in range(2):
                e = np.zeros(2)
                e[j] = h
                p = pair_estimates(d + e, v, d + e, np.zeros(2, int), walls, FIG16).z[0]
                m = pair_estimates(d - e, v, d - e, np.zeros(2, int), walls, FIG16).z[0]
                J[0, j] = (p[comp] - m[comp]) / (2 * h)
                J[1, j] = math.remainder(p[2] - m[2], 2 * math.pi) / (2 * h)
            C = J @ np.diag(v) @ J.T  # eq. 12 and its off-diagonal term
            np.testing.assert_allclose(est.var[0, [comp, 2]], np.diag(C), rtol=1e-5)
            np.testing.assert_allclose(est.cross[0], C[0, 1], rtol=1e-5, atol=1e-14)
            cov = est.cov[0]
            assert cov[comp, 2] == cov[2, comp] == est.cross[0] and cov[1 - comp, 2] == 0
    # square to the wall with equal variances: no correlation
    est = _estimate(0.3, 0.3, var=(2e-6, 2e-6))
    assert abs(est.cross[0]) < 1e-20


def _engine_absolute(x, P, ir, expected, line, wl, wv, nominal, pz, pvar, pacc, pline, pcross,
                     fz, fvar, fcov, x_out, P_out):
    """engine.localizer._absolute_row over every row (one wall group), compiled once."""
    import numba

    from omni_env.engine.localizer import _absolute_row

    @numba.njit
    def run(x, P, ir, expected, line, wl, wv, nominal, pz, pvar, pacc, pline, pcross, fz, fvar,
            fcov, x_out, P_out, shift, Q, steps, kap, Pxk, Pkk):
        bad = 0
        for i in range(x.shape[0]):
            bad += _absolute_row(i, 0, x, P, ir, expected, line, wl, wv, nominal[0], pz, pvar,
                                 pacc, pline, pcross, fz, fvar, fcov, x_out, P_out, shift, Q,
                                 steps, kap, Pxk, Pkk)
        return bad

    # no IR latency and no drift calibration in this robot's NOMINAL row: the shift, Q, the
    # steps and the kappa blocks are not read
    n = x.shape[0]
    return run(x, P, ir, expected, line, wl, wv, nominal, pz, pvar, pacc, pline, pcross, fz,
               fvar, fcov, x_out, P_out, np.zeros((n, 3)), np.zeros((n, 3, 3)),
               np.zeros((n, 4, 3)), np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((n, 3, 3)))


@pytest.mark.parametrize("needs_angle", [True, False])
def test_engine_row_equals_model_pairs_and_fusion(needs_angle):
    """The engine's _absolute_row (eq. 5, 9-12, 11) vs the model's pair_estimates + fuse +
    fused_covariance on random readings: invalid readings, corners, expectations out of
    range, all four walls."""
    from omni_env.engine.schema import nominal_table
    from omni_env.localization import LocalizerConfig, LocalizerModel
    from omni_env.model.fusion import fuse, fused_covariance
    from omni_env.model.ir_sensor import distance_variance

    robot = default_robot()
    model = LocalizerModel.from_robot(
        robot, LocalizerConfig(gates=PairGates(position_needs_angle=needs_angle))
    )
    walls = WallMap.from_rows(
        horizontal=[(0.0, 0.0, 2.0, 1), (1.0, 0.0, 2.0, 0)],
        vertical=[(0.0, 0.0, 1.0, 1), (2.0, 0.0, 1.0, 0)],
    )
    rng = np.random.default_rng(8)
    n = 3000
    exp = rng.uniform(0.02, 0.45, (n, 6))  # some below d_min, some above d_max
    meas = exp + rng.normal(0, 0.01, exp.shape)
    meas[rng.random(exp.shape) < 0.05] = np.nan
    exp[rng.random(exp.shape) < 0.03] = np.inf
    line = rng.integers(0, 4, (n, 6))
    agree = rng.random((n, 3)) < 0.8
    line[:, 1::2] = np.where(agree, line[:, 0::2], line[:, 1::2])  # pairs (0,1), (2,3), (4,5)
    line[np.isinf(exp)] = -1
    prior = rng.uniform([0.2, 0.2, -math.pi], [1.8, 0.8, math.pi], (n, 3))
    # the numpy reference, as localizer.absolute_pose does it after the ray cast
    ir = model.ir
    in_range = (exp >= ir.d_min) & (exp <= ir.d_max)
    gated = np.where(meas <= model.d_fix, meas, np.nan)  # the noise gate
    assert np.isfinite(meas).sum() > np.isfinite(gated).sum()  # it took some
    var_d = distance_variance(gated, ir, include_quantization=True)
    ref = pair_estimates(gated, var_d, np.where(in_range, exp, np.inf), line, walls,
                         model.geometry, model.gates)
    z, var = fuse(ref.z, ref.var, prior[:, 2])
    cov = fused_covariance(ref.cov)
    e = np.empty
    out = [e((n, 3, 3)), e((n, 3, 3)), e((n, 3, 2), dtype=np.int64), e((n, 3), dtype=np.int64),
           e((n, 3)), e((n, 3)), e((n, 3)), e((n, 3, 3)), e((n, 3)), e((n, 3, 3))]
    P = np.tile(model.init_cov, (n, 1, 1))
    bad = _engine_absolute(prior, P, meas, exp, line, walls.lines[None],
                           walls.visible_from_low[None], nominal_table(model, robot, "wheels"),
                           *out)
    assert bad == 0
    pz, pvar, pacc, pline, pcross, fz, fvar, fcov = out[:8]
    np.testing.assert_array_equal(pacc, ref.accept)
    np.testing.assert_array_equal(pline, ref.line)
    for got, want in ((pz, ref.z), (pvar, ref.var), (pcross, ref.cross), (fz, z), (fvar, var),
                      (fcov, cov)):
        assert np.array_equal(np.isnan(got), np.isnan(want))
        assert np.array_equal(np.isinf(got), np.isinf(want))
        ok = np.isfinite(want)
        np.testing.assert_allclose(got[ok], want[ok], rtol=1e-12, atol=1e-18)
    # every case occurred: both accepted, angle only (literal gates), rejected, x, y and theta
    assert ref.accept[..., 0].any() and (~ref.accept).all(-1).any()
    assert np.isfinite(ref.var[..., 0]).any() and np.isfinite(ref.var[..., 1]).any()
    if not needs_angle:
        assert (ref.accept[..., 1] & ~ref.accept[..., 0]).any()
