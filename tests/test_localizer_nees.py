"""Localizer integration: Monte-Carlo consistency (NEES) on the paper's maze, batched pipeline ==
Localizer, the localizer never reads the truth, and a closed loop with the real SimPlant."""

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import WORLDS

from omni_env.frames import RobotFrame
from omni_env.localization import Localizer
from omni_env.model.kinematics import wrap_angle
from omni_env.sim_plant import SimPlant
from omni_env.world_xml import load_world
from scripts.localization_report import (
    DEFAULT_SLIP_STD,
    ControllerParams,
    nees_band,
    route_controller,
    run_monte_carlo,
    summarize,
)

RUNS, STEPS = 50, 1000  # 50 seeded runs of 40 s


@pytest.fixture(scope="module")
def world():
    return load_world(WORLDS / "paper_maze.xml")


@pytest.fixture(scope="module")
def mc(world):
    # sensor noise on, wheel slip 5% per 10 ms tick; controller on the true pose
    return run_monte_carlo(world, RUNS, STEPS, seed=2026, slip_std=DEFAULT_SLIP_STD)


def test_nees_band_values():
    lo, hi = nees_band(50)
    assert abs(lo - 2.36) < 0.005 and abs(hi - 3.72) < 0.005


def test_monte_carlo_nees_inside_the_band(mc):
    s = summarize(mc)
    assert mc.collisions == 0  # the command sequence is collision-free
    assert 2.36 <= s["nees_mean"] <= 3.72, s["nees_mean"]


def test_monte_carlo_accuracy(mc):
    s = summarize(mc)
    assert s["ekf_pos_rmse_m"] <= 0.01 and s["ekf_heading_rmse_deg"] <= 1.0, s
    # odometry alone drifts: its error at the end is far above the EKF's and still growing
    assert s["odometry_final_pos_err_m"] > 4 * s["ekf_final_pos_err_m"]
    e = mc.odo_pose[..., :2] - mc.true_pose[..., :2]
    rms = np.sqrt(np.mean(np.sum(e**2, -1), axis=0))
    assert rms[-100:].mean() > 2 * rms[:100].mean()
    eh = np.sqrt(np.mean(wrap_angle(mc.odo_pose[..., 2] - mc.true_pose[..., 2]) ** 2, axis=0))
    assert eh[-100:].mean() > 1.5 * eh[:100].mean()
    # every pair contributes
    assert min(s["pair_accept_angle"]) > 0.2 and min(s["pair_accept_position"]) > 0.2


def _slipping(robot):
    return replace(robot, wheels=replace(robot.wheels, slip_std=DEFAULT_SLIP_STD))


def test_q_slip_is_the_stated_margin_never_the_simulators(world):
    """Model mismatch by construction: Q's slip is what the user states (LocalizerConfig), not
    the robot file's slip_std, which is the simulator's."""
    from omni_env.localization import LocalizerConfig, LocalizerModel

    stated = LocalizerConfig().slip
    assert LocalizerModel.from_robot(world.robot).noise.slip == stated
    assert LocalizerModel.from_robot(_slipping(world.robot)).noise.slip == stated
    heavy = replace(world.robot, wheels=replace(world.robot.wheels, slip_std=0.4))
    assert LocalizerModel.from_robot(heavy).noise.slip == stated
    cfg = LocalizerConfig(slip=0.03)
    assert LocalizerModel.from_robot(world.robot, cfg).noise.slip == 0.03
    with pytest.raises(ValueError, match="slip"):
        LocalizerConfig(slip=-0.1)


def _frame(mc, run, k, true_pose):
    return RobotFrame(
        t=(k + 1) * 0.04,
        seq=k + 1,
        encoders=mc.encoders[run, k],
        ir_adc=np.zeros(6, np.int64),
        ir=mc.ir[run, k],
        true_pose=true_pose,
    )


@pytest.mark.parametrize("run", [0, 17, 49])
def test_batched_pipeline_equals_localizer(world, mc, run):
    loc = Localizer(world.walls, _slipping(world.robot))
    loc.reset(mc.start_est[run])
    for k in range(STEPS):
        est = loc.update(_frame(mc, run, k, mc.true_pose[run, k]))
        d = est.pose - mc.est_pose[run, k]
        d[2] = wrap_angle(d[2])
        assert np.max(np.abs(d)) < 1e-9, k
        np.testing.assert_allclose(est.cov, mc.est_cov[run, k], rtol=1e-9, atol=1e-15)
        np.testing.assert_array_equal(est.pair_accept, mc.pair_accept[run, k])
        np.testing.assert_allclose(est.odometry[:2], mc.odo_pose[run, k, :2], atol=1e-12)
    assert est.pose.shape == (3,) and est.cov.shape == (3, 3)


