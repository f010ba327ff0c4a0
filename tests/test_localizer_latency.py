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
