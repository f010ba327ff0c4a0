"""The single env's scalar fast paths equal the batched task / observation functions."""

from __future__ import annotations

import numpy as np
import pytest

from omni_env import observation as ob
from omni_env import task as tk
from omni_env.env import OmniNavEnv, action_to_wheels, check_action
from omni_env.vector_env import OmniNavVectorEnv

D_MAX = (0.3, 0.3, 0.3, 0.3, 0.25, 0.35)


def _random_case(rng: np.random.Generator) -> tuple:
    scale = rng.choice([1.0, 5.0, 3000.0])  # 3000: beyond the bounds, to exercise the clip
    pose = rng.uniform(-scale, scale, 3)
    var = rng.choice([1e-4, 0.0, -0.0, -1e-9, np.nan, np.inf, 2e6], 3)
    ir = rng.choice([0.05, 0.2, 0.29, 0.31, 1.0, -0.01, 0.0, np.nan, np.inf], 6)
    ir = np.where(rng.random(6) < 0.5, rng.uniform(0, 0.4, 6), ir)
    wp = rng.uniform(-scale, scale, 2)
    frac = float(rng.integers(0, 5)) / 4.0
    return pose, var, ir, wp, frac


def test_build_observation_one_equals_batched():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        pose, var, ir, wp, frac = _random_case(rng)
        want = ob.build_observation(pose, np.diag(var), ir, np.array(D_MAX), wp, frac)
        got = ob.build_observation_one(pose.tolist(), var.tolist(), ir.tolist(), D_MAX,
                                       wp.tolist(), frac)
        assert got.dtype == np.float32 and got.shape == (17,)
        np.testing.assert_array_equal(got, want)


def test_build_observation_one_by_hand():
    # robot at (1, 2) facing +y; waypoint 0.5 m ahead and 0.3 m to the right of it
    obs = ob.build_observation_one([1.0, 2.0, np.pi / 2], [0.04, 0.09, -1.0],
                                   [0.1, np.nan, 0.5, np.inf, 0.2, 0.2], D_MAX, [1.3, 2.5], 0.5)
    np.testing.assert_allclose(obs[:4], [1, 2, 0, 1], atol=1e-7)
    np.testing.assert_allclose(obs[4:7], [0.2, 0.3, 0.0], rtol=1e-6)  # negative var -> std 0
    np.testing.assert_allclose(obs[7:13], [0.1, 0.3, 0.3, 0.3, 0.2, 0.2], rtol=1e-6)
    np.testing.assert_allclose(obs[13:], [0.5, -0.3, np.hypot(0.3, 0.5), 0.5], rtol=1e-6)


def test_advance_route_one_equals_batched():
    rng = np.random.default_rng(1)
    for _ in range(2000):
        n = int(rng.integers(1, 5))
        route = rng.uniform(-1, 1, (n, 2)).round(1)
        index = int(rng.integers(0, n + 1))
        prev = rng.uniform(-1, 1, 2)
        # near the current waypoint, sometimes exactly at the tolerance
        target = route[min(index, n - 1)]
        xy = target + rng.choice([0.0, 0.1, 0.05, 0.3]) * np.array([1.0, 0.0])
        if rng.random() < 0.3:
            xy = rng.uniform(-1, 1, 2)
        want = tk.advance_route(prev, xy, route, n, index, 0.1)
        got = tk.advance_route_one(*prev.tolist(), *xy.tolist(), route.tolist(), index, 0.1)
        assert isinstance(got[0], int) and isinstance(got[1], bool)
        assert got[0] == int(want[0]) and got[1] == bool(want[1])
        assert got[2] == float(want[2])


@pytest.mark.parametrize("params", [
    tk.TaskParams(),
    tk.TaskParams(w_near=-0.05),
    tk.TaskParams(w_progress=0.0, w_time=0.0, w_near=-1.0, near_distance=0.1),
    tk.TaskParams(w_waypoint=0.0, w_collision=0.0),
])
def test_reward_terms_one_equals_batched(params):
    rng = np.random.default_rng(2)
    for _ in range(500):
        progress = float(rng.normal(0, 0.01))
        reached, collision = bool(rng.random() < 0.3), bool(rng.random() < 0.3)
        ir_true = rng.choice([0.01, 0.03, 0.069, 0.07, 0.2, np.inf, np.nan], 6)
        if rng.random() < 0.1:
            ir_true[:] = np.nan  # no ground truth
        terms, reward = tk.reward_terms(progress, reached, collision, params, ir_true)
        got_terms, got_reward = tk.reward_terms_one(progress, reached, collision, params,
                                                    ir_true.tolist())
        assert list(got_terms) == list(tk.TERMS)
        for k in tk.TERMS:
            assert got_terms[k] == float(terms[k]), k
        assert got_reward == float(reward)
        assert got_reward == pytest.approx(sum(got_terms.values()))


