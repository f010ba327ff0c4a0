"""Odometry drift calibration in the pose EKF (model.ekf, docs/localization.md "Odometry drift
calibration"): the prior from the wheel tolerances against a Monte Carlo of sampled plants, one
predict step by hand, the 11-state filterpy filter (the drift and the IR latency offset) against
the batched numpy one and the fused engine, the off switch, and the estimate moving to a known
plant's drift (heading row and translation block)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from omni_env import WORLDS_DIR
from omni_env.env import action_to_wheels
from omni_env.localization import (
    Localizer,
    LocalizerConfig,
    LocalizerModel,
    PoseEKF,
    drift_prior_std,
    ekf_predict,
    localize_step,
)
from omni_env.maze import generate_maze
from omni_env.model.pairs import PairGates
from omni_env.model import task as tk
from omni_env.randomization import PRESETS, Ranges, TrueRobot, sample_plant
from omni_env.robot import default_robot
from omni_env.sim_plant import SimPlant
from omni_env.world_xml import load_world


def calibration_cov(drift_var, latency_var: float = 0.0) -> np.ndarray:
    """(8, 8) diagonal prior of the calibration states: the seven drift variances, then the
    latency offset's [s^2]."""
    return np.diag([*drift_var, latency_var])


def true_drift(truth: TrueRobot, robot) -> np.ndarray:
    """kappa of a true plant, exactly: the heading row of K = A - I, then its top-left 2 x 2
    block row by row, A = M_true^-1 diag(r / r_nom) M_nom, with M row i = (-sin b_i, cos b_i,
    L_i) (eq. 13 at theta = 0), written out here."""
    w = robot.wheels
    b_nom = np.asarray(w.angles_array, dtype=np.float64)
    M_nom = np.array([[-math.sin(b), math.cos(b), w.center_dist] for b in b_nom])
    M_true = np.array([[-math.sin(b), math.cos(b), L]
                       for b, L in zip(truth.wheel_angles, truth.center_dist, strict=True)])
    scale = np.diag(np.asarray(truth.wheel_radius) / w.radius)
    K = np.linalg.solve(M_true, scale @ M_nom) - np.eye(3)
    return np.array([K[2, 0], K[2, 1], K[2, 2], K[0, 0], K[0, 1], K[1, 0], K[1, 1]])


@pytest.mark.parametrize("preset", ["realistic", "harsh"])
def test_prior_std_matches_a_monte_carlo_of_sampled_plants(preset):
    """from_tolerances' first-order drift_std is the std of the exact kappa over 2000 plants
    drawn by randomization.sample_plant, within 10 % per component."""
    robot = default_robot()
    ranges = PRESETS[preset]
    cfg = LocalizerConfig.from_tolerances(ranges, robot)
    assert cfg.drift_std == drift_prior_std(robot, ranges.radius_rel,
                                            math.radians(ranges.angle_deg),
                                            ranges.center_dist_rel)
    rng = np.random.default_rng(5)
    kappas = np.array([true_drift(sample_plant(robot, ranges, rng), robot)
                       for _ in range(2000)])
    np.testing.assert_allclose(kappas.std(axis=0), cfg.drift_std, rtol=0.10)
    assert cfg.drift_std[0] > 0.03  # a realistic robot: several 0.01 rad per metre driven
    assert min(cfg.drift_std[3:]) > 0.003  # and a displacement scale error of several 0.1 %


def test_zero_drift_std_is_the_three_state_filter():
    robot = default_robot()
    model = LocalizerModel.from_robot(robot, LocalizerConfig())
    assert model.drift_cov is None
    for preset in ("ideal", "paper"):  # no wheel tolerances: no calibration
        cfg = LocalizerConfig.from_tolerances(PRESETS[preset], robot)
        assert LocalizerModel.from_robot(robot, cfg).drift_cov is None
    assert not PoseEKF(np.zeros(3), np.eye(3)).calibrated
    with pytest.raises(ValueError, match="drift_std"):
        LocalizerConfig(drift_std=(0.1, -0.1, 0.0))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        localize_step(np.zeros((1, 6)), np.zeros((1, 6, 6)), np.zeros((1, 3)),
                      np.full((1, robot.n_sensors), np.nan), generate_maze(
                          np.random.default_rng(0), 2, 2).walls, model)


