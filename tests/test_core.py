"""The fused engine against the numba-free model tier.

Each row function equals its numpy reference, and the fused step equals the component path step
by step: ``SimPlant`` (``model.plant``: numpy motors, motion, sweep, cast, ADC chain),
``Localizer`` (filterpy's EKF with ``model.ekf``, ``model.pairs``, ``model.fusion``), and the
batched ``model.task`` and ``model.observation`` functions. No code is shared with the engine:
the model tier imports no numba and the engine's kernels are written again in
``omni_env.engine`` (only constants such as the ziggurat tables and the one angle wrap are
common). Robots with 0, 1, 4 and 8 IR sensors run the same comparison."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from omni_env.engine.core import SimCore
from omni_env.engine.observation import observation_row
from omni_env.engine.task import task_row
from omni_env.engine.threads import workers
from omni_env.env import OmniNavEnv, action_to_wheels, task_route
from omni_env.localization import Localizer
from omni_env.maze import generate_maze
from omni_env.model import observation as ob
from omni_env.model import task as tk
from omni_env.model.geometry import circle_clearance
from omni_env.plant_core import PlantCore
from omni_env.robot import IRParams, RobotParams
from omni_env.sim_plant import SimPlant
from omni_env.vector_env import OmniNavVectorEnv

D_MAX = np.array([0.3, 0.3, 0.3, 0.3, 0.25, 0.35])


def _obs_row(pose, var, ir, wp, frac_num, frac_den):
    """observation_row on one robot, its inputs laid out as the core's arrays."""
    low, high = ob.observation_bounds(D_MAX)
    out = np.zeros((1, 17), dtype=np.float32)
    route = np.full((1, frac_den, 2), np.nan)
    k = min(frac_num, frac_den - 1)
    route[0, k] = wp
    observation_row(0, pose[None], np.diag(var)[None], ir[None], D_MAX, route,
                       np.array([frac_den]), np.array([frac_num]), low.astype(float),
                       high.astype(float), out)
    return out[0]


def test_observation_row_equals_build_observation():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        scale = rng.choice([1.0, 5.0, 3000.0])  # 3000: beyond the bounds, to exercise the clip
        pose = rng.uniform(-scale, scale, 3)
        var = rng.choice([1e-4, 0.0, -0.0, -1e-9, np.nan, np.inf, 2e6], 3)
        ir = rng.choice([0.05, 0.2, 0.29, 0.31, 1.0, -0.01, 0.0, np.nan, np.inf], 6)
        ir = np.where(rng.random(6) < 0.5, rng.uniform(0, 0.4, 6), ir)
        wp = rng.uniform(-scale, scale, 2)
        den = int(rng.integers(1, 5))
        num = int(rng.integers(0, den + 1))
        want = ob.build_observation(pose, np.diag(var), ir, D_MAX, wp, num / den)
        np.testing.assert_array_equal(_obs_row(pose, var, ir, wp, num, den), want)


def test_observation_row_by_hand():
    # robot at (1, 2) facing +y; waypoint 0.5 m ahead and 0.3 m to the right of it
    obs = _obs_row(np.array([1.0, 2.0, np.pi / 2]), np.array([0.04, 0.09, -1.0]),
                   np.array([0.1, np.nan, 0.5, np.inf, 0.2, 0.2]), np.array([1.3, 2.5]), 1, 2)
    np.testing.assert_allclose(obs[:4], [1, 2, 0, 1], atol=1e-7)
    np.testing.assert_allclose(obs[4:7], [0.2, 0.3, 0.0], rtol=1e-6)  # negative var -> std 0
    np.testing.assert_allclose(obs[7:13], [0.1, 0.3, 0.3, 0.3, 0.2, 0.2], rtol=1e-6)
    np.testing.assert_allclose(obs[13:], [0.5, -0.3, np.hypot(0.3, 0.5), 0.5], rtol=1e-6)


