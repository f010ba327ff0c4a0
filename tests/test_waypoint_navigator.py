"""WaypointNavigator: the control law against hand-computed values, then closed loop in the env."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import WORLDS

from baselines.waypoint import NavigatorParams, WaypointNavigator
from omni_env.model.kinematics import body_velocity_robot, wheel_speeds_robot
from omni_env.robot import default_robot

ROBOT = default_robot()
W = ROBOT.wheels


def obs(wp=(1.0, 0.0), theta=0.0, ir=1.0, std=(0.0, 0.0, 0.0)) -> np.ndarray:
    """An observation: pose at the origin with heading theta, EKF stds (x, y [m], theta [rad]),
    IR readings, next waypoint."""
    o = np.zeros(17, dtype=np.float32)
    o[2], o[3] = math.cos(theta), math.sin(theta)
    o[4:7] = std
    o[7:13] = ir
    o[13:15] = wp
    o[15] = math.hypot(*wp)
    return o


def settle(nav: WaypointNavigator, o: np.ndarray, n: int = 30) -> np.ndarray:
    """The action after n steps of a constant observation, from a fresh episode."""
    for k in range(n):
        a, _ = nav.predict(o, episode_start=np.array([k == 0]))
    return a


def test_cruise_toward_the_waypoint_is_eq13():
    nav = WaypointNavigator(ROBOT)
    a = settle(nav, obs((1.0, 0.0)))
    v = NavigatorParams().cruise_speed
    # eq. 13, robot frame: V_i = -sin(b_i) vx + cos(b_i) vy + L w, with b = (-60, 60, 180) deg
    expected = np.array([math.sin(math.radians(60)), -math.sin(math.radians(60)), 0.0]) * v
    np.testing.assert_allclose(a * W.max_speed, expected, atol=1e-6)
    # a waypoint to the left: pure sideways motion, same speed
    a = settle(nav, obs((0.0, 2.0)))
    body = body_velocity_robot(a * W.max_speed, W.angles_array, W.center_dist)
    np.testing.assert_allclose(body, [0.0, v, 0.0], atol=1e-6)


def test_body_mode_gives_the_same_motion():
    o = obs((0.6, -0.8), theta=0.2)
    wheels = settle(WaypointNavigator(ROBOT, "wheels"), o) * W.max_speed
    b = settle(WaypointNavigator(ROBOT, "body"), o)
    body = b * np.array([W.max_speed, W.max_speed, W.max_speed / W.center_dist])
    np.testing.assert_allclose(wheel_speeds_robot(body, W.angles_array, W.center_dist), wheels,
                               atol=1e-6)


def test_slows_near_the_waypoint_and_never_overshoots():
    p = NavigatorParams()
    nav = WaypointNavigator(ROBOT, "body")
    a = settle(nav, obs((0.10, 0.0)))
    assert a[0] * W.max_speed == pytest.approx(p.cruise_speed * 0.10 / p.slow_radius, rel=1e-5)
    a = settle(nav, obs((0.002, 0.0)))
    assert a[0] * W.max_speed * ROBOT.period == pytest.approx(0.002, rel=1e-5)


@pytest.mark.parametrize(
    "theta_deg, target_deg", [(20.0, 0.0), (-30.0, 0.0), (70.0, 90.0), (-100.0, -90.0),
                              (170.0, 180.0), (-170.0, -180.0)]
)
def test_turns_to_the_nearest_multiple_of_90_deg(theta_deg, target_deg):
    p = NavigatorParams()
    nav = WaypointNavigator(ROBOT, "body")
    a = settle(nav, obs((1.0, 0.0), theta=math.radians(theta_deg)))
    w = a[2] * W.max_speed / W.center_dist
    err = math.radians(target_deg - theta_deg)
    assert w == pytest.approx(np.clip(p.heading_gain * err, -p.max_turn_rate, p.max_turn_rate),
                              rel=1e-5)


def test_heading_offset_shifts_the_held_headings():
    p = NavigatorParams(heading_offset=math.radians(30.0))
    nav = WaypointNavigator(ROBOT, "body", params=p)
    a = settle(nav, obs((1.0, 0.0), theta=math.radians(100.0)))  # nearest of 30 + k 90: 120
    w = a[2] * W.max_speed / W.center_dist
    assert w == pytest.approx(p.heading_gain * math.radians(20.0), rel=1e-5)


def test_acceleration_and_speed_limits():
    fast = NavigatorParams(cruise_speed=5.0)  # asks for more than the rim limit
    nav = WaypointNavigator(ROBOT, params=fast)
    step = W.max_accel * ROBOT.period / W.max_speed  # largest change of a per period
    prev = np.zeros(3)
    for k in range(40):
        a, state = nav.predict(obs((3.0, 1.0), theta=0.5))
        assert np.max(np.abs(a - prev)) <= step + 1e-6
        assert np.max(np.abs(a)) <= 1.0 + 1e-6
        prev = a
    assert np.max(np.abs(a)) == pytest.approx(1.0, abs=1e-6)  # reaches the limit
    np.testing.assert_allclose(state[0][0], a * W.max_speed, rtol=1e-6)
    # episode_start restarts from rest: the first step is limited again
    a, _ = nav.predict(obs((3.0, 1.0)), episode_start=np.array([True]))
    assert np.max(np.abs(a)) <= step + 1e-6


def test_close_wall_ahead_stops_the_approach_and_pushes_back():
    nav = WaypointNavigator(ROBOT, "body")
    ir = np.full(6, 1.0)
    p = NavigatorParams()
    ir[0:2] = 0.075  # the forward pair (mounted 0.08 m out) sees a wall 0.155 m from the centre
    a = settle(nav, obs((1.0, 0.0), ir=ir))
    # inside 0.09 + 0.08 = 0.17 m: no approach, pushed back at push_gain * 0.015 m
    np.testing.assert_allclose(a * W.max_speed, [-p.push_gain * 0.015, 0.0, 0.0], atol=1e-6)
    # a wall at the clearance exactly: the approach stops, no push; the sideways part stays
    ir[0:2] = 0.09
    a = settle(nav, obs((1.0, 1.0), ir=ir))
    v = p.cruise_speed / math.sqrt(2.0)
    np.testing.assert_allclose(a[:2] * W.max_speed, [0.0, v], atol=1e-6)
    # halfway into the slow range: half the approach speed
    ir[0:2] = 0.09 + p.slow_range / 2
    a = settle(nav, obs((1.0, 0.0), ir=ir))
    assert a[0] * W.max_speed == pytest.approx(p.cruise_speed / 2, rel=1e-5)
    # invalid readings (d_max) are ignored: full speed
    a = settle(nav, obs((1.0, 0.0), ir=np.full(6, 1.0)))
    assert a[0] * W.max_speed == pytest.approx(NavigatorParams().cruise_speed, rel=1e-5)


def oblique_wall(r0: float, deg: float) -> np.ndarray:
    """Six readings: the forward pair (mounts (0.08, +-0.03), beams along +x) on a wall whose
    normal points at ``deg`` from the robot's x axis, ``r0`` from the centre; the rest see
    nothing. The hit of beam at y = s satisfies cos(a) (0.08 + d) + sin(a) s = r0."""
    a = math.radians(deg)
    ir = np.full(6, 1.0)
    ir[0] = (r0 - math.sin(a) * 0.03) / math.cos(a) - 0.08
    ir[1] = (r0 + math.sin(a) * 0.03) / math.cos(a) - 0.08
    return ir


def test_a_pair_measures_an_oblique_wall_along_its_normal():
    # heading -30 deg: the world's x wall has its normal at +30 deg in the robot frame
    o = obs(theta=math.radians(-30.0), ir=oblique_wall(0.16, 30.0))[None]
    r, normal = WaypointNavigator(ROBOT).pair_walls(o)
    assert r[0, 0] == pytest.approx(0.16, abs=1e-6)
    np.testing.assert_allclose(normal[0, 0], [math.cos(math.radians(30)), 0.5], atol=1e-6)
    assert np.isinf(r[0, 1:]).all()
    # the pair axis alone (the old law) overstates it: the nearer beam, 0.08 m + its reading
    ir = o[0, 7:9]
    r, normal = WaypointNavigator(ROBOT, params=NavigatorParams(wall_normals=False)).pair_walls(o)
    assert r[0, 0] == pytest.approx(0.08 + min(ir), abs=1e-6) and r[0, 0] > 0.167
    np.testing.assert_allclose(normal[0, 0], [1.0, 0.0])
    # 0.01 m inside the clearance (0.17 m): pushed straight away from the wall, along its normal
    p = NavigatorParams()
    a = settle(WaypointNavigator(ROBOT, "body"),
               obs((0.0, 0.0), theta=math.radians(-30.0), ir=oblique_wall(0.16, 30.0)), n=40)
    push = -p.push_gain * 0.01 * np.array([math.cos(math.radians(30)), 0.5])
    np.testing.assert_allclose(a[:2] * W.max_speed, push, atol=1e-6)


def test_a_gain_error_turns_the_line_but_not_the_snapped_wall():
    # the readings of a wall at +30 deg with the EKF heading at -25 deg: the two-hit line is
    # 5 deg off the world's axes (as a per-sensor gain error would make it); the wall is taken
    # at the axis, +25 deg in the robot frame, through the mean of the two hits
    ir = oblique_wall(0.16, 30.0)
    r, normal = WaypointNavigator(ROBOT).pair_walls(obs(theta=math.radians(-25.0), ir=ir)[None])
    n = np.array([math.cos(math.radians(25.0)), math.sin(math.radians(25.0))])
    hits = np.array([[0.08 + ir[0], 0.03], [0.08 + ir[1], -0.03]])
    np.testing.assert_allclose(normal[0, 0], n, atol=1e-6)
    assert r[0, 0] == pytest.approx(np.mean(hits @ n), abs=1e-6)
    # 25 deg off every axis (beyond wall_tolerance, 20 deg): not one wall, the pair axis counts
    r, normal = WaypointNavigator(ROBOT).pair_walls(obs(theta=math.radians(-5.0), ir=ir)[None])
    assert r[0, 0] == pytest.approx(0.08 + min(ir[0], ir[1]), abs=1e-6)
    np.testing.assert_allclose(normal[0, 0], [1.0, 0.0])


def wall_readings(r0: float, deg: float, pair: int) -> np.ndarray:
    """Six readings with only ``pair`` on a straight wall (normal at ``deg``, robot frame, r0
    from the centre): sensor k at m_k along u_k reads (r0 - n.m_k) / (n.u_k)."""
    n = np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg))])
    mounts = ROBOT.sensor_array()
    ir = np.full(6, 1.0)
    for k in ROBOT.pairs[pair]:
        u = np.array([math.cos(mounts[k, 2]), math.sin(mounts[k, 2])])
        ir[k] = (r0 - n @ mounts[k, :2]) / (n @ u)
    return ir


def test_a_wall_seen_far_along_counts_only_near_its_hits():
    # heading 0, the +120 deg pair on the wall behind (normal at 180 deg, 0.16 m away): its hits
    # lie 0.2-0.3 m to the left, so an opening may separate the robot from that wall: the nearer
    # hit counts, as a point
    ir = wall_readings(0.16, 180.0, pair=1)
    np.testing.assert_allclose(ir[:2], 1.0)
    r, normal = WaypointNavigator(ROBOT).pair_walls(obs(ir=ir)[None])
    mounts = ROBOT.sensor_array()
    hits = [mounts[k, :2] + ir[k] * np.array([math.cos(mounts[k, 2]), math.sin(mounts[k, 2])])
            for k in ROBOT.pairs[1]]
    near = min(hits, key=np.linalg.norm)
    assert np.allclose([h[0] for h in hits], -0.16) and abs(near[1]) > 0.15
    assert r[0, 1] == pytest.approx(np.linalg.norm(near), abs=1e-6) and r[0, 1] > 0.26
    np.testing.assert_allclose(normal[0, 1], near / np.linalg.norm(near), atol=1e-6)
    # the same wall, whole, with a longer wall_extend
    r, normal = WaypointNavigator(ROBOT, params=NavigatorParams(wall_extend=0.5)).pair_walls(
        obs(ir=ir)[None])
    assert r[0, 1] == pytest.approx(0.16, abs=1e-6)
    np.testing.assert_allclose(normal[0, 1], [-1.0, 0.0], atol=1e-6)


def test_two_walls_in_one_pair_fall_back_to_the_nearer_beam():
    ir = np.full(6, 1.0)
    ir[0:2] = 0.10, 0.30  # a 0.2 m step over 0.06 m: a corner (the line is near-parallel to
    #   the beams, so no wall they could both hit), not one wall
    r, normal = WaypointNavigator(ROBOT).pair_walls(obs(ir=ir)[None])
    assert r[0, 0] == pytest.approx(0.18, abs=1e-6)
    np.testing.assert_allclose(normal[0, 0], [1.0, 0.0])


def test_the_ekf_std_grows_the_clearance_up_to_a_cap():
    p = NavigatorParams()
    ir = np.full(6, 1.0)
    ir[0:2] = 0.095  # a square wall 0.175 m ahead: outside the bare clearance (0.17 m)
    nav = WaypointNavigator(ROBOT, "body")
    a = settle(nav, obs((0.0, 0.0), ir=ir))
    np.testing.assert_allclose(a, 0.0, atol=1e-7)
    # std 4 mm: the clearance grows by 3 x 4 mm to 0.182 m; the wall is 7 mm inside it
    a = settle(nav, obs((0.0, 0.0), ir=ir, std=(0.004, 0.001, 0.0)))
    assert a[0] * W.max_speed == pytest.approx(-p.push_gain * 0.007, rel=1e-4)
    # std 5 cm: capped at max_inflation
    a = settle(nav, obs((0.0, 0.0), ir=ir, std=(0.0, 0.05, 0.0)))
    assert a[0] * W.max_speed == pytest.approx(
        -p.push_gain * (0.17 + p.max_inflation - 0.175), rel=1e-4)


@pytest.mark.parametrize("std, fraction", [((0.005, 0.0, 0.0), 1.0), ((0.02, 0.0, 0.0), 0.5),
                                           ((0.0, 0.02, 0.09), 1 / 3), ((0.0, 0.0, 0.045), 2 / 3),
                                           ((1.0, 1.0, 1.0), None)])
def test_the_cruise_slows_as_the_ekf_doubts(std, fraction):
    """cruise_speed / max(1, std_xy / sigma_slow, std_theta / heading_sigma_slow), >= min_speed"""
    p = NavigatorParams()
    a = settle(WaypointNavigator(ROBOT, "body"), obs((1.0, 0.0), std=std))
    expected = p.min_speed if fraction is None else p.cruise_speed * fraction
    assert a[0] * W.max_speed == pytest.approx(expected, rel=1e-5)


def test_steers_back_onto_the_line_between_waypoints():
    p = NavigatorParams()
    nav = WaypointNavigator(ROBOT, "body")
    # leg from (0, 0) to (2, 0): first observation at the origin, waypoint 2 m ahead
    nav.predict(obs((2.0, 0.0)), episode_start=np.array([True]))
    # now 0.05 m left of the line at x = 0.5, heading 0: waypoint at (1.5, -0.05) robot frame
    o = obs((1.5, -0.05))
    o[0], o[1] = 0.5, 0.05
    a, (_, seg) = nav.predict(o)
    np.testing.assert_allclose(seg[0], [0.0, 0.0, 2.0, 0.0], atol=1e-6)
    for _ in range(30):
        a, _ = nav.predict(o)
    lateral = -p.line_gain * 0.05
    along = math.sqrt(p.cruise_speed**2 - lateral**2)
    np.testing.assert_allclose(a[:2] * W.max_speed, [along, lateral], atol=1e-6)
    # a new waypoint (0.5 m up from the old one) starts a new leg at the old one
    o2 = obs((1.5, 0.45))
    o2[0], o2[1] = 0.5, 0.05
    _, (_, seg) = nav.predict(o2)
    np.testing.assert_allclose(seg[0], [2.0, 0.0, 2.0, 0.5], atol=1e-6)


def test_a_blocked_line_correction_cannot_stop_the_robot():
    """Far off the line, toward a wall the bumper holds: the correction takes at most
    max_lateral of the cruise, so the robot still moves along the leg (the old law, all of it
    lateral, stood still: a deadlock seen when the EKF was 9 cm off)."""
    p = NavigatorParams()
    wall = wall_readings(0.165, -90.0, pair=2)  # a wall on the right, inside the clearance

    def drive(params):
        nav = WaypointNavigator(ROBOT, "body", params=params)
        nav.predict(obs((2.0, 0.0)), episode_start=np.array([True]))  # leg (0, 0) -> (2, 0)
        o = obs((1.5, -0.2), ir=wall)  # 0.2 m left of the line, at x = 0.5
        o[0], o[1] = 0.5, 0.2
        return settle_from(nav, o) * W.max_speed

    v = drive(p)
    assert v[0] == pytest.approx(p.cruise_speed * math.sqrt(1 - p.max_lateral**2), rel=1e-4)
    assert v[1] > 0.0  # pushed off the wall, toward the line
    v = drive(NavigatorParams(max_lateral=1.0))
    assert abs(v[0]) < 1e-6


def settle_from(nav: WaypointNavigator, o: np.ndarray, n: int = 30) -> np.ndarray:
    """The action after n steps of a constant observation, continuing the navigator's episode."""
    for _ in range(n):
        a, _ = nav.predict(o)
    return a