def test_one_predict_step_by_hand():
    """Pose (0.1, 0.2, 0.3), kappa (k_x, k_y, k_th, t_xx, t_xy, t_yx, t_yy) = (0.05, -0.02,
    0.01, 0.02, -0.01, 0.005, 0.03) and the latency offset 0.004 s, odometry delta (0.01, 0.004,
    0.002):
    dx' = 0.01 + 0.02 * 0.01 - 0.01 * 0.004 = 0.01016, dy' = 0.004 + 0.005 * 0.01 + 0.03 * 0.004
    = 0.00417, dth' = 0.002 + 0.05 * 0.01 - 0.02 * 0.004 + 0.01 * 0.002 = 0.00244, the midpoint
    heading 0.30122; the kappa columns of F are G D, G = d motion / d delta' at delta' (columns
    (c, s, 0), (-s, c, 0), (ex / 2, ey / 2, 1)), D = d delta' / d kappa (written out; the
    odometry does not depend on the latency: its column is 0); with P = 0 except Pkk and Q = 0,
    the predicted pose covariance is Fk Pkk Fk^T."""
    x0 = np.array([0.1, 0.2, 0.3])
    kappa = np.array([0.05, -0.02, 0.01, 0.02, -0.01, 0.005, 0.03, 0.004])
    d = np.array([0.01, 0.004, 0.002])
    pkk = calibration_cov(np.square([0.06, 0.05, 0.01, 0.007, 0.008, 0.008, 0.007]), 0.008**2)
    ekf = PoseEKF(x0, np.zeros((3, 3)), pkk)
    ekf.filter.x[3:] = kappa
    ekf.predict(d, np.zeros((3, 3)))
    dx, dy, dth = 0.01016, 0.00417, 0.00244
    mid = 0.3 + 0.5 * dth
    c, s = math.cos(mid), math.sin(mid)
    want = [0.1 + c * dx - s * dy, 0.2 + s * dx + c * dy, 0.3 + dth]
    np.testing.assert_allclose(ekf.x, want, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ekf.kappa, kappa, rtol=0, atol=0)
    ex, ey = -s * dx - c * dy, c * dx - s * dy  # d(x, y) / d theta at mid
    G = np.array([[c, -s, 0.5 * ex], [s, c, 0.5 * ey], [0.0, 0.0, 1.0]])
    D = np.array([[0, 0, 0, 0.01, 0.004, 0, 0, 0],  # dx' / d (t_xx, t_xy) = (dx, dy)
                  [0, 0, 0, 0, 0, 0.01, 0.004, 0],  # dy' / d (t_yx, t_yy)
                  [0.01, 0.004, 0.002, 0, 0, 0, 0, 0]])  # dth' / d (k_x, k_y, k_th) = delta
    Fk = G @ D
    assert Fk[2, 0] == 0.01 and Fk[0, 3] == pytest.approx(c * 0.01, abs=1e-18)
    var_th = 0.01**2 * 0.06**2 + 0.004**2 * 0.05**2 + 0.002**2 * 0.01**2
    assert ekf.P[2, 2] == pytest.approx(var_th, rel=1e-12)
    np.testing.assert_allclose(ekf.P, Fk @ pkk @ Fk.T, rtol=1e-12, atol=1e-22)
    np.testing.assert_allclose(ekf.cross_cov, Fk @ pkk, rtol=1e-12, atol=1e-22)
    np.testing.assert_allclose(ekf.kappa_cov, pkk, rtol=0, atol=0)  # a constant: no noise
    # the batched numpy EKF, on the same numbers
    X = np.concatenate([x0, kappa])[None]
    P = np.zeros((1, 11, 11))
    P[0, 3:, 3:] = pkk
    Xn, Pn = ekf_predict(X, P, d[None], np.zeros((1, 3, 3)))
    np.testing.assert_allclose(Xn[0, :3], want, rtol=0, atol=1e-15)
    np.testing.assert_allclose(Pn[0], ekf.filter.P, rtol=1e-12, atol=1e-22)