@pytest.mark.parametrize("params", [
    tk.TaskParams(),
    tk.TaskParams(w_near=-0.05, terminate_on_collision=False),
    tk.TaskParams(w_progress=0.0, w_time=0.0, w_near=-1.0, near_distance=0.1),
    tk.TaskParams(w_waypoint=0.0, w_collision=0.0),
    tk.TaskParams(w_clear=-0.1),
    tk.TaskParams(w_progress=0.0, w_near=-0.05, w_clear=-1.0, clear_margin=0.02),
    tk.TaskParams(w_loc=-0.05),
    tk.TaskParams(w_near=-0.05, w_clear=-0.3, w_loc=-0.5, loc_scale=0.01),
])
def test_task_row_equals_batched(params):
    rng = np.random.default_rng(1)
    weights = np.array([params.weights[k] for k in tk.TERMS])
    for _ in range(1000):
        n = int(rng.integers(1, 5))
        route = rng.uniform(-1, 1, (n, 2)).round(1)
        index = int(rng.integers(0, n + 1))
        prev = rng.uniform(-1, 1, 2)
        target = route[min(index, n - 1)]  # near the waypoint, sometimes exactly at tolerance
        xy = target + rng.choice([0.0, 0.1, 0.05, 0.3]) * np.array([1.0, 0.0])
        if rng.random() < 0.3:
            xy = rng.uniform(-1, 1, 2)
        collision = bool(rng.random() < 0.3)
        ir_true = rng.choice([0.01, 0.03, 0.069, 0.07, 0.2, np.inf, np.nan], 6)
        clearance = rng.choice([-0.001, 0.0, 0.01, 0.02, 0.039, 0.04, 0.2, np.inf])
        # the EKF's estimate: on the true position, within and beyond loc_scale of it
        est = np.array([xy[0], xy[1], 0.3]) + np.append(
            rng.choice([0.0, 0.001, 0.01, 0.02, 0.05]) * rng.normal(size=2), 0.0)
        true = np.array([xy[0], xy[1], 0.0])
        if rng.random() < 0.1:
            ir_true[:] = np.nan  # no ground truth
            clearance = np.nan
            est[:2] = np.nan  # an unknown error (the engine's pose is never NaN) gives no term
        want_index, reached, progress = tk.advance_route(prev, xy, route, n, index, 0.1)
        want_terms, want_reward = tk.reward_terms(progress, reached, collision, params, ir_true,
                                                  clearance, est, true)
        want_done = tk.terminated(want_index, n, collision, params)

        idx = np.array([index])
        terms = np.zeros((1, len(tk.TERMS)))
        reward, done = np.zeros(1), np.zeros(1, dtype=bool)
        task_row(0, prev[0], prev[1], true[None], route[None],
                 np.array([n]), idx, 0.1, np.array([collision]), ir_true[None],
                 np.array([clearance]), weights, params.near_distance, params.clear_margin,
                 params.terminate_on_collision, terms, reward, done, est[None],
                 params.loc_scale)
        assert idx[0] == int(want_index)
        for j, k in enumerate(tk.TERMS):
            assert terms[0, j] == float(want_terms[k]), k
        assert reward[0] == float(want_reward)
        assert done[0] == bool(want_done)


@pytest.mark.parametrize("mode", ["wheels", "body"])
def test_core_action_scaling_equals_action_to_wheels(mode, tmp_path):
    world = generate_maze(np.random.default_rng(2), 3, 3)
    core = SimCore(64, world.robot, tk.TaskParams(), mode, sensor_noise=False, slip=False)
    core.set_walls(world.walls)
    core.set_routes(np.arange(64), [task_route(world)] * 64)
    core.reset_rows(np.arange(64), np.tile(world.start, (64, 1)), None)
    a = np.random.default_rng(3).uniform(-1.5, 1.5, (64, 3))
    core.step(a, None, None)
    want = action_to_wheels(np.clip(a, -1, 1), mode, world.robot)
    np.testing.assert_allclose(core.refs, want, rtol=0, atol=1e-15)


