"""OmniEnv/NavGoal-v0 (the GoalEnv form, HER), is_success on the envs, random cells, curriculum."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import omni_env  # noqa: F401
from omni_env.curriculum import MazeCurriculum, MazeCurriculumWrapper, maze_env
from omni_env.maze import generate_maze, size_range


def test_nav_goal_passes_the_checker_and_has_the_goal_env_form() -> None:
    env = gym.make("OmniEnv/NavGoal-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert obs["observation"].shape == (13,) and obs["desired_goal"].shape == (2,)
    base = env.unwrapped
    np.testing.assert_array_equal(obs["desired_goal"], base.world.goal.astype(np.float32))
    # the achieved goal is the EKF position, the first two entries of the belief
    np.testing.assert_array_equal(obs["achieved_goal"], obs["observation"][:2])
    assert not np.allclose(obs["achieved_goal"], obs["desired_goal"], atol=0.2)
    for _ in range(10):
        obs, reward, term, _, info = env.step(env.action_space.sample())
        assert reward == base.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        assert term == base.compute_terminated(obs["achieved_goal"], obs["desired_goal"], info)
        assert term == info["is_success"]
    assert info["is_success"] == (info["goal_distance"] <= base.distance_threshold)


def test_compute_functions_are_vectorized() -> None:
    env = gym.make("OmniEnv/NavGoal-v0").unwrapped
    a = np.array([[0.0, 0.0], [1.0, 1.0], [0.05, 0.0]])
    g = np.array([[0.0, 0.3], [1.0, 1.0], [0.0, 0.0]])
    np.testing.assert_array_equal(env.compute_reward(a, g, None), [-1.0, 0.0, 0.0])
    # judged on the true position of the infos when they carry one (HER passes them)
    infos = np.array([{"true_pose": np.array([0.0, 0.25, 0.0])},
                      {"true_pose": np.array([2.0, 2.0, 0.0])},
                      {"true_pose": np.array([np.nan, np.nan, np.nan])}])
    np.testing.assert_array_equal(env.compute_reward(a, g, infos), [0.0, -1.0, 0.0])
    assert env.compute_terminated(a[0], g[0], infos[0]) is True
    np.testing.assert_array_equal(env.compute_terminated(a, g, None), [False, True, True])
    np.testing.assert_array_equal(env.compute_truncated(a, g, None), [False] * 3)
    dense = gym.make("OmniEnv/NavGoal-v0", reward_type="dense").unwrapped
    np.testing.assert_allclose(dense.compute_reward(a, g, None), [-0.3, 0.0, -0.05])
    with pytest.raises(ValueError, match="reward_type"):
        gym.make("OmniEnv/NavGoal-v0", reward_type="shaped")


def test_reset_draws_new_mazes_starts_and_goals_and_takes_options() -> None:
    env = gym.make("OmniEnv/NavGoal-v0")
    pairs = set()
    for seed in range(8):
        obs, _ = env.reset(seed=seed)
        pairs.add((tuple(np.round(obs["achieved_goal"], 2)), tuple(obs["desired_goal"])))
    assert len(pairs) >= 6
    again, _ = env.reset(seed=5)
    first, _ = gym.make("OmniEnv/NavGoal-v0").reset(seed=5)
    for k in first:
        np.testing.assert_array_equal(first[k], again[k])
    obs, _ = env.reset(seed=1, options={"goal": (0.2, 0.2)})
    np.testing.assert_array_equal(obs["desired_goal"], np.float32([0.2, 0.2]))


def test_sac_with_her_trains_on_nav_goal() -> None:
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import SAC, HerReplayBuffer

    torch.set_num_threads(1)
    env = gym.make("OmniEnv/NavGoal-v0", max_episode_steps=50)
    model = SAC("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
                learning_starts=120, batch_size=32, seed=0, device="cpu")
    model.learn(300)
    buf = model.replay_buffer
    assert buf.size() == 300
    batch = buf.sample(256)  # 80 % relabelled ("future") goals, rewards recomputed by the env
    rewards = batch.rewards.numpy().ravel()
    achieved = batch.next_observations["achieved_goal"].numpy()
    desired = batch.observations["desired_goal"].numpy()
    expected = env.unwrapped.compute_reward(achieved, desired, None)  # on the EKF position
    assert np.mean(rewards == expected) > 0.9  # the truth (HER's rewards) is within mm of it
    assert (expected == 0).any() and (expected == -1).any()  # some relabelled goals were reached
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)


def test_is_success_on_single_and_vector_envs() -> None:
    from baselines import WaypointNavigator

    env = gym.make("OmniEnv/Nav-v0", world="corridor.xml")
    agent = WaypointNavigator()
    obs, info = env.reset(seed=0)
    assert info["is_success"] is False
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(agent.predict(obs)[0])
        done = term or trunc
    assert info["is_success"] is True and term
    venv = gym.make_vec("OmniEnv/RandomMaze-v0", num_envs=3)
    _, info = venv.reset(seed=0)
    assert info["is_success"].shape == (3,) and not info["is_success"].any()
    assert info["_is_success"].all()


def test_random_maze_sizes_accept_an_int_and_random_cells() -> None:
    env = gym.make("OmniEnv/RandomMaze-v0", rows=4, cols=5)  # was a TypeError
    env.reset(seed=0)
    assert env.unwrapped.world.name == "maze_4x5"
    assert size_range(4) == (4, 4) and size_range([2, 3]) == (2, 3)
    for bad in ((3, 2), 0, "x", (1, 2, 3)):
        with pytest.raises(ValueError):
            size_range(bad)
    rng = np.random.default_rng(0)
    starts = {tuple(generate_maze(rng, 3, 3, random_cells=True).start[:2]) for _ in range(20)}
    assert len(starts) >= 5  # not always the bottom-left cell
    env = gym.make("OmniEnv/RandomMaze-v0", maze_kwargs={"random_cells": True})
    starts = set()
    for seed in range(6):
        _, info = env.reset(seed=seed)
        starts.add(tuple(np.round(info["true_pose"][:2], 3)))
    assert len(starts) >= 3


def test_curriculum_grows_the_maze_with_success() -> None:
    cur = MazeCurriculum(levels=((2, 2), (3, 3), 5), promote=0.75, demote=0.25, window=4)
    assert not cur.record([True, True, False])
    assert cur.record(True) and cur.size == (3, 3)  # 3 of 4: promoted
    assert cur.record([False] * 4) and cur.size == (2, 2)  # 0 of 4: demoted
    assert cur.record([True] * 8) and cur.size == (5, 5)
    assert not cur.record([True] * 4)  # the top level stays
    assert [h["level"] for h in cur.history] == [1, 0, 1, 2]
    with pytest.raises(ValueError):
        MazeCurriculum(levels=())

    env = MazeCurriculumWrapper(gym.make("OmniEnv/RandomMaze-v0", max_episode_steps=3),
                                MazeCurriculum(levels=((2, 2), (4, 4)), promote=0.0, window=1))
    env.reset(seed=0)
    assert env.unwrapped.world.name == "maze_2x2"
    done = False
    while not done:  # a failed episode still promotes with promote=0
        *_, term, trunc, _ = env.step(np.zeros(3))
        done = term or trunc
    env.reset(seed=1)
    assert env.unwrapped.world.name == "maze_4x4"
    goal = gym.make("OmniEnv/NavGoal-v0")
    MazeCurriculum(levels=(6,)).apply(goal)
    goal.reset(seed=0)
    assert goal.unwrapped.world.name == "maze_6x6"
    with pytest.raises(TypeError, match="no random-maze env"):
        maze_env(gym.make("OmniEnv/PaperMaze-v0"))


def test_curriculum_callback_drives_sb3_training() -> None:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from omni_env.curriculum import curriculum_callback
    from omni_env.sb3_vec import make_sb3_vec_env

    venv = VecMonitor(make_sb3_vec_env("OmniEnv/RandomMaze-v0", num_envs=4, seed=0,
                                       max_episode_steps=20))
    cur = MazeCurriculum(levels=((2, 2), (3, 3)), promote=0.0, window=4)
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256, callback=curriculum_callback(cur))
    assert cur.level == 1 and maze_env(venv).maze_spec.rows == (3, 3)