def test_the_update_moves_kappa_by_its_cross_covariance():
    """After a predict the heading is correlated with kappa; a heading fix then corrects kappa
    by K_k = P_kx H^T S^-1 (filterpy's 11-state update), toward the measured drift's sign; a
    position fix along the motion corrects t_xx the same way. The latency offset, whose prior
    is 0 here, stays 0."""
    pkk = calibration_cov(np.square([0.06, 0.06, 0.01, 0.01, 0.01, 0.01, 0.01]))
    ekf = PoseEKF(np.zeros(3), np.diag([1e-8, 1e-8, 1e-8]), pkk)
    for _ in range(25):  # 0.25 m forward along robot x
        ekf.predict(np.array([0.01, 0.0, 0.0]), np.diag([1e-10, 1e-10, 1e-10]))
    r = np.diag([np.inf, np.inf, 1e-6])
    ekf.update(np.array([0.0, 0.0, 0.01]), r)  # the heading is 0.01 rad more: k_x ~ 0.04
    assert 0.02 < ekf.kappa[0] < 0.045
    assert abs(ekf.kappa[1]) < 1e-9  # no motion along y: no information about k_y
    assert ekf.kappa_cov[0, 0] < 0.3 * pkk[0, 0]
    np.testing.assert_array_equal(ekf.kappa[3:], 0.0)  # a heading fix says nothing of scale
    ekf.update(np.array([0.2525, 0.0, 0.0]), np.diag([1e-8, np.inf, np.inf]))
    assert 0.004 < ekf.kappa[3] < 0.011  # 2.5 mm more than 0.25 m odometry: t_xx ~ 0.01
    assert abs(ekf.kappa[4]) < 1e-9  # no motion along y: nothing about t_xy
    assert ekf.kappa[7] == 0.0


def _engine_vs_model(world, config, steps, seed, slip_std=0.05):
    """SimCore(1) against SimPlant + the filterpy Localizer and the batched localize_step on
    the same seed: the pose, kappa and every covariance block, step by step."""
    from omni_env.engine.core import SimCore

    robot = dataclasses.replace(world.robot, wheels=dataclasses.replace(world.robot.wheels,
                                                                        slip_std=slip_std))
    task = tk.TaskParams(terminate_on_collision=False)
    sensor_rng, slip_rng = np.random.default_rng(seed).spawn(2)
    core = SimCore(1, robot, task, "wheels", localizer=config)
    core.set_walls(world.walls)
    core.set_routes(np.zeros(1, np.int64), [np.array([[1.0, 1.0]])])
    core.reset_rows(np.zeros(1, np.int64), world.start[None], sensor_rng)
    plant = SimPlant(world, np.random.default_rng(seed), robot=robot)
    plant.reset(world.start)
    loc = Localizer(world.walls, robot, config)
    loc.reset(world.start)
    xb, Pb = loc.model.initial_state(world.start[None])
    history = np.zeros((1, 4, 3))
    np.testing.assert_array_equal(core.P_kk[0], loc.ekf.kappa_cov)
    actions = np.random.default_rng(seed + 1).uniform(-1, 1, (steps, 3))
    worst = 0.0
    for k in range(steps):
        core.step(actions[k][None], slip_rng, sensor_rng)
        frame = plant.step(action_to_wheels(np.clip(actions[k], -1, 1), "wheels", robot))
        est = loc.update(frame)
        xb, Pb, _ = localize_step(xb, Pb, frame.encoders[None], frame.ir[None], world.walls,
                                  loc.model, history)
        e = loc.ekf
        got = (core.x[0], core.P[0], core.kappa[0], core.P_xk[0], core.P_kk[0])
        want = (est.pose, est.cov, e.kappa, e.cross_cov, e.kappa_cov)
        for a, b in zip(got, want, strict=True):
            worst = max(worst, float(np.abs(a - b).max()))
        worst = max(worst, float(np.abs(xb[0] - e.filter.x).max()),
                    float(np.abs(Pb[0] - e.filter.P).max()))
        assert worst < 1e-9, (k, worst)
    return e


@pytest.mark.parametrize("config", [
    {"drift_std": (0.06, 0.05, 0.01)},
    {"drift_std": (0.06, 0.05, 0.01, 0.008, 0.007, 0.009, 0.006)},
    # the latency state (H's d_tau column)
    {"drift_std": (0.1, 0.1, 0.0, 0.01, 0.0, 0.01, 0.01), "wheel_rel": 0.01,
     "bias_periods": 16.0, "ir_latency": 0.035, "ir_latency_std": 0.008},
    # the latency's spread in R instead
    {"drift_std": (0.06, 0.05, 0.01, 0.008, 0.007, 0.009, 0.006), "ir_latency": 0.035,
     "ir_latency_std": 0.008, "latency_state": False},
    # a tight innovation gate (1.5 sigma: it rejects often) with the latency's sample-time prior
    {"drift_std": (0.06, 0.05, 0.01, 0.008, 0.007, 0.009, 0.006), "ir_latency": 0.035,
     "gates": PairGates(innovation=1.5)},
])
def test_engine_equals_model_tier_with_calibration(config):
    """The engine's block-form predict and update (3 x 3 tuples, the kappa blocks column by
    column, the latency offset through its change of coordinates) equal filterpy's 11-state
    filter (a general H) and the batched numpy one to 1e-9 over a random drive with slip and
    IR noise (with an IR latency: the step history uses the corrected odometry); kappa moves,
    and a state with a zero prior stays 0."""
    world = generate_maze(np.random.default_rng(12), 3, 4)
    cfg = LocalizerConfig(**config)
    ekf = _engine_vs_model(world, cfg, 250, seed=9)
    prior = np.square([*cfg.drift_std, cfg.ir_latency_std if cfg.latency_state else 0.0])
    assert np.abs(ekf.kappa).max() > 1e-4
    assert np.all(np.diag(ekf.kappa_cov) <= prior + 1e-18)
    np.testing.assert_array_equal(ekf.kappa[prior == 0.0], 0.0)
    if len(config["drift_std"]) == 7:
        assert np.abs(ekf.kappa[3:7]).max() > 1e-5  # the translation block moves too
    if prior[7] > 0.0:  # the latency offset moves and is learnt from
        assert abs(ekf.kappa[7]) > 1e-5 and ekf.kappa_cov[7, 7] < 0.9 * prior[7]