def test_zero_weight_term_is_not_computed():
    # w_near = 0 (the default): ir_true is never read, so even an unusable one gives 0.0
    p = tk.TaskParams()
    terms, reward = tk.reward_terms(np.array([0.1, 0.0]), np.zeros(2, bool), np.zeros(2, bool),
                                    p, ir_true="not distances")
    np.testing.assert_array_equal(terms["near"], [0.0, 0.0])
    np.testing.assert_allclose(reward, [10 * 0.1 - 0.01, -0.01])
    one, _ = tk.reward_terms_one(0.1, False, False, p, ir_true=["not distances"])
    assert one["near"] == 0.0
    with pytest.raises(ValueError):  # with a weight the term is computed (and fails here)
        tk.reward_terms(0.1, False, False, tk.TaskParams(w_near=-0.05), ir_true="x")


def test_clip_scalar_is_np_clip():
    for v in [-2.0, -1.0, -0.5, 0.0, -0.0, 0.5, 1.0, 3.0, np.inf, -np.inf]:
        assert tk.clip_scalar(v, -1.0, 1.0) == np.clip(v, -1.0, 1.0)
    assert np.isnan(tk.clip_scalar(np.nan, -1.0, 1.0))


@pytest.mark.parametrize("mode", ["wheels", "body"])
def test_action_refs_equal_batched(mode):
    env = OmniNavEnv(action_mode=mode)
    rng = np.random.default_rng(3)
    for a in rng.uniform(-1.5, 1.5, (300, 3)).astype(np.float32):
        want = action_to_wheels(check_action(a), mode, env.robot)
        np.testing.assert_array_equal(env._action_refs(a), want)
    for bad in ([np.nan, 0, 0], [0, np.inf, 0]):
        with pytest.raises(ValueError, match="finite"):
            env._action_refs(bad)
    with pytest.raises(ValueError, match="shape"):
        env._action_refs([0.0, 0.0])


@pytest.mark.parametrize("kwargs", [{}, {"task": tk.TaskParams(w_near=-0.05)}])
def test_env_step_equals_batched_functions(kwargs):
    """Every step's observation, reward terms and done, recomputed with the batched functions
    from what the step reported (info and the last frame)."""
    env = OmniNavEnv(**kwargs)
    rng = np.random.default_rng(4)
    _, info = env.reset(seed=4)
    n_checked = n_near = 0
    for _ in range(400):
        prev_xy, prev_index = info["true_pose"][:2], info["waypoint_index"]
        obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, 3))
        route = info["route"]
        n = len(route)
        want_obs = ob.build_observation(
            info["pose_estimate"], info["pose_cov"], env.last_frame.ir, env._d_max,
            tk.current_waypoint(route, n, info["waypoint_index"]),
            tk.route_fraction(n, info["waypoint_index"]),
        )
        np.testing.assert_array_equal(obs, want_obs)
        index, reached, progress = tk.advance_route(prev_xy, info["true_pose"][:2], route, n,
                                                    prev_index, env.task.waypoint_tolerance)
        assert int(index) == info["waypoint_index"]
        terms, want_reward = tk.reward_terms(progress, reached, info["collision"], env.task,
                                             info["ir_true"])
        assert reward == float(want_reward)
        assert info["reward_terms"] == {k: float(v) for k, v in terms.items()}
        assert term == bool(tk.terminated(index, n, info["collision"], env.task))
        n_checked += 1
        n_near += info["reward_terms"]["near"] != 0.0
        if term or trunc:
            _, info = env.reset()
    assert n_checked == 400
    if env.task.w_near != 0.0:
        assert n_near > 0  # random actions run into walls: the term was exercised


def test_vector_env_one_robot_observation_equals_batched():
    venv = OmniNavVectorEnv(1, max_episode_steps=50)
    rng = np.random.default_rng(5)
    obs, _ = venv.reset(seed=5)
    for _ in range(200):
        want = ob.build_observation(
            venv.x, venv.P, venv._ir, venv._d_max,
            tk.current_waypoint(venv.route, venv.count, venv.index),
            tk.route_fraction(venv.count, venv.index),
        )
        assert obs.shape == (1, 17)
        np.testing.assert_array_equal(obs, want)
        obs, *_ = venv.step(rng.uniform(-1, 1, (1, 3)))
