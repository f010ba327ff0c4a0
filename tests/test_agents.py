"""Both agents satisfy the SB3 predictor protocol; SB3's evaluate_policy runs either."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import omni_env  # noqa: F401
from baselines import Agent, LearnedPolicy, WaypointNavigator

STEPS = 60  # short episodes: the point is the protocol, not the score


def make_env(mode: str = "wheels") -> gym.Env:
    return Monitor(gym.make("OmniEnv/PaperMaze-v0", action_mode=mode, max_episode_steps=STEPS))


@pytest.fixture(scope="module")
def ppo_path(tmp_path_factory):
    """An untrained PPO saved the way omni-nav train saves (the shipped model is tested apart)."""
    env = make_env("body")
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, seed=0, device="cpu",
                policy_kwargs={"net_arch": [16, 16]})
    path = tmp_path_factory.mktemp("ppo") / "tiny.zip"
    model.save(path)
    env.close()
    return path


def test_navigator_is_an_agent_and_drives_in_evaluate_policy():
    nav = WaypointNavigator()
    assert isinstance(nav, Agent)
    env = make_env("wheels")
    rewards, lengths = evaluate_policy(nav, env, n_eval_episodes=2, return_episode_rewards=True)
    env.close()
    assert lengths == [STEPS, STEPS]
    # 2.4 s of driving toward the first waypoint 1.4 m away: progress reward is positive
    assert all(r > 0.5 for r in rewards)


def test_learned_policy_is_an_agent_and_runs_in_evaluate_policy(ppo_path):
    agent = LearnedPolicy.load(ppo_path)
    assert isinstance(agent, Agent)
    env = make_env("body")
    rewards, lengths = evaluate_policy(agent, env, n_eval_episodes=2, return_episode_rewards=True)
    env.close()
    assert len(rewards) == 2 and all(1 <= n <= STEPS for n in lengths)


@pytest.mark.parametrize("make", ["navigator", "learned"])
def test_single_and_batched_observations(make, ppo_path):
    agent = WaypointNavigator() if make == "navigator" else LearnedPolicy.load(ppo_path)
    env = make_env()
    obs, _ = env.reset(seed=0)
    env.close()
    a, _ = agent.predict(obs, deterministic=True)
    assert a.shape == (3,) and np.all(np.abs(a) <= 1.0)
    agent.reset()
    batch = np.stack([obs, obs, obs])
    b, _ = agent.predict(batch, episode_start=np.ones(3, dtype=bool), deterministic=True)
    assert b.shape == (3, 3)
    np.testing.assert_allclose(b, np.broadcast_to(b[0], (3, 3)), atol=1e-6)
    agent.reset()
    np.testing.assert_allclose(agent.predict(obs, deterministic=True)[0], b[0], atol=1e-6)
    with pytest.raises(ValueError):
        agent.predict(np.zeros((2, 5)))


def test_learned_policy_takes_only_an_explicit_existing_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="explicit path"):
        LearnedPolicy.load(tmp_path / "missing.zip")
    with pytest.raises(FileNotFoundError):
        LearnedPolicy.load(tmp_path)  # a directory is not a model
    with pytest.raises(TypeError):
        LearnedPolicy(object())
    assert "trust" in (LearnedPolicy.load.__doc__ or "")