def test_the_estimate_moves_to_a_known_plants_drift():
    """A plant whose wheel 0 is 3 % larger than its file (no slip): its odometry turns by
    kappa_true = (0.096, 0.056, 0.01) . delta too little. The navigator drives the paper maze's
    route three times with the margins ``from_tolerances`` states for a 3 % radius tolerance;
    over the second half of the run the estimate removes at least 85 % of the heading drift the
    odometry makes along the path driven (sum |(kappa_true - kappa) . delta| against
    sum |kappa_true . delta|; measured: 97.6 %), k_x ends within 30 % of the truth (0.0956
    against 0.096), and the (k_x, k_y) error below 0.2 of the prior's (kappa = 0; 0.035). With
    the margins correlated over 16 periods instead of 4 the learning was slow (k_x 0.030, 48 %
    of the drift removed): Q's wheel margin explained the drift as noise."""
    from baselines.waypoint import WaypointNavigator
    from omni_env.engine.core import SimCore

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    robot = world.robot
    r = robot.wheels.radius
    truth = dataclasses.replace(TrueRobot.from_robot(robot), wheel_radius=(1.03 * r, r, r),
                                slip_std=0.0)
    want = true_drift(truth, robot)[:3]
    # wheels at -60, 60, 180 deg, L = 0.09 m: A - I = M^-1 diag(0.03, 0, 0) M exactly, its
    # heading row 0.03 / (3 L) times M's row 0, (sin 60 deg, cos 60 deg, L)
    assert robot.wheels.center_dist == 0.09
    np.testing.assert_allclose(robot.wheels.angles_array, np.radians([-60, 60, 180]))
    np.testing.assert_allclose(want, np.array([math.sin(math.pi / 3), 0.5, 0.09]) * 0.03 / 0.27,
                               rtol=1e-9)
    config = LocalizerConfig.from_tolerances(Ranges(radius_rel=0.03), robot)
    core = SimCore(1, robot, tk.TaskParams(terminate_on_collision=False), slip=False,
                   localizer=config)
    core.set_walls(world.walls)
    laps = 3  # the closed route driven three times: the drift is learned over metres
    core.set_routes(np.zeros(1, np.int64), [np.concatenate([world.route] * laps)])
    core.set_plant(np.zeros(1, np.int64), truth)
    core.reset_rows(np.zeros(1, np.int64), world.start[None], np.random.default_rng(0))
    nav = WaypointNavigator(robot)
    nav.reset()
    rng = np.random.default_rng(1)
    kappas, deltas = [], []
    for _ in range(3000 * laps):
        action, _ = nav.predict(core.obs[0])
        core.step(action[None], None, rng)
        kappas.append(core.kappa[0, :3].copy())
        deltas.append(core.delta[0].copy())
        if core.done[0]:
            break
    assert core.index[0] == core.count[0]  # the route was driven
    K, D = np.array(kappas), np.array(deltas)
    half = len(K) // 2
    drift = np.abs(D[half:] @ want).sum()
    residual = np.abs(np.sum((want - K[half:]) * D[half:], axis=1)).sum()
    assert residual < 0.15 * drift, (residual, drift)  # measured: 0.024
    assert 0.7 * want[0] < K[-1, 0] < 1.3 * want[0]  # measured: 0.0956 against 0.096
    err, prior = np.hypot(*(want - K[-1])[:2]), np.hypot(*want[:2])
    assert err < 0.2 * prior, (err, prior)  # measured: 0.035


