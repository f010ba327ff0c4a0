"""IR latency compensation (issue 16): the localizer predicts a late reading to its sample time.

The shift is the odometry's world-frame motion over the latency (``model.effects.latency_shift``);
the filterpy ``Localizer``, the batched ``localize_step`` and the fused engine's localizer row
agree to 1e-9 with a late plant, and the compensation brings the NEES of a late plant back into
its band. The engine is compared with the model tier through their public outputs only.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import WORLDS

from omni_env.engine import schema
from omni_env.engine.core import SimCore
from omni_env.env import action_to_wheels, task_route
from omni_env.localization import (
    MAX_LATENCY_PERIODS,
    Localizer,
    LocalizerConfig,
    LocalizerModel,
    latency_weights,
    localize_step,
)
from omni_env.model import task as tk
from omni_env.model.effects import latency_shift
from omni_env.model.kinematics import wrap_angle
from omni_env.sim_plant import SimPlant
from omni_env.world_xml import load_world
from scripts.localization_report import (
    ControllerParams,
    nees_band,
    route_controller,
    run_monte_carlo,
    summarize,
)


@pytest.fixture(scope="module")
def world():
    return load_world(WORLDS / "paper_maze.xml")


@pytest.mark.parametrize("periods", [0.0, 0.3, 1.0, 1.5, 2.7, 4.0])
def test_latency_weights_equal_the_effects_reference(periods):
    steps = np.random.default_rng(1).normal(size=(MAX_LATENCY_PERIODS, 3))  # newest first
    want = latency_shift(steps[::-1], periods * 0.04, 0.04)  # newest last
    np.testing.assert_allclose(latency_weights(periods) @ steps, want, rtol=0, atol=1e-15)


def test_latency_is_validated(world):
    with pytest.raises(ValueError, match="ir_latency"):
        LocalizerConfig(ir_latency=-0.01)
    with pytest.raises(ValueError, match="periods"):
        LocalizerModel.from_robot(world.robot, LocalizerConfig(ir_latency=0.5))
    model = LocalizerModel.from_robot(world.robot, LocalizerConfig(ir_latency=0.06))
    assert model.latency_periods == pytest.approx(1.5)
    with pytest.raises(ValueError, match="steps"):
        localize_step(world.start[None], model.init_cov[None], np.zeros((1, 3)),
                      np.full((1, 6), np.nan), world.walls, model)


def _late_core(world, robot, config):
    core = SimCore(1, robot, tk.TaskParams(terminate_on_collision=False), "wheels",
                   localizer=config)
    core._PP["ir_latency"][:] = 1  # the plant reports the previous period's distances
    core.set_walls(world.walls)
    core.set_routes(np.zeros(1, np.int64), [task_route(world)])
    return core


@pytest.mark.parametrize(("latency", "latency_std"), [(0.04, 0.0), (0.06, 0.0), (0.035, 0.01)])
def test_engine_equals_localizer_and_batch_with_latency(world, latency, latency_std):
    """A plant one period late, the localizer told ``latency`` (+- ``latency_std``): the fused
    engine, filterpy's Localizer and the batched numpy pipeline give the same estimate to
    1e-9."""
    robot = dataclasses.replace(world.robot, wheels=dataclasses.replace(world.robot.wheels,
                                                                        slip_std=0.05))
    config = LocalizerConfig(ir_latency=latency, ir_latency_std=latency_std)
    seed, steps = 5, 300
    sensor_rng, slip_rng = np.random.default_rng(seed).spawn(2)
    core = _late_core(world, robot, config)
    core.reset_rows(np.zeros(1, np.int64), world.start[None], sensor_rng)
    plant = SimPlant(world, np.random.default_rng(seed), robot=robot, ir_latency=True)
    plant.reset(world.start)
    loc = Localizer(world.walls, robot, config)
    loc.reset(world.start)
    model = LocalizerModel.from_robot(robot, config)
    x, P = world.start[None].copy(), model.init_cov[None].copy()
    history = np.zeros((1, MAX_LATENCY_PERIODS, 3))
    index = np.zeros(1, dtype=np.int64)
    fixes = 0
    for k in range(steps):  # the route at 0.35 m/s (1.4 cm a period: more than the angle gate)
        refs, index = route_controller(plant.pose[None], world.route, index, robot,
                                       ControllerParams(speed=0.35))
        action = refs / robot.wheels.max_speed
        core.step(action, slip_rng, sensor_rng)
        frame = plant.step(action_to_wheels(action[0], "wheels", robot))
        np.testing.assert_array_equal(core.ir_adc[0], frame.ir_adc)
        est = loc.update(frame)
        x, P, fix = localize_step(x, P, frame.encoders[None], frame.ir[None], world.walls, model,
                                  history)
        for a, b in ((core.x[0], est.pose), (x[0], est.pose)):
            d = a - b
            d[2] = wrap_angle(d[2])
            assert np.abs(d).max() < 1e-9, k
        assert np.abs(core.P[0] - est.cov).max() < 1e-9, k
        assert np.abs(P[0] - est.cov).max() < 1e-9, k
        np.testing.assert_array_equal(np.isfinite(fix.var[0]), np.isfinite(est.abs_var))
        fixes += int(np.isfinite(est.abs_var).any())
    assert fixes > steps // 2  # the comparison ran through many absolute fixes


def test_zero_latency_is_the_plain_pipeline(world):
    """ir_latency=0 takes no shift: the same numbers as without the option."""
    model = LocalizerModel.from_robot(world.robot)
    assert model.latency_periods == 0.0
    rng = np.random.default_rng(3)
    x, P = world.start[None].copy(), model.init_cov[None].copy()
    enc = rng.integers(-30, 30, (1, 3))
    ir = np.array([[0.1, 0.1, np.nan, np.nan, 0.12, 0.12]])
    a = localize_step(x, P, enc, ir, world.walls, model)
    b = localize_step(x, P, enc, ir, world.walls, model, np.ones((1, MAX_LATENCY_PERIODS, 3)))
    for u, v in zip(a[:2], b[:2]):
        np.testing.assert_array_equal(u, v)


def test_compensation_brings_the_nees_of_a_late_plant_into_its_band(world):
    """One period of IR latency and 5 % slip on the paper maze route (a few seeds): without
    compensation the EKF is overconfident; predicting the readings to their sample time brings
    the mean NEES down to the 95 % band and the position error down."""
    runs, steps = 12, 400
    late = run_monte_carlo(world, runs, steps, seed=4, ir_latency=True)
    comp = run_monte_carlo(world, runs, steps, seed=4, ir_latency=True,
                           config=LocalizerConfig(ir_latency=world.robot.period))
    s_late, s_comp = summarize(late), summarize(comp)
    lo, hi = nees_band(runs)
    assert s_late["nees_mean"] > hi
    assert s_comp["nees_mean"] < 0.5 * s_late["nees_mean"]
    assert lo <= s_comp["nees_mean"] <= hi, s_comp["nees_mean"]
    assert s_comp["ekf_pos_rmse_m"] < 0.8 * s_late["ekf_pos_rmse_m"]


def test_state_keeps_enough_odometry_steps():
    assert schema.LATENCY_STEPS == MAX_LATENCY_PERIODS


def test_report_writes_the_latency_table(tmp_path, capsys):
    """``omni-nav localization-report --ir-latency`` prints and writes the three cases."""
    from scripts.localization_report import main

    assert main(["--ir-latency", "--runs", "2", "--steps", "30", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "latency.md").read_text().splitlines()
    assert len(table) == 5 and "compensated (`ir_latency=0.04`)" in table[-1]
    assert "latency, compensated" in capsys.readouterr().out


# -- the latency state: the readings' true age estimated (model.ekf, d_tau) ----------------------


@pytest.mark.parametrize("periods, newest", [(0.875, 0), (1.5, 1), (2.3, 2), (2.0 + 1e-9, 2), (0.0, None),
                                             (4.0, None)])
def test_latency_rate_is_the_step_the_sample_time_falls_in(periods, newest):
    """d shift / d latency: the shift sum_j clip(L - j, 0, 1) step_j grows by step j per period
    for L in (j, j + 1), so its rate is that step over the period; at L = 0 and at the history's
    reach the shift does not grow (0). Checked against a central difference of the effects
    reference (model.effects.latency_shift)."""
    from omni_env.localization.localizer import latency_rate

    steps = np.random.default_rng(3).normal(size=(MAX_LATENCY_PERIODS, 3))  # newest first
    rate = latency_rate(steps, periods, 0.04)
    want = np.zeros(3) if newest is None else steps[newest] / 0.04
    np.testing.assert_allclose(rate, want, rtol=0, atol=1e-12)
    if newest is not None and periods % 1.0 > 1e-3:  # a central difference off the kinks
        e = 1e-4
        fd = (latency_shift(steps[::-1], (periods + e) * 0.04, 0.04)
              - latency_shift(steps[::-1], (periods - e) * 0.04, 0.04)) / (2 * e * 0.04)
        np.testing.assert_allclose(rate, fd, rtol=1e-9, atol=1e-9)


def test_a_fix_corrects_the_latency_offset_by_hand():
    """The update with H's d_tau column h, worked by hand: the prior has only d_tau uncertain
    (variance v = (8 ms)^2; the pose exact but for a tiny 1e-12) and the fix measures x alone
    with variance r; h_x = -0.5 m/s (driving at 0.5 m/s along x, the fix moved forward over
    too short a latency is behind). Scalar Kalman: S = h_x^2 v + r, d_tau += v h_x y / S,
    var(d_tau) = v - (v h_x)^2 / S; the pose then sits at x + h_x (d_tau's correction). The
    filterpy filter and the batched one agree with it."""
    from omni_env.localization import PoseEKF, ekf_update

    v, r, hx, y = 0.008**2, 0.002**2, -0.5, -0.003  # the fix 3 mm behind the prior
    P8 = np.diag([0.0] * 7 + [v])
    ekf = PoseEKF(np.zeros(3), np.eye(3) * 1e-12, P8)
    ekf.update(np.array([y, np.nan, np.nan]), np.array([r, np.inf, np.inf]),
               np.array([hx, 0.0, 0.0]))
    S = hx * hx * v + r + 1e-12
    want_tau = v * hx * y / S  # a fix behind the pose: the readings older than stated
    assert want_tau > 0.0
    assert ekf.kappa[7] == pytest.approx(want_tau, rel=1e-9)
    assert ekf.kappa_cov[7, 7] == pytest.approx(v - (v * hx) ** 2 / S, rel=1e-9)
    np.testing.assert_array_equal(ekf.kappa[:7], 0.0)
    x = np.zeros((1, 11))
    P = np.zeros((1, 11, 11))
    P[0, :3, :3], P[0, 3:, 3:] = np.eye(3) * 1e-12, P8
    xb, Pb = ekf_update(x, P, np.array([[y, np.nan, np.nan]]), np.array([[r, np.inf, np.inf]]),
                        np.array([[hx, 0.0, 0.0]]))
    np.testing.assert_allclose(xb[0], ekf.filter.x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(Pb[0], ekf.filter.P, rtol=1e-9, atol=1e-20)


def test_the_latency_state_is_on_only_with_calibration_and_a_stated_spread(world):
    """The spread of the stated latency goes to the state (drift_cov's last entry [s^2], R's
    latency term 0) with calibration on and ``latency_state``; else to R as before."""
    robot = world.robot
    drift = (0.05, 0.05, 0.01)
    on = LocalizerModel.from_robot(robot, LocalizerConfig(ir_latency=0.035, ir_latency_std=0.008,
                                                          drift_std=drift))
    assert on.drift_cov[7, 7] == pytest.approx(0.008**2) and on.latency_var == 0.0
    for cfg in (LocalizerConfig(ir_latency=0.035, ir_latency_std=0.008, drift_std=drift,
                                latency_state=False),
                LocalizerConfig(ir_latency=0.035, ir_latency_std=0.008)):
        m = LocalizerModel.from_robot(robot, cfg)
        assert m.latency_var == pytest.approx((0.008 / robot.period) ** 2)
        assert m.drift_cov is None or m.drift_cov[7, 7] == 0.0


def test_envs_learn_each_plants_latency():
    """``randomize="realistic"`` draws each episode's IR latency from 20-50 ms; the filter states
    35 ms with the range's spread (8.7 ms) and estimates the offset. With the navigator on 8
    unseen random mazes the offset's RMS error after an episode is below 0.45 of the prior's
    std (measured 2.5 ms against 8.7) and follows the truth (correlation > 0.8)."""
    import gymnasium as gym

    from baselines.waypoint import WaypointNavigator

    env = gym.make("OmniEnv/RandomMaze-v0", action_mode="wheels", randomize="realistic",
                   max_episode_steps=3000)
    nav = WaypointNavigator(env.unwrapped.robot, action_mode="wheels")
    true, est = [], []
    for seed in range(8):
        obs, info = env.reset(seed=seed)
        nav.reset()
        assert info["ir_latency_offset"] == 0.0
        offset = info["plant_params"]["ir_latency"] - 0.035
        done = False
        while not done:
            action, _ = nav.predict(obs)
            obs, _, term, trunc, info = env.step(action)
            done = term or trunc
        true.append(offset)
        est.append(info["ir_latency_offset"])
    true, est = np.array(true), np.array(est)
    prior = 0.03 / np.sqrt(12.0)
    assert np.sqrt(np.mean((est - true) ** 2)) < 0.45 * prior, (true, est)
    assert np.corrcoef(true, est)[0, 1] > 0.8
