"""Odometry calibration: wheel radius and L by least squares on eq. 13 from a logged run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omni_env.calibration import fit_odometry, fit_odometry_log, robot_displacements
from omni_env.model.kinematics import wheel_speeds_robot
from omni_env.robot import default_robot

ARENA = """<scene name="hall">
  <obstacles>
    <cuboid><size x="4.04" y="0.02" z="0.15"/><pos x="2.0" y="-0.01" z="0.075"/></cuboid>
    <cuboid><size x="4.04" y="0.02" z="0.15"/><pos x="2.0" y="4.01" z="0.075"/></cuboid>
    <cuboid><size x="0.02" y="4.0" z="0.15"/><pos x="-0.01" y="2.0" z="0.075"/></cuboid>
    <cuboid><size x="0.02" y="4.0" z="0.15"/><pos x="4.01" y="2.0" z="0.075"/></cuboid>
  </obstacles>
  <robot><pos x="2.0" y="2.0"/><rot_deg z="30"/></robot>
  <route><waypoint x="3.8" y="3.8"/></route>
</scene>
"""


def twist_pose(pose, twist, T):
    """Exact pose after a constant robot-frame twist (vx, vy, w) for T seconds."""
    x, y, th = pose
    vx, vy, w = twist
    if abs(w) < 1e-15:
        dx, dy = vx * T, vy * T
    else:
        s, c = np.sin(w * T), np.cos(w * T)
        dx = (vx * s - vy * (1 - c)) / w
        dy = (vx * (1 - c) + vy * s) / w
    cs, sn = np.cos(th), np.sin(th)
    return np.array([x + cs * dx - sn * dy, y + sn * dx + cs * dy, th + w * T])


def test_displacements_exact_for_a_constant_twist():
    T = 0.04
    for twist in ([0.3, -0.1, 0.0], [0.4, 0.2, 6.0], [0.0, 0.0, -8.0], [-0.5, 0.3, 2.5]):
        p0 = np.array([0.5, -1.0, 2.9])
        p1 = twist_pose(p0, twist, T)
        d = robot_displacements(np.stack([p0, p1]))
        np.testing.assert_allclose(d[0], np.array(twist) * T, atol=1e-14)


def test_fit_exact_on_synthetic_increments():
    """Wheel travel by eq. 13 from exact twists, counts unrounded: r and L come back exactly."""
    rng = np.random.default_rng(3)
    b = np.radians([-60.0, 60.0, 180.0])
    r, L, ppr, T = 0.0385, 0.095, 1000, 0.04
    poses, counts = [np.zeros(3)], []
    for _ in range(50):
        tw = rng.uniform([-0.5, -0.5, -5], [0.5, 0.5, 5])
        poses.append(twist_pose(poses[-1], tw, T))
        counts.append(wheel_speeds_robot(tw * T, b, L) / (2 * np.pi * r) * ppr)  # eq. 13
    fit = fit_odometry(np.array(counts), np.array(poses), b, ppr)
    assert fit.radius == pytest.approx(r, rel=1e-10)
    assert fit.center_dist == pytest.approx(L, rel=1e-10)
    assert fit.residual_rms < 1e-12 and fit.periods == 50
    # windows of 5 periods: the same answer
    fit5 = fit_odometry(np.array(counts), np.array(poses), b, ppr, window=5)
    assert fit5.radius == pytest.approx(r, rel=1e-3)
    assert fit5.center_dist == pytest.approx(L, rel=1e-3)
    # a period where the wheels spun against a wall (counts without motion) is masked out
    bad = np.array(counts)
    bad[7, 0] += 40.0
    mask = np.ones(50, bool)
    mask[7] = False
    off = fit_odometry(bad, np.array(poses), b, ppr)
    assert abs(off.radius / r - 1) > 1e-3
    good = fit_odometry(bad, np.array(poses), b, ppr, mask=mask)
    assert good.radius == pytest.approx(r, rel=1e-10) and good.periods == 49
    with pytest.raises(ValueError, match="translate and rotate"):
        fit_odometry(np.array(counts), np.array(poses) * [1, 1, 0], b, ppr)


def test_perturbed_radius_and_L_recovered_from_a_logged_run(tmp_path):
    """A robot whose true wheel radius is 3 % larger and L 3 % smaller than nominal, with wheel
    slip, drives a logged run; the fit on the log recovers the true values within 1 %."""
    from omni_env.env import OmniNavEnv
    from omni_env.recorder import RunRecorder, load_log
    from omni_env.world_xml import load_world

    (tmp_path / "hall.xml").write_text(ARENA)
    nominal = default_robot()
    true_robot = dataclasses.replace(nominal, wheels=dataclasses.replace(
        nominal.wheels, radius=0.0412, center_dist=0.0873, slip_std=0.01))
    world = dataclasses.replace(load_world(tmp_path / "hall.xml"), robot=true_robot)
    env = RunRecorder(OmniNavEnv(world=world, action_mode="body", terminate_on_collision=False),
                      tmp_path / "logs")
    env.reset(seed=4)
    for k in range(300):
        a = np.array([0.4 * np.cos(k / 20), 0.4 * np.sin(k / 15), 0.6 * np.sin(k / 11)])
        env.step(a)
    env.close()
    log = load_log(env.paths[0])
    assert not log.collision.any()
    for window in (1, 5):
        fit = fit_odometry_log(log, window=window)
        assert fit.radius == pytest.approx(0.0412, rel=0.01), window
        assert fit.center_dist == pytest.approx(0.0873, rel=0.01), window
        # and it is not the nominal geometry
        assert abs(fit.radius / nominal.wheels.radius - 1) > 0.02
        assert abs(fit.center_dist / nominal.wheels.center_dist - 1) > 0.02
    assert fit_odometry_log(log).periods == 300


def test_fit_needs_ground_truth(tmp_path):
    from omni_env.recorder import LogWriter, load_log, robot_to_dict

    w = LogWriter(tmp_path / "x.omnilog", {"robot": robot_to_dict(default_robot())}, 6)
    for k in range(3):
        r = w.blank()
        r["kind"] = 0 if k == 0 else 1
        w.append(r)
    w.close()
    with pytest.raises(ValueError, match="ground truth"):
        fit_odometry_log(load_log(tmp_path / "x.omnilog"))