def test_the_translation_block_learns_a_wheel_scale_error():
    """A plant whose three wheels are all 2 % larger than the file (no slip): the true
    displacement is 1.02 times the odometry's, K = 0.02 I, so t_xx = t_yy = 0.02 and t_xy =
    t_yx = 0 (and k_th = 0.02, which a drive without turns cannot show). One lap of the paper
    maze's route with the navigator and a 3 % radius tolerance: the scale states end within
    15 % of 0.02 (measured 0.0182, 0.0202), the skew states near 0 (-0.0007, -0.0001), and
    their stds below 0.55 of the prior's (measured 0.23-0.45)."""
    from baselines.waypoint import WaypointNavigator
    from omni_env.engine.core import SimCore

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    robot = world.robot
    r = robot.wheels.radius
    truth = dataclasses.replace(TrueRobot.from_robot(robot), wheel_radius=(1.02 * r,) * 3,
                                slip_std=0.0)
    want = true_drift(truth, robot)
    np.testing.assert_allclose(want, [0, 0, 0.02, 0.02, 0, 0, 0.02], atol=1e-12)
    config = LocalizerConfig.from_tolerances(Ranges(radius_rel=0.03), robot)
    core = SimCore(1, robot, tk.TaskParams(terminate_on_collision=False), slip=False,
                   localizer=config)
    core.set_walls(world.walls)
    core.set_routes(np.zeros(1, np.int64), [world.route])
    core.set_plant(np.zeros(1, np.int64), truth)
    core.reset_rows(np.zeros(1, np.int64), world.start[None], np.random.default_rng(0))
    nav = WaypointNavigator(robot)
    nav.reset()
    rng = np.random.default_rng(1)
    for _ in range(3000):
        action, _ = nav.predict(core.obs[0])
        core.step(action[None], None, rng)
        if core.done[0]:
            break
    assert core.index[0] == core.count[0]  # the route was driven
    t = core.kappa[0, 3:7]
    np.testing.assert_allclose(t[[0, 3]], 0.02, rtol=0.15)
    assert np.abs(t[[1, 2]]).max() < 0.003
    sd = np.sqrt(np.diag(core.P_kk[0]))[3:7]
    assert np.all(sd < 0.55 * np.asarray(config.drift_std[3:]))


def test_envs_report_the_drift_estimate_when_calibrated():
    """``randomize=`` envs state the tolerances' margins (from_tolerances: calibration on) and
    report ``info["odometry_drift"]`` and ``info["ir_latency_offset"]`` [s]; an env without
    calibration has no such keys."""
    import gymnasium as gym

    from omni_env.vector_env import OmniNavVectorEnv

    env = gym.make("OmniEnv/RandomMaze-v0", randomize="realistic")
    _, info = env.reset(seed=3)
    np.testing.assert_array_equal(info["odometry_drift"], np.zeros(7))
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([0.6, -0.6, 0.0]))
    assert info["odometry_drift"].shape == (7,) and np.any(info["odometry_drift"] != 0.0)
    assert isinstance(info["ir_latency_offset"], float) and info["ir_latency_offset"] != 0.0
    _, info = gym.make("OmniEnv/RandomMaze-v0").reset(seed=3)
    assert "odometry_drift" not in info and "ir_latency_offset" not in info
    venv = OmniNavVectorEnv(num_envs=2, world="paper_maze.xml", randomize="realistic")
    venv.reset(seed=1)
    _, _, _, _, info = venv.step(np.tile([0.5, -0.5, 0.1], (2, 1)))
    assert info["odometry_drift"].shape == (2, 7) and info["_odometry_drift"].all()
    assert info["ir_latency_offset"].shape == (2,) and info["_ir_latency_offset"].all()


def test_the_batched_monte_carlo_runs_the_calibrated_filter():
    """``omni-nav localization-report``'s Monte Carlo (the batched localize_step) takes a
    calibrated config: the same plant and draws, pose outputs (3,) / (3, 3), and a different
    estimate than the 3-state filter's once kappa has moved."""
    from scripts.localization_report import run_monte_carlo

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    on = run_monte_carlo(world, 3, 150, seed=2, config=LocalizerConfig(drift_std=(0.06, 0.06,
                                                                                  0.01)))
    off = run_monte_carlo(world, 3, 150, seed=2)
    assert on.est_pose.shape == (3, 150, 3) and on.est_cov.shape == (3, 150, 3, 3)
    np.testing.assert_array_equal(on.true_pose, off.true_pose)
    np.testing.assert_array_equal(on.start_est, off.start_est)
    assert np.abs(on.est_pose - off.est_pose).max() > 1e-6
