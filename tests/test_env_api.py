"""API conformance of OmniNavEnv (tier b) plus the observation and task functions (tier a)."""

from __future__ import annotations

import copy
import math
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import WORLDS
from gymnasium.utils.env_checker import check_env as gym_check_env

import omni_env
from omni_env.env import OmniNavEnv, action_to_wheels
from omni_env.model import observation as ob
from omni_env.model import task as tk
from omni_env.model.kinematics import wheel_speeds_robot
from omni_env.robot import default_robot

PAPER = str(WORLDS / "paper_maze.xml")
CORRIDOR = str(WORLDS / "corridor.xml")
IDS = {
    "OmniEnv/PaperMaze-v0": {},
    "OmniEnv/RandomMaze-v0": {"rows": (3, 4), "cols": (3, 4)},
    "OmniEnv/Nav-v0": {"world": CORRIDOR},
}


# -- tier a: the observation ----------------------------------------------------------------------
def test_layout_is_contiguous_and_matches_the_box():
    covered = np.concatenate([np.arange(f.start, f.start + f.size) for f in ob.FIELDS])
    assert covered.tolist() == list(range(ob.OBS_DIM))
    box = ob.vector_space(1.0)
    assert box.shape == (17,) and box.dtype == np.float32
    d = ob.dict_space(1.0)
    assert sum(s.shape[0] for s in d.spaces.values()) == 17


def test_observation_by_hand():
    # heading 90 deg: a waypoint 1 m "north" of the robot is 1 m straight ahead (robot x)
    obs = ob.build_observation(
        pose=np.array([1.0, 2.0, math.pi / 2]),
        cov=np.diag([0.01, 0.04, 0.09]),
        ir_measured=np.array([0.5, np.nan, 0.2, 0.3, 0.9, 0.1]),
        d_max=np.ones(6),
        waypoint=np.array([1.0, 3.0]),
        route_fraction=0.25,
    )
    expected = [1, 2, 0, 1, 0.1, 0.2, 0.3, 0.5, 1.0, 0.2, 0.3, 0.9, 0.1, 1, 0, 1, 0.25]
    np.testing.assert_allclose(obs, expected, atol=1e-7)
    # a waypoint to the robot's left (heading 0, waypoint at +y) has robot-frame y > 0
    obs = ob.build_observation(np.zeros(3), np.eye(3), np.ones(6), np.ones(6),
                               np.array([0.0, 2.0]), 0.0)
    np.testing.assert_allclose(obs[13:16], [0.0, 2.0, 2.0], atol=1e-7)


def test_observation_is_batched_and_clipped():
    pose = np.array([[0.0, 0.0, 0.0], [5e3, 0.0, 0.0]])
    obs = ob.build_observation(pose, np.tile(np.eye(3), (2, 1, 1)), np.ones((2, 6)),
                               np.ones(6), np.zeros((2, 2)), np.zeros(2))
    assert obs.shape == (2, 17)
    assert obs[1, 0] == ob.POSE_BOUND  # clipped into the box
    assert all(ob.vector_space().contains(o) for o in obs)
    d = ob.to_dict(obs[0])
    np.testing.assert_array_equal(d["ir"], obs[0, 7:13])


# -- tier a: the task -----------------------------------------------------------------------------
def test_route_progress_and_reward_terms_by_hand():
    p = tk.TaskParams()
    route = np.array([[1.0, 0.0], [1.0, 1.0]])
    # 0.5 m toward the first waypoint (1 m away): progress 0.5 m, not reached
    idx, reached, prog = tk.advance_route([0.0, 0.0], [0.5, 0.0], route, 2, 0, p.waypoint_tolerance)
    assert (int(idx), bool(reached)) == (0, False)
    assert float(prog) == pytest.approx(0.5)
    terms, reward = tk.reward_terms(prog, reached, False, p)
    assert terms["progress"] == pytest.approx(10.0 * 0.5)
    assert terms["time"] == pytest.approx(-0.01)
    assert reward == pytest.approx(5.0 - 0.01)
    # within the tolerance of the waypoint: reached, index advances, bonus paid
    idx, reached, prog = tk.advance_route([0.5, 0.0], [0.95, 0.0], route, 2, 0, 0.1)
    assert (int(idx), bool(reached)) == (1, True)
    terms, reward = tk.reward_terms(prog, reached, True, p)
    assert terms["waypoint"] == 1.0 and terms["collision"] == -10.0
    assert reward == pytest.approx(sum(terms.values()))


