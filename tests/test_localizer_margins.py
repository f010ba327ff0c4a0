"""The estimator's stated margins (issue 16): wheel and range tolerances, the latency's
uncertainty, their correlation over ``bias_periods``, and the margins the envs derive from a
randomization's tolerances. Expected values are computed by hand from the formulas in
``LocalizerConfig``'s docstring, not through the code under test."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import WORLDS

from omni_env.localization import LocalizerConfig, LocalizerModel, absolute_pose
from omni_env.localization.localizer import shift_covariance
from omni_env.model.ir_sensor import distance_variance
from omni_env.randomization import PRESETS, Ranges
from omni_env.robot import default_robot
from omni_env.world_xml import load_world


@pytest.fixture(scope="module")
def world():
    return load_world(WORLDS / "paper_maze.xml")


def test_from_tolerances_of_the_realistic_preset_by_hand():
    robot = default_robot()
    cfg = LocalizerConfig.from_tolerances(PRESETS["realistic"], robot)
    r3 = math.sqrt(3.0)
    # wheels: radius 1.5 %, centre distance 2 %, axis 1 deg, uniform half-widths
    assert cfg.wheel_rel == pytest.approx(math.sqrt(0.015**2 + 0.02**2 + math.radians(1) ** 2)
                                          / r3, rel=1e-12)
    # range: mount 2 mm along the beam, k1 3 % of 0.1881 / 4.6779 m; gain 3 %, beam 1.5 deg
    assert cfg.range_std == pytest.approx(math.hypot(0.002, 0.03 * 0.1881 / 4.6779) / r3,
                                          rel=1e-12)
    assert cfg.range_rel == pytest.approx(math.hypot(0.03, math.radians(1.5)) / r3, rel=1e-12)
    assert cfg.ir_latency == pytest.approx(0.035)  # the middle of 20-50 ms
    assert cfg.ir_latency_std == pytest.approx(0.03 / math.sqrt(12.0))
    assert cfg.slip == pytest.approx(0.06 / 2.0)  # 6 % per 10 ms tick, 4 ticks a period
    assert cfg.bias_periods == 4.0
    assert LocalizerConfig.from_tolerances(PRESETS["realistic"], robot, slip=0.1).slip == 0.1


@pytest.mark.parametrize("preset", ["ideal", "paper"])
def test_tolerance_free_presets_state_no_margins(preset):
    """No tolerances: the same LocalizerModel numbers as the default config."""
    robot = default_robot()
    a = LocalizerModel.from_robot(robot, LocalizerConfig.from_tolerances(PRESETS[preset], robot))
    b = LocalizerModel.from_robot(robot, LocalizerConfig())
    assert (a.range_var, a.range_rel, a.latency_var, a.latency_periods) == (0.0, 0.0, 0.0, 0.0)
    assert a.noise == b.noise


def test_margins_reach_the_model_scaled_by_bias_periods():
    robot = default_robot()
    cfg = LocalizerConfig(slip=0.02, wheel_rel=0.01, range_std=0.002, range_rel=0.03,
                          ir_latency=0.04, ir_latency_std=0.01, bias_periods=9.0)
    m = LocalizerModel.from_robot(robot, cfg)
    assert m.noise.slip == pytest.approx(math.hypot(0.02, 0.01 * 3.0))
    assert m.range_var == pytest.approx(9.0 * 0.002**2)
    assert m.range_rel == pytest.approx(3.0 * 0.03)
    assert m.latency_var == pytest.approx((0.01 / 0.04) ** 2)


def test_range_margin_enters_the_pair_variance_by_eq_12(world):
    """A robot square to a wall, both sensors of the front pair at the expected distance: the
    pair angle's variance is (1 / (2 Ls))^2 (v1 + v2) (eq. 12 at beta = 0) with v = eq. 5 plus
    range_std^2 + (range_rel d)^2."""
    robot = world.robot
    margin = LocalizerConfig(range_std=0.003, range_rel=0.05)
    base = LocalizerModel.from_robot(robot)
    with_m = LocalizerModel.from_robot(robot, margin)
    from omni_env.model.expected import expected_readings

    g = base.geometry

    def square_pair(pose):  # a pair whose two beams see one wall at the same valid distance
        expected, _ = expected_readings(pose, base.mounts, world.walls)
        for p in range(g.n_pairs):
            d1, d2 = expected[g.first[p]], expected[g.second[p]]
            if 0.08 < d1 < 0.4 and abs(d1 - d2) < 1e-12:
                return p, expected
        return None

    found = None
    for x in np.linspace(0.1, 2.0, 39):
        for y in np.linspace(0.1, 2.0, 39):
            found = square_pair(np.array([x, y, 0.0]))
            if found is not None:
                pose = np.array([x, y, 0.0])
                break
        if found is not None:
            break
    assert found is not None
    pair, expected = found
    ir = np.full(expected.shape, np.nan)
    ir[[g.first[pair], g.second[pair]]] = expected[[g.first[pair], g.second[pair]]]
    a, b = base.geometry.first[pair], base.geometry.second[pair]
    ls = float(base.geometry.half_spacing[pair])
    d = ir[[a, b]]
    for model, extra in ((base, 0.0), (with_m, 0.003**2 + (0.05 * d) ** 2)):
        fix = absolute_pose(pose, ir, world.walls, model)
        v = distance_variance(ir, model.ir, include_quantization=True)[[a, b]] + extra
        want = (1.0 / (2.0 * ls)) ** 2 * v.sum()
        assert fix.pairs.var[pair, 2] == pytest.approx(want, rel=1e-9)


def test_latency_uncertainty_adds_the_step_outer_product():
    robot = default_robot()
    m = LocalizerModel.from_robot(robot, LocalizerConfig(ir_latency=0.06, ir_latency_std=0.02))
    Q = np.diag([1e-6, 2e-6, 3e-6])
    step = np.array([0.01, -0.004, 0.002])
    want = 1.5 * Q + (0.02 / 0.04) ** 2 * np.outer(step, step)  # 1.5 periods of Q
    np.testing.assert_allclose(shift_covariance(Q, step, m), want, rtol=1e-12, atol=0)


def test_margins_are_validated():
    with pytest.raises(ValueError, match="range_std"):
        LocalizerConfig(range_std=-1e-3)
    with pytest.raises(ValueError, match="bias_periods"):
        LocalizerConfig(bias_periods=float("nan"))
    with pytest.raises(ValueError, match="ir_latency_std needs"):
        LocalizerConfig(ir_latency_std=0.01)


def test_envs_derive_the_margins_from_randomize():
    import gymnasium as gym

    import omni_env  # noqa: F401  (registers the ids)
    from omni_env.vector_env import OmniNavVectorEnv

    want = LocalizerConfig.from_tolerances(PRESETS["realistic"], default_robot())
    env = gym.make("OmniEnv/RandomMaze-v0", randomize="realistic").unwrapped
    assert env.localizer_config == want
    assert env._core.model.range_var == pytest.approx(4 * want.range_std**2)  # bias_periods
    own = LocalizerConfig(slip=0.04)
    assert gym.make("OmniEnv/RandomMaze-v0", randomize="realistic",
                    localizer=own).unwrapped.localizer_config == own
    assert OmniNavVectorEnv(2, randomize="realistic").localizer_config == want
    assert gym.make("OmniEnv/RandomMaze-v0").unwrapped.localizer_config == LocalizerConfig()


def test_margins_make_the_estimate_consistent_under_realistic_mismatch():
    """The navigator on 6 random mazes, each with a plant drawn from "realistic": told the
    tolerances' margins the EKF's mean NEES is at most its band's upper end; told nothing
    (the default config) it is far overconfident."""
    import gymnasium as gym

    import omni_env  # noqa: F401  (registers the ids)
    from scripts.evaluate import make_agent, nees_band, run_episode

    def mean_nees(localizer):
        env = gym.make("OmniEnv/RandomMaze-v0", randomize="realistic", localizer=localizer,
                       max_episode_steps=2000)
        agent, _ = make_agent("waypoint", robot=env.unwrapped.robot)
        return float(np.mean([run_episode(agent, env, seed).mean_nees for seed in range(6)]))

    upper = nees_band(6)[1]
    assert mean_nees(None) <= upper
    assert mean_nees(LocalizerConfig()) > 3 * upper


def test_ranges_without_slip_keep_the_stated_default():
    robot = default_robot()
    assert LocalizerConfig.from_tolerances(Ranges(), robot).slip == LocalizerConfig().slip