def test_batched_predict_matches_single_and_rejects_bad_input():
    o = np.stack([obs((1.0, 0.0)), obs((0.0, -1.0), theta=0.4), obs((0.05, 0.02))])
    batch = WaypointNavigator(ROBOT)
    single = [WaypointNavigator(ROBOT) for _ in range(3)]
    for _ in range(5):
        a, _ = batch.predict(o)
        for i, nav in enumerate(single):
            s, _ = nav.predict(o[i])
            np.testing.assert_allclose(a[i], s, atol=1e-7)
    assert a.shape == (3, 3) and a.dtype == np.float32
    with pytest.raises(ValueError, match="shape"):
        batch.predict(np.zeros(16))
    bad = obs()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        batch.predict(bad)
    with pytest.raises(ValueError, match="action_mode"):
        WaypointNavigator(ROBOT, action_mode="torque")


# -- closed loop: the navigator in the env --------------------------------------------------------

SHIPPED = sorted(WORLDS.glob("*.xml")) + sorted(WORLDS.glob("mazes/*.txt"))
SUITE_SUBSET = [WORLDS / "suites" / s / f"maze_{i:03d}.xml" for s, i in
                [("test", 0), ("test", 1), ("test", 5), ("train", 6), ("train", 11)]]


def test_shipped_worlds_exist():
    assert {p.name for p in SHIPPED} >= {"paper_maze.xml"}
    assert all(p.is_file() for p in SUITE_SUBSET)