def test_termination_rules():
    on = tk.TaskParams(terminate_on_collision=True)
    off = tk.TaskParams(terminate_on_collision=False)
    assert bool(tk.terminated(1, 2, True, on)) and not bool(tk.terminated(1, 2, True, off))
    assert bool(tk.terminated(2, 2, False, off))
    # batched with padded routes
    route = np.array([[[0, 0], [1, 1], [9, 9]], [[2, 2], [np.nan, np.nan], [np.nan, np.nan]]])
    np.testing.assert_array_equal(
        tk.current_waypoint(route, np.array([2, 1]), np.array([2, 1])), [[1, 1], [2, 2]]
    )


def test_body_actions_follow_eq_13():
    robot = default_robot()
    w = robot.wheels
    refs = action_to_wheels(np.array([0.5, 0.0, 0.0]), "body", robot)
    np.testing.assert_allclose(
        refs, wheel_speeds_robot(np.array([0.5 * w.max_speed, 0, 0]), w.angles_array,
                                 w.center_dist))
    # a full spin on all three: wheel speeds would exceed the limit, scaled down together
    refs = action_to_wheels(np.array([1.0, 1.0, 1.0]), "body", robot)
    assert np.max(np.abs(refs)) == pytest.approx(w.max_speed)
    np.testing.assert_allclose(action_to_wheels(np.ones(3), "wheels", robot), w.max_speed)


# -- tier b: conformance --------------------------------------------------------------------------
def test_import_is_light():
    code = ("import sys, omni_env, gymnasium as gym; "
            "assert 'OmniEnv/PaperMaze-v0' in gym.registry; "
            "bad = [m for m in ('torch', 'pygame', 'stable_baselines3', 'omni_env.env') "
            "if m in sys.modules]; print(bad); assert not bad")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_registrations():
    for env_id in list(IDS) + ["OmniEnv/Hardware-v0"]:
        spec = gym.spec(env_id)
        assert spec.max_episode_steps and spec.max_episode_steps > 0
    for env_id in IDS:
        assert gym.spec(env_id).vector_entry_point is not None
    assert gym.spec("OmniEnv/Hardware-v0").entry_point == "omni_env.hardware_env:HardwareEnv"
    env = gym.make("omni_env:OmniEnv/Nav-v0", world=CORRIDOR)
    assert isinstance(env.unwrapped, OmniNavEnv)


@pytest.mark.parametrize("env_id", list(IDS))
@pytest.mark.parametrize("obs_mode", ["vector", "dict"])
def test_gymnasium_check_env(env_id, obs_mode):
    env = gym.make(env_id, obs_mode=obs_mode, **IDS[env_id]).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env, skip_render_check=True)
    assert not [str(w.message) for w in caught]


def test_gymnasium_check_env_with_rendering():
    env = gym.make("OmniEnv/PaperMaze-v0", render_mode="rgb_array").unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env)
    assert not [str(w.message) for w in caught]


@pytest.mark.parametrize("env_id", list(IDS))
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, **IDS[env_id])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True)
    assert not [str(w.message) for w in caught]


def _rollout(env, seed, steps=60):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-0.6, 0.6, 3).astype(np.float32))
        out.append(np.concatenate([obs, [r, term], info["true_pose"], info["ir_measured"]]))
        if term or trunc:
            obs, info = env.reset()
            out.append(obs)
    return out