def test_localizer_never_reads_the_truth(world, mc):
    run, n = 3, 200
    robot = _slipping(world.robot)
    a, b = Localizer(world.walls, robot), Localizer(world.walls, robot)
    a.reset(mc.start_est[run])
    b.reset(mc.start_est[run])
    for k in range(n):
        ea = a.update(_frame(mc, run, k, mc.true_pose[run, k]))
        eb = b.update(_frame(mc, run, k, None))
        np.testing.assert_array_equal(ea.pose, eb.pose)
        np.testing.assert_array_equal(ea.cov, eb.cov)


def test_closed_loop_with_sim_plant(world):
    robot = _slipping(world.robot)
    plant = SimPlant(world, np.random.default_rng(7), robot=robot)
    frame = plant.reset()
    loc = Localizer(world.walls, robot)
    loc.reset(world.start)
    index = np.zeros(1, dtype=np.int64)
    errs = []
    for _ in range(300):
        refs, index = route_controller(
            plant.pose[None], world.route, index, world.robot, ControllerParams()
        )
        frame = plant.step(refs[0])
        est = loc.update(frame)
        e = est.pose - frame.true_pose
        errs.append([math.hypot(e[0], e[1]), abs(wrap_angle(e[2]))])
        assert np.all(np.linalg.eigvalsh(est.cov) > 0)
        assert est.abs_pose.shape == (3,) and est.abs_var.shape == (3,)
        assert est.pair_accept.shape == (3, 2) and est.pair_accept.dtype == bool
        assert np.all(np.isnan(est.abs_pose) == np.isinf(est.abs_var))
    errs = np.array(errs)
    assert errs[:, 0].max() < 0.02 and np.degrees(errs[:, 1].max()) < 2.0


def test_localizer_needs_reset(world):
    loc = Localizer(world.walls, world.robot)
    with pytest.raises(RuntimeError, match="reset"):
        loc.update(
            RobotFrame(0.04, 1, np.zeros(3, np.int64), np.zeros(6, np.int64), np.full(6, np.nan))
        )


def _fix_fields(x, P, fix):
    p = fix.pairs
    return {"x": x, "P": P, "z": fix.z, "var": fix.var, "cov": fix.cov, "pair_z": p.z,
            "pair_var": p.var, "cross": p.cross, "accept": p.accept, "line": p.line,
            "expected": fix.expected, "exp_line": fix.line}


def _assert_fields_close(a, b, tol=1e-12):
    for name in a:
        u, v = np.asarray(a[name]), np.asarray(b[name])
        assert u.shape == v.shape and u.dtype == v.dtype, name
        if u.dtype.kind != "f":
            np.testing.assert_array_equal(u, v, err_msg=name)
            continue
        assert np.array_equal(np.isnan(u), np.isnan(v)), name  # same rejections
        assert np.array_equal(np.isinf(u), np.isinf(v)), name
        ok = np.isfinite(v)
        np.testing.assert_allclose(u[ok], v[ok], rtol=tol, atol=tol * 1e-3, err_msg=name)


def test_localize_step_rejects_non_positive_variances(world):
    """With a noise-free sensor model eq. 12 gives zero variances: they are refused."""
    from omni_env.localization import (
        LocalizerConfig,
        LocalizerModel,
        expected_readings,
        localize_step,
    )

    model = LocalizerModel.from_robot(world.robot, LocalizerConfig(quantization_in_r=False))
    ir0 = model.ir
    model = replace(model, ir=replace(ir0, var_k=0 * ir0.var_k, var_d=0 * ir0.var_d))
    x = np.array([[0.5, 0.25, 0.0]])  # square to the south wall, pair 2 sees it
    d, _ = expected_readings(x, model.mounts, world.walls)
    P = model.init_cov[None]
    with pytest.raises(ValueError, match="positive"):
        localize_step(x, P, np.zeros((1, 3)), d, world.walls, model)