@pytest.mark.parametrize("mode", ["wheels", "body"])
@pytest.mark.parametrize("path", SHIPPED + SUITE_SUBSET,
                         ids=lambda p: str(p.relative_to(WORLDS)))
def test_navigator_completes_the_route_without_collision(path, mode):
    import gymnasium as gym

    import omni_env  # noqa: F401
    from scripts.evaluate import run_episode

    env = gym.make("OmniEnv/Nav-v0", world=str(path), action_mode=mode)
    nav = WaypointNavigator.for_env(env)
    # two seeds in wheels mode, one in body mode (the same law through another action scaling)
    for seed in ((0, 1) if mode == "wheels" else (2,)):
        r = run_episode(nav, env, seed)
        assert r.success, f"{path.name} seed {seed}: {r.waypoints_reached}/{r.waypoints} waypoints"
        assert r.collisions == 0
        assert r.min_clearance > 0.03  # [m] body to wall, true pose
        # [m] the EKF stays locked when the heading is held square; in the open room most beams
        # see no wall within 1 m and the shipped robot's 5 % slip carries the estimate between
        # fixes (seeds 0-5: 7-30 mm; docs/results.md)
        assert r.pos_rmse < (0.04 if path.name == "empty_room.xml" else 0.02)
    env.close()


def test_the_robustness_harness_runs_random_mazes_with_slip_and_a_plant_gap(tmp_path):
    """omni-nav evaluate's options for docs/agents.md's figures: one unseen random maze, 5 % slip,
    a mismatched plant with IR latency; the clearance measured is the true body's."""
    import json

    from scripts.evaluate import PlantGap, main

    true = PlantGap(1.0).robot(ROBOT)
    assert true.wheels.radius == pytest.approx(W.radius * 1.02)
    assert true.wheels.center_dist == pytest.approx(W.center_dist * 0.97)
    assert [s.k2 / n.k2 for s, n in zip(true.sensors, ROBOT.sensors)] == pytest.approx(
        [1.04, 0.96] * 3)
    assert main(["--agents", "waypoint", "--suite", "random", "--episodes", "1", "--seed",
                 "20000", "--slip-std", "0.05", "--plant-error", "1", "--ir-latency",
                 "--plot-worlds", "1", "--out", str(tmp_path)]) == 0
    out = json.loads((tmp_path / "summary.json").read_text())
    assert out["meta"]["plant_error"] == 1.0 and out["meta"]["ir_latency"] is True
    s = out["summary"]["waypoint"]
    assert s["success_rate"] == 1.0 and s["collisions"] == 0
    assert 0.02 < s["min_clearance_m"] < 0.19 and s["pos_rmse_m"] > 0.002  # the gap shows
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000  # drawn from the episode's maze