@pytest.mark.parametrize("env_id", list(IDS))
def test_same_seed_same_episode(env_id):
    a = _rollout(gym.make(env_id, **IDS[env_id]), seed=7)
    b = _rollout(gym.make(env_id, **IDS[env_id]), seed=7)
    c = _rollout(gym.make(env_id, **IDS[env_id]), seed=8)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)  # NaN == NaN here
    assert any(len(x) != len(y) or not np.array_equal(x, y, equal_nan=True)
               for x, y in zip(a, c))  # sensor noise differs with another seed


def test_info_keys_and_fresh_arrays():
    env = OmniNavEnv(world=PAPER)
    _, info0 = env.reset(seed=0)
    keys = {"true_pose", "pose_estimate", "pose_cov", "ir_true", "ir_measured",
            "waypoint_index", "route", "collision", "reward_terms", "is_success", "clearance"}
    assert set(info0) == keys
    assert 0.0 < info0["clearance"] < 1.0  # the paper maze's start: a few cm from the walls
    obs1, r, _, _, info1 = env.step(np.zeros(3, np.float32))
    assert set(info1) == keys
    assert set(info1["reward_terms"]) == set(tk.TERMS)
    assert r == pytest.approx(sum(info1["reward_terms"].values()))
    assert info1["pose_cov"].shape == (3, 3) and info1["route"].shape[1] == 2
    obs2, *_, info2 = env.step(np.zeros(3, np.float32))
    assert obs1 is not obs2 and not np.shares_memory(obs1, obs2)
    for k in ("true_pose", "pose_estimate", "pose_cov", "ir_measured", "route"):
        assert not np.shares_memory(info1[k], info2[k]), k


def test_reset_options_pose_and_route():
    env = OmniNavEnv(world=PAPER)
    pose = np.array([0.5, 0.3, 0.2])
    route = np.array([[0.6, 0.3], [1.0, 0.3]])
    obs, info = env.reset(seed=0, options={"pose": pose, "route": route})
    np.testing.assert_allclose(info["true_pose"], pose)
    np.testing.assert_allclose(info["pose_estimate"], pose)
    np.testing.assert_array_equal(info["route"], route)
    # the next waypoint 0.1 m ahead (heading 0.2 rad): robot frame (0.1 cos 0.2, -0.1 sin 0.2)
    np.testing.assert_allclose(obs[13:16], [0.1 * math.cos(0.2), -0.1 * math.sin(0.2), 0.1],
                               atol=1e-6)
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"goal": (1, 1)})


def test_route_done_terminates():
    env = OmniNavEnv(world=PAPER, sensor_noise=False)
    env.reset(seed=0, options={"route": np.array([[0.32, 0.3]])})
    _, _, term, _, info = env.step(np.array([0.3, 0.3, 0.3], np.float32))  # spin in place
    assert term and info["waypoint_index"] == 1
    assert info["reward_terms"]["waypoint"] == 1.0


def test_collision_terminates_when_asked():
    for flag in (True, False):
        env = OmniNavEnv(world=PAPER, sensor_noise=False, terminate_on_collision=flag,
                         action_mode="body")
        env.reset(seed=0, options={"pose": np.array([0.3, 0.3, math.pi])})
        for _ in range(60):  # full speed forward, west into the outer wall at x = 0
            _, _, term, _, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
            if info["collision"]:
                break
        assert info["collision"] and info["reward_terms"]["collision"] == -10.0
        assert term == flag


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(bad):
    env = OmniNavEnv(world=PAPER)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([0.0, bad, 0.0], np.float32))
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(2, np.float32))


def test_out_of_range_actions_are_clipped():
    a, b = OmniNavEnv(world=PAPER, sensor_noise=False), OmniNavEnv(world=PAPER, sensor_noise=False)
    a.reset(seed=0)
    b.reset(seed=0)
    oa = a.step(np.array([5.0, -3.0, 1.0], np.float32))[0]
    ob_ = b.step(np.array([1.0, -1.0, 1.0], np.float32))[0]
    np.testing.assert_array_equal(oa, ob_)


