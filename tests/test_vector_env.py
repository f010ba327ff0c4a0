"""The native vector env: equivalence with single envs, autoreset, per-env mazes, SB3 adapter.

Both envs run the fused engine (the single env is ``SimCore(1)``, the vector env ``SimCore(N)``),
so with the same seeds and the noise off the vector env's robots must equal N single envs; the
engine's equality with the numba-free model tier (filterpy's EKF included) is tested in
tests/test_core.py.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import WORLDS
from gymnasium.vector import AutoresetMode

import omni_env  # noqa: F401
from omni_env.model.geometry import WallBatch
from omni_env.vector_env import OmniNavVectorEnv, RandomMazeVectorEnv

PAPER = str(WORLDS / "paper_maze.xml")
QUIET = {"sensor_noise": False, "slip": False}


def _compare_with_single_envs(env_id, kwargs, n=3, steps=500, seed=3):
    """Step N vector robots and N single envs (NEXT_STEP autoreset by hand) side by side."""
    venv = gym.make_vec(env_id, num_envs=n, **kwargs)
    envs = [gym.make(env_id, **kwargs) for _ in range(n)]
    ov, _ = venv.reset(seed=seed)
    for i, e in enumerate(envs):
        np.testing.assert_array_equal(e.reset(seed=seed + i)[0], ov[i])
    rng = np.random.default_rng(0)
    auto = [False] * n
    episodes = 0
    for _ in range(steps):
        a = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
        ov, rv, tv, trv, iv = venv.step(a)
        for i, e in enumerate(envs):
            if auto[i]:
                o, info = e.reset()
                r, t, tr = 0.0, False, False
                episodes += 1
            else:
                o, r, t, tr, info = e.step(a[i])
            auto[i] = t or tr
            assert (t, tr) == (bool(tv[i]), bool(trv[i]))
            np.testing.assert_allclose(o, ov[i], rtol=0, atol=1e-6)  # float32 observation
            assert r == pytest.approx(rv[i], abs=1e-9)
            for k in ("true_pose", "pose_estimate", "pose_cov", "ir_true", "ir_measured"):
                np.testing.assert_allclose(info[k], iv[k][i], rtol=0, atol=1e-9, err_msg=k)
            m = len(info["route"])
            np.testing.assert_array_equal(info["route"], iv["route"][i, :m])
            assert np.all(np.isnan(iv["route"][i, m:]))  # padding
            assert info["waypoint_index"] == iv["waypoint_index"][i]
    return episodes


def test_vector_equals_single_envs_paper_maze():
    episodes = _compare_with_single_envs("OmniEnv/PaperMaze-v0", QUIET)
    assert episodes > 0  # random actions crash into walls: autoresets were exercised


def test_vector_equals_single_envs_random_mazes():
    kw = {**QUIET, "rows": (3, 5), "cols": (3, 5)}
    episodes = _compare_with_single_envs("OmniEnv/RandomMaze-v0", kw, n=3)
    assert episodes > 0


def test_make_vec_uses_the_native_env_and_spaces():
    venv = gym.make_vec("OmniEnv/PaperMaze-v0", num_envs=5)
    assert isinstance(venv.unwrapped, OmniNavVectorEnv)
    assert venv.observation_space.shape == (5, 17)
    assert venv.action_space.shape == (5, 3)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)
    assert info["pose_cov"].shape == (5, 3, 3)
    dict_env = gym.make_vec("OmniEnv/PaperMaze-v0", num_envs=2, obs_mode="dict")
    obs, _ = dict_env.reset(seed=0)
    assert dict_env.observation_space.contains(obs)


def _drive_into_wall(mode):
    venv = OmniNavVectorEnv(2, world=PAPER, action_mode="body", autoreset_mode=mode, **QUIET)
    start = np.array([[0.3, 0.3, math.pi], [0.3, 0.3, 0.0]])
    venv.reset(seed=0, options={"pose": start})
    act = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], np.float32)  # env 0 west into x = 0
    for _ in range(80):
        obs, _, term, _, info = venv.step(act)
        if term[0]:
            return venv, obs, term, info, act
    raise AssertionError("env 0 never hit the wall")


def test_next_step_autoreset():
    venv, obs, term, info, act = _drive_into_wall(AutoresetMode.NEXT_STEP)
    assert info["collision"][0] and not term[1]
    assert obs[0, 0] < 0.3  # the terminal observation is returned in that step
    obs, r, term, trunc, info = venv.step(act)  # the next step resets env 0 only
    np.testing.assert_allclose(obs[0, :4], [0.3, 0.3, 1.0, 0.0])  # the world's start pose
    assert r[0] == 0.0 and not term[0] and not trunc[0]
    assert info["waypoint_index"][0] == 0 and venv.steps[0] == 0
    assert venv.steps[1] > 1  # env 1 went on


def test_same_step_autoreset():
    venv, obs, _, info, _ = _drive_into_wall(AutoresetMode.SAME_STEP)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    np.testing.assert_allclose(obs[0, :4], [0.3, 0.3, 1.0, 0.0])  # the new episode's first
    assert info["_final_obs"].tolist() == [True, False]
    assert info["final_obs"][0, 0] < 0.3
    assert info["final_info"]["collision"][0]


def test_truncation_at_the_step_limit():
    venv = OmniNavVectorEnv(3, world=PAPER, max_episode_steps=5, **QUIET)
    venv.reset(seed=0)
    for k in range(5):
        _, _, term, trunc, _ = venv.step(np.zeros((3, 3), np.float32))
    assert trunc.all() and not term.any()
    _, r, _, trunc, _ = venv.step(np.zeros((3, 3), np.float32))
    assert not trunc.any() and np.all(r == 0.0) and np.all(venv.steps == 0)


def test_per_env_mazes_padded_and_redrawn():
    venv = RandomMazeVectorEnv(6, rows=(3, 6), cols=(3, 6), **QUIET)
    _, info = venv.reset(seed=5)
    assert isinstance(venv.walls, WallBatch) and venv.walls.n_envs == 6
    sizes = {len(w.walls) for w in venv.worlds}
    assert len(sizes) > 1  # different mazes, padded to one line count with masks
    assert venv.walls.lines.shape[1] == max(sizes)
    for i, w in enumerate(venv.worlds):
        assert venv.walls.valid[i].sum() == len(w.walls)
        m = len(w.route)
        np.testing.assert_array_equal(info["route"][i, :m], w.route)
    first = list(venv.worlds)
    venv.reset(options={"reset_mask": np.array([True, False, False, False, False, False])})
    assert venv.worlds[0] is not first[0] and venv.worlds[1:] == first[1:]
    # a reset with the same seed draws the same mazes
    venv.reset(seed=5)
    assert [w.name for w in venv.worlds] == [w.name for w in first]
    np.testing.assert_array_equal(venv.walls.lines[:, :4], WallBatch.stack(
        [w.walls for w in first]).lines[:, :4])


def test_non_finite_actions_raise_naming_the_env():
    venv = OmniNavVectorEnv(3, world=PAPER)
    venv.reset(seed=0)
    a = np.zeros((3, 3), np.float32)
    a[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"action.*\[2\]"):
        venv.step(a)


def test_vector_noise_is_seeded():
    def run(seed):
        venv = OmniNavVectorEnv(4, world=PAPER)
        venv.reset(seed=seed)
        for _ in range(20):
            obs, *_ = venv.step(np.full((4, 3), 0.1, np.float32))
        return obs

    np.testing.assert_array_equal(run(1), run(1))
    assert not np.array_equal(run(1), run(2))


def test_sb3_adapter_trains_ppo():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from omni_env.sb3_vec import SB3VecEnv, make_sb3_vec_env

    venv = make_sb3_vec_env("OmniEnv/PaperMaze-v0", num_envs=4, seed=0, max_episode_steps=20)
    assert isinstance(venv, SB3VecEnv)
    obs = venv.reset()
    assert obs.shape == (4, 17)
    dones_seen = False
    for _ in range(25):
        obs, _, dones, infos = venv.step(np.zeros((4, 3), np.float32))
        if dones.any():
            dones_seen = True
            i = int(np.flatnonzero(dones)[0])
            assert infos[i]["terminal_observation"].shape == (17,)
            assert infos[i]["TimeLimit.truncated"]
    assert dones_seen
    model = PPO("MlpPolicy", VecMonitor(venv), n_steps=16, batch_size=32, n_epochs=1, seed=0,
                device="cpu")
    model.learn(total_timesteps=128)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4, 3)
    with pytest.raises(ValueError, match="SAME_STEP"):
        SB3VecEnv(OmniNavVectorEnv(2, world=PAPER))


def test_rgb_render_of_the_vector_env():
    venv = OmniNavVectorEnv(2, world=PAPER, render_mode="rgb_array")
    venv.reset(seed=0)
    venv.step(np.zeros((2, 3), np.float32))
    (frame,) = venv.render()
    assert frame.shape == (600, 600, 3) and frame.dtype == np.uint8


def test_same_step_mode_agrees_with_sync_vector_env():
    kw = {"world": PAPER, **QUIET}
    sync = gym.make_vec("OmniEnv/Nav-v0", num_envs=3, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, **kw)
    native = gym.make_vec("OmniEnv/Nav-v0", num_envs=3, autoreset_mode=AutoresetMode.SAME_STEP,
                          **kw)
    sync.reset(seed=2)
    native.reset(seed=2)
    rng = np.random.default_rng(4)
    finals = 0
    for _ in range(120):
        a = rng.uniform(-1, 1, (3, 3)).astype(np.float32)
        o1, r1, t1, tr1, i1 = sync.step(a)
        o2, r2, t2, tr2, i2 = native.step(a)
        np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-6)
        np.testing.assert_allclose(r1, r2, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(t1 | tr1, t2 | tr2)
        if "final_obs" in i1:
            finals += 1
            m = i1["_final_obs"]
            np.testing.assert_array_equal(m, i2["_final_obs"])
            np.testing.assert_allclose(np.stack(i1["final_obs"][m]), i2["final_obs"][m],
                                       rtol=0, atol=1e-6)
            np.testing.assert_allclose(i1["pose_estimate"], i2["pose_estimate"], atol=1e-9)
            for k in ("progress", "collision"):
                np.testing.assert_allclose(i1["reward_terms"][k], i2["reward_terms"][k])
    assert finals > 0


def test_sb3_adapter_dict_observations():
    from omni_env.sb3_vec import make_sb3_vec_env

    venv = make_sb3_vec_env("OmniEnv/PaperMaze-v0", num_envs=2, seed=1, obs_mode="dict",
                            max_episode_steps=3)
    obs = venv.reset()
    assert set(obs) == {"pose", "pose_std", "ir", "waypoint", "progress"}
    assert obs["ir"].shape == (2, 6)
    for _ in range(3):
        obs, _, dones, infos = venv.step(np.zeros((2, 3), np.float32))
    assert dones.all()
    assert infos[0]["terminal_observation"]["pose"].shape == (4,)
