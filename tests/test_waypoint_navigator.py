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


def obs(wp=(1.0, 0.0), theta=0.0, ir=1.0) -> np.ndarray:
    """An observation: pose at the origin with heading theta, IR readings, next waypoint."""
    o = np.zeros(17, dtype=np.float32)
    o[2], o[3] = math.cos(theta), math.sin(theta)
    o[4:7] = 0.01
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
    nav = WaypointNavigator(env.unwrapped.robot, action_mode=mode)
    # two seeds in wheels mode, one in body mode (the same law through another action scaling)
    for seed in ((0, 1) if mode == "wheels" else (2,)):
        r = run_episode(nav, env, seed)
        assert r.success, f"{path.name} seed {seed}: {r.waypoints_reached}/{r.waypoints} waypoints"
        assert r.collisions == 0
        assert r.min_clearance > 0.03  # [m] body to wall, true pose
        assert r.pos_rmse < 0.02  # [m] the EKF stays locked when the heading is held square
    env.close()