def test_pickle_and_deepcopy_continue_identically():
    env = gym.make("OmniEnv/PaperMaze-v0")
    env.reset(seed=3)
    for _ in range(20):
        env.step(np.array([0.2, -0.1, 0.05], np.float32))
    clones = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    act = np.array([0.3, 0.1, -0.2], np.float32)
    ref = [env.step(act) for _ in range(10)]
    for c in clones:
        for want in ref:
            got = c.step(act)
            np.testing.assert_array_equal(got[0], want[0])
            assert got[1] == want[1]
            np.testing.assert_array_equal(got[4]["pose_cov"], want[4]["pose_cov"])


def test_render_modes_return_declared_frames():
    env = gym.make("OmniEnv/PaperMaze-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(3, np.float32))
    frame = env.render()
    w, h = env.unwrapped.render_size
    assert frame.shape == (h, w, 3) and frame.dtype == np.uint8
    human = gym.make("OmniEnv/PaperMaze-v0", render_mode="human")
    human.reset(seed=0)
    human.step(np.zeros(3, np.float32))  # human mode renders on every step
    assert human.render() is None
    window = human.unwrapped._renderer.window
    assert window.get_size() == (w, h)
    human.close()
    env.close()


def test_sync_vector_env_agrees_with_make_vec():
    kw = {"world": PAPER, "sensor_noise": False, "slip": False}
    sync = gym.make_vec("OmniEnv/Nav-v0", num_envs=3, vectorization_mode="sync", **kw)
    native = gym.make_vec("OmniEnv/Nav-v0", num_envs=3, **kw)
    o1, i1 = sync.reset(seed=11)
    o2, i2 = native.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(1)
    for _ in range(100):
        a = rng.uniform(-1, 1, (3, 3)).astype(np.float32)
        o1, r1, t1, tr1, i1 = sync.step(a)
        o2, r2, t2, tr2, i2 = native.step(a)
        np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-6)  # float32 observations
        np.testing.assert_allclose(r1, r2, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(t1, t2)
        np.testing.assert_array_equal(tr1, tr2)
        for k in ("true_pose", "pose_estimate", "pose_cov", "ir_measured"):
            np.testing.assert_allclose(i1[k], i2[k], rtol=0, atol=1e-9, err_msg=k)
        np.testing.assert_array_equal(i1["waypoint_index"], i2["waypoint_index"])
        for k in tk.TERMS:
            np.testing.assert_allclose(i1["reward_terms"][k], i2["reward_terms"][k], atol=1e-9)
    assert native.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"]


def test_package_exports_are_lazy_but_work():
    assert omni_env.OmniNavEnv is OmniNavEnv
    from omni_env.vector_env import OmniNavVectorEnv

    assert omni_env.OmniNavVectorEnv is OmniNavVectorEnv


def test_goal_only_world_follows_the_planned_route():
    from omni_env.planner import plan_route
    from omni_env.world_xml import load_world

    env = OmniNavEnv(world=CORRIDOR)
    _, info = env.reset(seed=0)
    world = load_world(CORRIDOR)
    assert len(world.route) == 0 and world.goal is not None
    np.testing.assert_allclose(info["route"], plan_route(world))
    np.testing.assert_allclose(info["route"][-1], world.goal, atol=0.05)


def test_near_wall_term_by_hand():
    p = tk.TaskParams(w_near=-0.05)  # near_distance 0.07 m
    ir = np.array([[0.5, 0.035, np.inf, np.nan, 0.9, 0.2],  # nearest 0.035 m: half way in
                   [0.5, 0.08, np.inf, 0.3, 0.9, 0.2],     # nearest 0.08 m: outside, no term
                   [np.nan] * 6])                          # no ground truth: no term
    np.testing.assert_allclose(tk.near_wall(ir, p.near_distance), [0.5, 0.0, 0.0])
    terms, reward = tk.reward_terms(np.zeros(3), np.zeros(3, bool), np.zeros(3, bool), p, ir)
    np.testing.assert_allclose(terms["near"], [-0.025, 0.0, 0.0])
    np.testing.assert_allclose(reward, terms["time"] + terms["near"])
    assert tk.near_wall(np.array([0.0, 1.0]), 0.07) == 1.0  # touching the sensor face
