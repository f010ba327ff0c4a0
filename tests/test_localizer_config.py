"""LocalizerConfig's options for users: the paper's literal gates by name, and a start drawn
from P0 (``init_from_p0``) in the model tier and the engine."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import WORLDS

from omni_env.engine.core import SimCore
from omni_env.env import task_route
from omni_env.localization import LocalizerConfig, LocalizerModel
from omni_env.model import task as tk
from omni_env.world_xml import load_world


@pytest.fixture(scope="module")
def world():
    return load_world(WORLDS / "paper_maze.xml")


def test_paper_gates_are_a_named_option():
    paper = LocalizerConfig.paper()
    assert not paper.gates.position_needs_angle
    assert (paper.gates.angle, paper.gates.position) == (0.012, 0.05)
    assert not LocalizerConfig().gates.position_needs_angle  # the paper's independent gates
    assert LocalizerConfig().gates.noise_ratio == 0.5  # the default's one change: the noise gate
    assert LocalizerConfig.paper(ir_latency=0.04).ir_latency == 0.04



def _core(world, n, config):
    core = SimCore(n, world.robot, tk.TaskParams(), "wheels", localizer=config)
    core.set_walls(world.walls)
    core.set_routes(np.arange(n), [task_route(world)] * n)
    return core


def test_default_start_is_the_true_pose(world):
    core = _core(world, 3, None)
    start = np.tile(world.start, (3, 1))
    core.reset_rows(np.arange(3), start, np.random.default_rng(0))
    np.testing.assert_array_equal(core.x, start)
    assert not LocalizerConfig().init_from_p0


def test_init_from_p0_draws_the_start_from_p0(world):
    """The engine's start estimates are the model tier's draw (same generator state), and over
    many robots their spread is P0."""
    n = 4000
    config = LocalizerConfig(init_from_p0=True)
    model = LocalizerModel.from_robot(world.robot, config)
    core = _core(world, n, config)
    start = np.tile(world.start, (n, 1))
    core.reset_rows(np.arange(n), start, None, np.random.default_rng(5))
    want = model.initial_estimate(start, np.random.default_rng(5))
    np.testing.assert_array_equal(core.x, want)
    np.testing.assert_array_equal(core.P, np.broadcast_to(model.init_cov, (n, 3, 3)))
    e = core.x - start
    cov = np.cov(e.T)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), config.init_std, rtol=0.05)
    assert np.abs(e.mean(0) / np.asarray(config.init_std)).max() < 0.1
    with pytest.raises(ValueError, match="generator"):
        model.initial_estimate(start[:1], None)


def test_envs_take_a_localizer_config():
    """``localizer=`` reaches the envs' estimator; init_from_p0 draws from the env's np_random
    (the same seed, the same start estimate; another seed, another)."""
    import gymnasium as gym

    import omni_env  # noqa: F401  (registers the ids)
    from omni_env.vector_env import OmniNavVectorEnv

    cfg = LocalizerConfig(init_from_p0=True, ir_latency=0.04)

    def start(seed):
        env = gym.make("OmniEnv/PaperMaze-v0", localizer=cfg).unwrapped
        env.reset(seed=seed)
        assert env._core.model.latency_periods == pytest.approx(1.0)
        return env._core.x[0].copy(), env._core.pose[0].copy()

    (a, truth), (b, _), (c, _) = start(1), start(1), start(2)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - truth).max() > 0 and np.abs(a - c).max() > 0
    venv = OmniNavVectorEnv(2, localizer=cfg)
    venv.reset(seed=0)
    assert venv.core.model.init_from_p0 and np.abs(venv.core.x - venv.core.pose).max() > 0