def _component_run(world, task, mode, steps, seed, slip_std=None, robot=None, config=None):
    """The fused SimCore(1) and the component path on the same seed, step by step."""
    robot = world.robot if robot is None else robot
    if slip_std is not None:
        robot = dataclasses.replace(robot, wheels=dataclasses.replace(robot.wheels,
                                                                      slip_std=slip_std))
    route = task_route(world)
    root = np.random.default_rng(seed)
    sensor_rng, slip_rng = root.spawn(2)
    core = SimCore(1, robot, task, mode, localizer=config)
    core.set_walls(world.walls)
    core.set_routes(np.zeros(1, np.int64), [route])
    core.reset_rows(np.zeros(1, np.int64), world.start[None], sensor_rng)
    plant = SimPlant(world, np.random.default_rng(seed), robot=robot)  # the same two streams
    frame = plant.reset(world.start)
    loc = Localizer(world.walls, robot, config)
    loc.reset(world.start)
    np.testing.assert_array_equal(core.ir[0], frame.ir)
    actions = np.random.default_rng(seed + 1).uniform(-1, 1, (steps, 3))
    index, n = 0, len(route)
    worst = 0.0
    for k in range(steps):
        prev = plant.pose
        core.step(actions[k][None], slip_rng, sensor_rng)
        frame = plant.step(action_to_wheels(np.clip(actions[k], -1, 1), mode, robot))
        est = loc.update(frame)
        np.testing.assert_array_equal(core.encoders[0], frame.encoders)
        np.testing.assert_array_equal(core.ir_adc[0], frame.ir_adc)
        assert core.collision[0] == frame.collision
        np.testing.assert_allclose(core.pose[0], frame.true_pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(core.ir_true[0], plant.ir_true, rtol=0, atol=1e-12)
        clearance = circle_clearance(frame.true_pose[:2], world.walls) - robot.body_radius
        assert core.clearance[0] == pytest.approx(float(clearance), rel=0, abs=1e-12)
        worst = max(worst, float(np.abs(core.x[0] - est.pose).max()),
                    float(np.abs(core.P[0] - est.cov).max()))
        assert worst < 1e-9, (k, core.x[0], est.pose)
        np.testing.assert_allclose(core.odo[0], est.odometry, rtol=0, atol=1e-12)
        index, reached, progress = tk.advance_route(prev[:2], frame.true_pose[:2], route, n,
                                                    index, task.waypoint_tolerance)
        terms, reward = tk.reward_terms(progress, reached, frame.collision, task, plant.ir_true,
                                        clearance, est.pose, frame.true_pose)
        assert core.index[0] == index
        np.testing.assert_allclose(core.terms[0], [float(terms[t]) for t in tk.TERMS], atol=1e-9)
        assert core.reward[0] == pytest.approx(float(reward), abs=1e-9)
        assert core.done[0] == bool(tk.terminated(index, n, frame.collision, task))
        want_obs = ob.build_observation(est.pose, est.cov, frame.ir, core.d_max,
                                        tk.current_waypoint(route, n, index),
                                        tk.route_fraction(n, index))
        np.testing.assert_allclose(core.obs[0], want_obs, rtol=0, atol=1e-6)
        if core.done[0]:
            break
    return k + 1


@pytest.mark.parametrize("mode", ["wheels", "body"])
def test_fused_core_equals_component_path_with_noise(mode):
    """Same seed: the same noise (one key per stream and period), the same frames, and the
    fused EKF equal to filterpy's to 1e-9 over a long episode without termination."""
    from omni_env import WORLDS_DIR
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    task = tk.TaskParams(terminate_on_collision=False, w_near=-0.05, w_clear=-0.1, w_loc=-0.05)
    assert _component_run(world, task, mode, 500, seed=7) == 500


def test_fused_core_equals_component_path_with_slip_on_a_random_maze():
    world = generate_maze(np.random.default_rng(11), 4, 5)
    task = tk.TaskParams(terminate_on_collision=False)
    assert _component_run(world, task, "wheels", 400, seed=8, slip_std=0.05) == 400


@pytest.mark.parametrize("config", [
    {"cross_terms": False, "gates": {"position_needs_angle": False, "noise_ratio": np.inf}},
    {"gates": {"noise_ratio": 0.25}},
    {"quantization_in_r": False, "slip": 0.01, "gates": {"angle": 0.02, "position": 0.03}},
    {"wheel_rel": 0.01, "range_std": 0.0015, "range_rel": 0.02, "bias_periods": 9.0,
     "gates": {}},
])
def test_fused_core_equals_component_path_for_each_localizer_option(config):
    """The options of the estimator (NOMINAL fields: R's cross terms, the literal gates, the
    quantization in eq. 5, Q's slip, the stated wheel and range margins) reach the engine as
    they reach the filterpy Localizer."""
    from omni_env.localization import LocalizerConfig, PairGates

    kw = dict(config)
    kw["gates"] = PairGates(**kw["gates"])
    world = generate_maze(np.random.default_rng(12), 3, 4)
    task = tk.TaskParams(terminate_on_collision=False)
    assert _component_run(world, task, "wheels", 250, seed=9, slip_std=0.05,
                          config=LocalizerConfig(**kw)) == 250


def pairs_robot(axes_deg: tuple[float, ...]) -> RobotParams:
    """A robot with one pair of parallel sensors facing each of ``axes_deg`` [deg]."""
    sensors = []
    for axis in axes_deg:
        a = np.radians(axis)
        cx, cy = 0.08 * np.cos(a), 0.08 * np.sin(a)
        for side in (1.0, -1.0):
            sensors.append(IRParams(x=cx - side * 0.03 * np.sin(a), y=cy + side * 0.03 * np.cos(a),
                                    angle=float(a)))
    return RobotParams(name=f"pairs{len(axes_deg)}", sensors=tuple(sensors),
                       pairs=tuple((2 * k, 2 * k + 1) for k in range(len(axes_deg))))


SENSOR_ROBOTS = {
    0: RobotParams(name="blind", sensors=(), pairs=()),
    1: RobotParams(name="one", sensors=(IRParams(0.08, 0.0, 0.0),), pairs=()),
    4: pairs_robot((0.0, 180.0)),
    8: pairs_robot((0.0, 90.0, 180.0, -90.0)),
}


@pytest.mark.parametrize("n_sensors", sorted(SENSOR_ROBOTS))
def test_fused_core_equals_component_path_for_any_sensor_count(n_sensors):
    """Sizes come from the robot: the kernel's records and the observation (11 + n) follow the
    sensor count, and the fused step equals the model tier (a read past an array would not)."""
    from omni_env import WORLDS_DIR
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    robot = SENSOR_ROBOTS[n_sensors]
    assert robot.n_sensors == n_sensors
    task = tk.TaskParams(terminate_on_collision=False, w_near=-0.05, w_clear=-0.1,
                         clear_margin=0.1, w_loc=-0.1)
    assert _component_run(world, task, "body", 200, seed=21, slip_std=0.05, robot=robot) == 200


@pytest.mark.parametrize("n_sensors", sorted(SENSOR_ROBOTS))
def test_envs_take_any_sensor_count(n_sensors):
    """The single env and the vector env with 0, 1, 4, 8 sensors: spaces, observations and info
    sized by the robot, every observation inside its space, the two envs equal on one seed
    with the noise off."""
    import gymnasium as gym

    robot = SENSOR_ROBOTS[n_sensors]
    env = gym.make("OmniEnv/PaperMaze-v0", robot=robot, sensor_noise=False, slip=False)
    venv = gym.make_vec("OmniEnv/PaperMaze-v0", num_envs=2, robot=robot, sensor_noise=False,
                        slip=False, vectorization_mode="vector_entry_point")
    dim = 11 + n_sensors
    assert env.observation_space.shape == (dim,)
    assert venv.single_observation_space.shape == (dim,)
    obs, info = env.reset(seed=4)
    vobs, vinfo = venv.reset(seed=4)
    rng = np.random.default_rng(5)
    for _ in range(60):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        obs, _, term, trunc, info = env.step(a)
        vobs, *_, vinfo = venv.step(np.stack([a, a]))
        assert env.observation_space.contains(obs)
        assert info["ir_measured"].shape == info["ir_true"].shape == (n_sensors,)
        assert vinfo["ir_measured"].shape == (2, n_sensors)
        np.testing.assert_allclose(vobs[0], obs, rtol=0, atol=1e-6)
        if term or trunc:
            break
    d = ob.to_dict(obs)
    assert d["ir"].shape == (n_sensors,) and d["progress"].shape == (1,)
    assert ob.dict_space(np.ones(n_sensors)).contains(d)
    env.close()
    venv.close()


def test_each_robot_may_have_its_own_plant_parameters():
    """The PLANT table can hold several robots: robots pointed at another row move with its
    parameters (a larger wheel, a slower motor, a lower speed limit), with no new kernel
    argument, and equal the model tier's plant with those parameters; the localizer and the
    controller keep the NOMINAL robot."""
    from omni_env import WORLDS_DIR
    from omni_env.model.plant import PlantParams, PlantState, plant_step, reset_rows
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    nominal = world.robot
    true = dataclasses.replace(nominal, wheels=dataclasses.replace(
        nominal.wheels, radius=0.042, motor_tau=0.06, max_speed=0.8))
    n = 4
    core = SimCore(n, nominal, tk.TaskParams(terminate_on_collision=False), slip=False)
    core.set_walls(world.walls)
    core.set_routes(np.arange(n), [task_route(world)] * n)
    core.set_plant(np.array([1, 3]), true)  # every robot gets its own row; 1 and 3 refilled
    assert core.plant.tolist() == [1, 2, 3, 4] and core.nominal.tolist() == [0, 0, 0, 0]
    start = np.tile(world.start, (n, 1))
    core.reset_rows(np.arange(n), start, None)
    actions = np.random.default_rng(3).uniform(-1, 1, (40, 3))
    for a in actions:
        core.step(np.tile(a, (n, 1)), None, None)
    for robot, rows in ((nominal, [0, 2]), (true, [1, 3])):
        params = PlantParams.from_robot(robot)
        state = PlantState.zeros(len(rows), params.n_sensors)
        reset_rows(state, slice(None), start[rows], world.walls, params)
        for a in actions:  # the references come from the nominal robot (the controller)
            plant_step(state, np.tile(action_to_wheels(a, "wheels", nominal), (2, 1)),
                       world.walls, params)
        np.testing.assert_allclose(core.pose[rows], state.pose, rtol=0, atol=1e-12)
    assert np.abs(core.pose[1] - core.pose[0]).max() > 1e-3  # the true robot moved otherwise
    assert core._PP["metres_per_count"][2] == true.wheels.metres_per_count
    assert core._NP.shape == (1,)  # one believed robot for all
    assert core._NP["metres_per_count"][0] == nominal.wheels.metres_per_count


def test_single_env_on_a_plant_equals_the_fused_env():
    """OmniNavEnv(plant=SimPlant) runs PlantCore (filterpy); without a plant, SimCore(1): the
    two envs agree step by step on the same seed (with the ``loc`` term on: PlantCore compares
    the filterpy estimate with the plant's true pose)."""
    from omni_env import WORLDS_DIR
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    task = tk.TaskParams(w_loc=-0.05, loc_scale=0.005)
    fused = OmniNavEnv(world, terminate_on_collision=False, task=task)
    plant = SimPlant(world, np.random.default_rng(0))
    comp = OmniNavEnv(world, terminate_on_collision=False, plant=plant, task=task)
    assert isinstance(fused._core, SimCore) and isinstance(comp._core, PlantCore)
    obs_a, _ = fused.reset(seed=3)
    # the fused env's episode streams (np_random -> plant stream -> sensor, slip) for the plant
    plant._sensor_rng, plant._slip_rng = np.random.default_rng(3).spawn(2)[1].spawn(2)
    obs_b, _ = comp.reset(seed=3)
    np.testing.assert_allclose(obs_a, obs_b, rtol=0, atol=1e-6)
    rng = np.random.default_rng(4)
    loc = []
    for _ in range(300):
        a = rng.uniform(-1, 1, 3)
        oa, ra, ta, _, ia = fused.step(a)
        ob_, rb, tb, _, ib = comp.step(a)
        np.testing.assert_allclose(oa, ob_, rtol=0, atol=1e-6)
        assert ra == pytest.approx(rb, abs=1e-9) and ta == tb
        assert ia["reward_terms"]["loc"] == pytest.approx(ib["reward_terms"]["loc"], abs=1e-9)
        loc.append(ib["reward_terms"]["loc"])
        for key in ("true_pose", "pose_estimate", "pose_cov", "ir_true"):
            np.testing.assert_allclose(ia[key], ib[key], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(ia["ir_measured"], ib["ir_measured"])
        assert ia["waypoint_index"] == ib["waypoint_index"]
        assert ia["collision"] == ib["collision"]
    assert fused.last_estimate.pose.tolist() == ia["pose_estimate"].tolist()
    assert comp.last_frame.seq == fused.last_frame.seq == 300
    assert min(loc) < max(loc) < 0.0  # the term moved with the EKF's error, always a cost


@pytest.mark.parametrize("n", [3, 300])  # 300: one chunk per thread, local records per thread
def test_pickled_vector_env_continues_identically(n):
    """The core's arrays are views into its records and its kernel arguments are cached: a copy must
    rebind both to its own buffers (a stale view would step the original's robots), and hand
    the kernel the same array types (read-only maps: else the kernel compiles again, ~70 s)."""
    import copy
    import pickle

    from omni_env.engine import core as core_mod

    venv = OmniNavVectorEnv(n, terminate_on_collision=False)
    rng = np.random.default_rng(9)
    venv.reset(seed=9)
    for _ in range(5):
        venv.step(rng.uniform(-1, 1, (n, 3)))
    signatures = len(core_mod._period.signatures)
    clones = [copy.deepcopy(venv), pickle.loads(pickle.dumps(venv))]
    for _ in range(20):
        a = rng.uniform(-1, 1, (n, 3))
        want = venv.step(a)
        for clone in clones:
            got = clone.step(a)
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
            np.testing.assert_array_equal(got[4]["pose_estimate"], want[4]["pose_estimate"])
    assert not np.shares_memory(clones[1].core.x, venv.core.x)
    assert len(core_mod._period.signatures) == signatures  # no new specialization


def test_threads_and_local_records_do_not_change_a_single_number(monkeypatch):
    """Chunks in threads (N >= PARALLEL_MIN_ROBOTS), one chunk, and per-robot diagnostics all
    give identical steps: every robot's noise is indexed by the robot, not by its chunk."""
    from omni_env import WORLDS_DIR
    from omni_env.engine import core as core_mod
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    n = 300
    route = task_route(world)
    runs = []
    for threads_min, diagnostics in ((10**9, False), (1, False), (1, True)):
        monkeypatch.setattr(core_mod, "PARALLEL_MIN_ROBOTS", threads_min)
        core = SimCore(n, world.robot, tk.TaskParams(terminate_on_collision=False),
                       diagnostics=diagnostics)
        core.set_walls(world.walls)
        core.set_routes(np.arange(n), [route] * n)
        sensor_rng, slip_rng = np.random.default_rng(5).spawn(2)
        core.reset_rows(np.arange(n), np.tile(world.start, (n, 1)), sensor_rng)
        actions = np.random.default_rng(6).uniform(-1, 1, (25, n, 3))
        for a in actions:
            core.step(a, slip_rng, sensor_rng)
        runs.append((core.x.copy(), core.P.copy(), core.obs.copy(), core.ir.copy(),
                     core.reward.copy(), core.pose.copy()))
        assert len(core._chunks()) == (1 if threads_min > n else workers())
    for other in runs[1:]:
        for a, b in zip(runs[0], other):
            np.testing.assert_array_equal(a, b)


def test_skipped_robots_are_left_as_they_are_and_the_others_as_without_skip():
    """step(skip=mask): the masked robots' state and outputs stay bit for bit; the others step
    exactly as in a run without the mask (same keys: every robot's noise is its own), threaded
    chunks included."""
    from omni_env import WORLDS_DIR
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    n = 300  # >= PARALLEL_MIN_ROBOTS: the mask crosses the chunks
    route = task_route(world)
    skip = np.zeros(n, dtype=bool)
    skip[[0, 7, 149, 150, 151, 299]] = True
    cores = []
    for mask in (None, skip):
        core = SimCore(n, world.robot, tk.TaskParams(terminate_on_collision=False))
        core.set_walls(world.walls)
        core.set_routes(np.arange(n), [route] * n)
        sensor_rng, slip_rng = np.random.default_rng(3).spawn(2)
        core.reset_rows(np.arange(n), np.tile(world.start, (n, 1)), sensor_rng)
        before = (core._S.copy(), core.obs.copy(), core.collision.copy(), core.done.copy())
        for a in np.random.default_rng(4).uniform(-1, 1, (6, n, 3)):
            core.step(a, slip_rng, sensor_rng, skip=mask)
        cores.append(core)
    full, masked = cores
    keep = ~skip
    for name in ("pose", "wheel", "x", "P", "ir", "ir_true", "reward", "terms", "encoders",
                 "ir_adc", "index"):
        np.testing.assert_array_equal(getattr(masked, name)[keep], getattr(full, name)[keep])
    np.testing.assert_array_equal(masked.obs[keep], full.obs[keep])
    assert not np.array_equal(masked.pose[keep], world.start)  # the others did move
    after = (masked._S, masked.obs, masked.collision, masked.done)
    for name in before[0].dtype.names:  # every field of the skipped robots' records
        np.testing.assert_array_equal(before[0][name][skip], after[0][name][skip], err_msg=name)
    for a, b in zip(before[1:], after[1:]):
        np.testing.assert_array_equal(a[skip], b[skip])
    with pytest.raises(ValueError, match="skip must be a bool array"):
        masked.step(np.zeros((n, 3)), None, None, skip=np.zeros(n, dtype=int))


def test_outputs_filled_by_the_step_equal_a_copy_after_it():
    """step(gather=True) fills the next outputs() in the kernel (skipped robots and threaded
    chunks included): the same arrays as copying after a plain step, handed out once, and
    fresh again after reset_rows."""
    from omni_env import WORLDS_DIR
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    n = 300  # >= PARALLEL_MIN_ROBOTS: two chunks
    skip = np.zeros(n, dtype=bool)
    skip[[3, 150, 299]] = True
    runs = []
    for gather in (False, True):
        core = SimCore(n, world.robot, tk.TaskParams(terminate_on_collision=False))
        core.set_walls(world.walls)
        core.set_routes(np.arange(n), [task_route(world)] * n)
        sensor_rng, slip_rng = np.random.default_rng(5).spawn(2)
        core.reset_rows(np.arange(n), np.tile(world.start, (n, 1)), sensor_rng)
        outs = []
        for a in np.random.default_rng(6).uniform(-1, 1, (4, n, 3)):
            core.step(a, slip_rng, sensor_rng, skip=skip, gather=gather)
            outs.append(core.outputs())
        runs.append((core, outs))
    (_, copied), (core, filled) = runs
    for a, b in zip(copied, filled):
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(b[k], a[k], err_msg=k)
    assert np.isinf(filled[-1]["ir"]).any()  # invalid readings as inf, as the copy gives
    again = core.outputs()  # handed out once: this one is a new copy of the same state
    assert again["pose"] is not filled[-1]["pose"]
    np.testing.assert_array_equal(again["pose"], filled[-1]["pose"])
    core.step(np.zeros((n, 3)), None, None, gather=True)
    core.reset_rows(np.array([0]), np.array([[0.3, 0.3, 0.0]]), None)  # after the step
    np.testing.assert_array_equal(core.outputs()["pose"][0], [0.3, 0.3, 0.0])


def test_a_forked_child_steps_a_threaded_core():
    """The parent's thread pool does not survive fork: the child must start its own, not wait
    forever on the parent's dead workers."""
    import multiprocessing as mp

    venv = OmniNavVectorEnv(300, terminate_on_collision=False)
    venv.reset(seed=1)
    venv.step(np.zeros((300, 3)))  # the parent's pool is up

    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_step_in_child, args=(venv, q))
    p.start()
    p.join(30)
    if p.is_alive():
        p.kill()
    assert p.exitcode == 0 and q.get(timeout=5) == 300


def _step_in_child(venv, q):
    obs, *_ = venv.step(np.zeros((300, 3)))
    q.put(len(obs))


@pytest.mark.parametrize("diagnostics", [False, True])
def test_reset_rows_equals_the_stage_functions(diagnostics):
    """The fused reset of a few rows: the plant's reset_rows + sense (the same ADC key), the EKF
    at the wrapped pose with the initial covariance, build_observation; other rows untouched."""
    from omni_env import WORLDS_DIR
    from omni_env.model.kinematics import wrap_angle
    from omni_env.model.plant import PlantState, reset_rows, sense
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    n = 9
    core = SimCore(n, world.robot, tk.TaskParams(), diagnostics=diagnostics)
    core.set_walls(world.walls)
    core.set_routes(np.arange(n), [task_route(world)] * n)
    rng = np.random.default_rng(1)
    core.reset_rows(np.arange(n), np.tile(world.start, (n, 1)), rng)
    for a in np.random.default_rng(2).uniform(-1, 1, (5, n, 3)):
        core.step(a, None, rng)
    before = {k: getattr(core, k).copy() for k in ("pose", "x", "P", "ir", "obs", "index")}
    rows = np.array([6, 2, 3])
    poses = np.array([[0.3, 0.3, 7.0], [0.31, 0.29, -3.5], [0.3, 0.3, 0.2]])
    key_rng = np.random.default_rng(7)
    core.reset_rows(rows, poses, np.random.default_rng(7))

    state = PlantState.zeros(len(rows), core.params.n_sensors)
    reset_rows(state, slice(None), poses, world.walls, core.params)
    d, sums, dist = sense(state.pose, world.walls, core.params, key_rng,
                          true_dist=state.ir_delay)
    start = poses.copy()
    start[:, 2] = wrap_angle(start[:, 2])
    np.testing.assert_array_equal(core.pose[rows], poses)
    # the model's vectorized cast agrees with the engine's per-beam cast to rounding
    np.testing.assert_allclose(core.ir_true[rows], d, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(core.ir_adc[rows], sums)
    np.testing.assert_array_equal(core.ir[rows], dist)
    np.testing.assert_allclose(core.state.ir_delay[rows], state.ir_delay, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(core.x[rows], start)
    np.testing.assert_array_equal(core.P[rows], np.broadcast_to(core.model.init_cov, (3, 3, 3)))
    assert not core.encoders[rows].any() and not core.wheel[rows].any()
    assert not core.index[rows].any() and not core.done[rows].any()
    assert not core.reward[rows].any() and not core.terms[rows].any()
    route = task_route(world)
    obs = ob.build_observation(start, core.P[rows], dist, core.d_max, route[0], 0.0)
    np.testing.assert_array_equal(core.obs[rows], np.asarray(obs, dtype=np.float32))
    if diagnostics:
        assert np.isnan(core.fz[rows]).all() and np.isinf(core.fvar[rows]).all()
        assert np.isinf(core.expected[rows]).all() and not core.pacc[rows].any()
    others = np.setdiff1d(np.arange(n), rows)
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(core, k)[others], v[others])
    with pytest.raises(IndexError, match="reset rows"):
        core.reset_rows(np.array([n]), poses[:1], None)
