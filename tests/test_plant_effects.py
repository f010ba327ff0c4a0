"""The true plant's effects (issue 16), held equal between the fused engine and the model tier.

The engine (``engine.core.SimCore`` with ``set_plant``) and the model tier
(``model.plant.plant_step`` with ``PlantParams.from_truth``) run the same true robot on the
same noise keys; only the parameters' derivation (``PlantParams.from_truth``) is common, the
arithmetic of each step is each tier's own.
"""

from __future__ import annotations

import numpy as np
import pytest

from omni_env import WORLDS_DIR
from omni_env.engine.core import SimCore
from omni_env.env import action_to_wheels, task_route
from omni_env.model import effects
from omni_env.model import task as tk
from omni_env.model.kinematics import wheel_matrix_robot
from omni_env.model.plant import PlantParams, PlantState, plant_step, reset_rows
from omni_env.randomization import PRESETS, sample_plant
from omni_env.world_xml import load_world


@pytest.fixture(scope="module")
def world():
    return load_world(WORLDS_DIR / "paper_maze.xml")


def test_from_truth_of_the_file_is_the_file(world):
    """An ideal true robot gives the nominal plant's numbers."""
    robot = world.robot
    truth = sample_plant(robot, None, np.random.default_rng(0))
    a, b = PlantParams.from_truth(truth), PlantParams.from_robot(robot)
    np.testing.assert_allclose(a.wheel_inv, b.wheel_inv, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(a.mounts, b.mounts)
    assert a.metres_per_count == b.metres_per_count and a.slip_std == b.slip_std


def test_true_kinematics_by_hand():
    """A wheel 2 % larger moves the body by 2 % more of that wheel's rim travel: the body
    displacement of a rim travel u is inv(M_true) (u * radius_i / radius)."""
    robot = load_world(WORLDS_DIR / "paper_maze.xml").robot
    truth = sample_plant(robot, None, np.random.default_rng(0))
    import dataclasses

    w = robot.wheels
    bigger = dataclasses.replace(truth, wheel_radius=(w.radius * 1.02, w.radius, w.radius))
    inv = PlantParams.from_truth(bigger).wheel_inv
    m = wheel_matrix_robot(w.angles_array, w.center_dist)
    u = np.array([0.01, -0.004, 0.002])
    np.testing.assert_allclose(m @ (inv @ u), u * [1.02, 1.0, 1.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(effects.true_wheel_matrix(w.angles_array, [w.center_dist] * 3),
                               m, rtol=0, atol=1e-15)


@pytest.mark.parametrize("preset", ["realistic", "harsh"])
def test_engine_equals_model_tier_on_true_robots(world, preset):
    """Step by step, with slip and sensor noise on: a core of three robots, each its own true
    robot, equals the model tier's plant of each true robot (pose to 1e-9, encoders, ADC sums
    and readings exactly or to 1e-9)."""
    nominal = world.robot
    n, steps = 3, 120
    rng = np.random.default_rng(11)
    truths = [sample_plant(nominal, PRESETS[preset], rng) for _ in range(n)]
    core = SimCore(n, nominal, tk.TaskParams(terminate_on_collision=False))
    core.set_walls(world.walls)
    core.set_routes(np.arange(n), [task_route(world)] * n)
    for i, t in enumerate(truths):
        core.set_plant(np.array([i]), t)
    assert core.slipping
    start = np.tile(world.start, (n, 1))
    core.reset_rows(np.arange(n), start, None)
    actions = np.random.default_rng(5).uniform(-1, 1, (steps, 3))
    refs = np.array([action_to_wheels(a, "wheels", nominal) for a in actions])
    models = []
    for t in truths:
        p = PlantParams.from_truth(t)
        s = PlantState.zeros(n, p.n_sensors)
        reset_rows(s, slice(None), start, world.walls, p)
        models.append((p, s))
    core_slip, core_sense = np.random.default_rng(1), np.random.default_rng(2)
    rngs = [(np.random.default_rng(1), np.random.default_rng(2)) for _ in range(n)]
    moved = 0.0
    for k in range(steps):
        core.step(np.tile(actions[k], (n, 1)), core_slip, core_sense)
        for i, ((p, s), (sr, nr)) in enumerate(zip(models, rngs)):
            out = plant_step(s, np.tile(refs[k], (n, 1)), world.walls, p, sr, nr)
            np.testing.assert_allclose(core.pose[i], s.pose[i], rtol=0, atol=1e-9)
            np.testing.assert_array_equal(core.encoders[i], out.encoders[i])
            np.testing.assert_array_equal(core.ir_adc[i], out.ir_adc[i])
            np.testing.assert_allclose(core.ir[i], out.ir[i], rtol=0, atol=1e-9)
            assert core.collision[i] == out.collision[i]
        moved = max(moved, float(np.abs(core.pose[0, :2] - core.pose[1, :2]).max()))
    assert moved > 1e-3  # the true robots really differ


def test_randomize_ideal_is_the_file_and_realistic_differs():
    """randomize="ideal" gives the trajectories of no randomization bit for bit (the true robot
    comes from its own child stream); "realistic" moves another robot, reports it in
    info["plant_params"] and the clearance of the body's edge, and keeps the nominal
    localizer."""
    import gymnasium as gym

    import omni_env  # noqa: F401  (registers the ids)

    runs = {}
    for randomize in (None, "ideal", "realistic"):
        env = gym.make("OmniEnv/PaperMaze-v0", randomize=randomize)
        obs, info = env.reset(seed=4)
        poses = [info["true_pose"]]
        for _ in range(30):
            obs, _, term, trunc, info = env.step(np.array([0.5, -0.5, 0.1]))
            poses.append(info["true_pose"])
        runs[randomize] = (np.array(poses), info)
        env.close()
    np.testing.assert_array_equal(runs[None][0], runs["ideal"][0])
    assert "plant_params" not in runs[None][1]
    assert np.abs(runs["realistic"][0] - runs[None][0]).max() > 1e-4
    info = runs["realistic"][1]
    pp = info["plant_params"]
    assert pp["wheel_radius"].shape == (3,) and pp["k1"].shape == (6,)
    assert 0.02 <= pp["slip_std"] <= 0.06
    world = load_world(WORLDS_DIR / "paper_maze.xml")
    edge = world.clearance(info["true_pose"][None, :2])[0] - world.robot.body_radius
    assert abs(info["clearance"] - edge) < 0.021  # blocks vs their wall lines (2 cm walls)
    assert info["clearance"] > 0


def test_vector_env_randomizes_each_env_per_episode():
    """Each env of the vector env draws its own true robot, as the single env of seed + i."""
    from omni_env.env import OmniNavEnv
    from omni_env.vector_env import OmniNavVectorEnv

    n = 3
    venv = OmniNavVectorEnv(n, randomize="realistic", terminate_on_collision=False)
    _, info = venv.reset(seed=7)
    radii = info["plant_params"]["wheel_radius"]
    assert radii.shape == (n, 3) and len({tuple(r) for r in radii}) == n
    assert info["clearance"].shape == (n,) and info["_clearance"].all()
    for i in range(n):
        env = OmniNavEnv(randomize="realistic", terminate_on_collision=False)
        _, one = env.reset(seed=7 + i)
        np.testing.assert_array_equal(one["plant_params"]["wheel_radius"], radii[i])
    before = venv.core._PP["wheel_inv"].copy()
    venv.reset(options={"reset_mask": np.array([False, True, False])})
    after = venv.core._PP["wheel_inv"]  # env i: row i + 1, refilled at env 1's reset only
    assert not np.array_equal(after[2], before[2])
    np.testing.assert_array_equal(after[[1, 3]], before[[1, 3]])
    assert venv.core._NP.shape == (1,)  # the localizer keeps the nominal robot
    venv.close()


def test_randomize_rejects_unknown_presets():
    from omni_env.env import OmniNavEnv

    with pytest.raises(ValueError, match="realistic"):
        OmniNavEnv(randomize="realstic")
