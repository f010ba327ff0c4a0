"""Both agents satisfy the SB3 predictor protocol; SB3's evaluate_policy runs either; both follow
the env's action convention (omni_env.model.action)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import omni_env  # noqa: F401
from baselines import Agent, LearnedPolicy, WaypointNavigator
from baselines.agent import check_agent_env, env_action_mode
from omni_env.model.action import action_to_wheels
from omni_env.robot import default_robot
from omni_env.sb3_vec import SB3VecEnv
from scripts.evaluate import run_episode

STEPS = 60  # short episodes: the point is the protocol, not the score


def make_env(mode: str = "wheels") -> gym.Env:
    return Monitor(gym.make("OmniEnv/PaperMaze-v0", action_mode=mode, max_episode_steps=STEPS))


@pytest.fixture(scope="module")
def ppo_path(tmp_path_factory):
    """An untrained PPO of a body-mode env, saved the way omni-nav train saves (its mode in the
    JSON beside it; the shipped model is tested apart)."""
    env = make_env("body")
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, seed=0, device="cpu",
                policy_kwargs={"net_arch": [16, 16]})
    path = tmp_path_factory.mktemp("ppo") / "tiny.zip"
    model.save(path)
    path.with_suffix(".json").write_text(json.dumps({"config": {"action_mode": "body"}}))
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
    env = make_env("body")
    agent = LearnedPolicy.load(ppo_path, env=env)
    assert isinstance(agent, Agent)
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


# -- the action convention -------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["wheels", "body"])
def test_agents_take_the_mode_of_any_env_form(mode, ppo_path):
    env = make_env(mode)  # Monitor(TimeLimit(OrderEnforcing(PassiveChecker(OmniNavEnv))))
    venv = gym.make_vec("OmniEnv/PaperMaze-v0", num_envs=2, action_mode=mode,
                        autoreset_mode="SameStep")
    for e in (env, venv, SB3VecEnv(venv), mode):
        assert env_action_mode(e) == mode
        assert WaypointNavigator.for_env(e).action_mode == mode
    assert LearnedPolicy.load(ppo_path, env=venv).action_mode == mode
    assert WaypointNavigator.for_env(env).robot == env.unwrapped.robot
    env.close()
    venv.close()
    with pytest.raises(ValueError, match="declares no action_mode"):
        env_action_mode(gym.make("CartPole-v1"))


def test_a_body_model_drives_a_wheels_env_through_the_kinematics(ppo_path):
    """The converted policy gives the same rim speeds as the model in its own mode, step by
    step on a real rollout of both envs from one seed."""
    native = LearnedPolicy.load(ppo_path, action_mode="body")
    converted = LearnedPolicy.load(ppo_path)  # the default env mode: wheels
    assert (native.trained_mode, converted.trained_mode, converted.action_mode) == (
        "body", "body", "wheels")
    env_b, env_w = make_env("body"), make_env("wheels")
    ob, _ = env_b.reset(seed=3)
    ow, _ = env_w.reset(seed=3)
    robot = default_robot()
    for _ in range(STEPS):
        ab, _ = native.predict(ob)
        aw, _ = converted.predict(ow)
        np.testing.assert_allclose(action_to_wheels(aw, "wheels", robot),
                                   action_to_wheels(ab, "body", robot), atol=1e-7)  # float32
        ob, _, tb, _, ib = env_b.step(ab)
        ow, _, tw, _, iw = env_w.step(aw)
        np.testing.assert_allclose(env_w.unwrapped.last_wheel_refs,
                                   env_b.unwrapped.last_wheel_refs, atol=1e-6)
        np.testing.assert_allclose(iw["true_pose"], ib["true_pose"], atol=1e-5)
        if tb or tw:
            assert tb == tw
            break
    env_b.close()
    env_w.close()


def test_a_wheels_model_refuses_a_body_env(tmp_path):
    """Real SB3 training (64 steps) on a wheels env: the model knows its mode from its env, the
    JSON carries it, and a body env is refused with one clear line."""
    env = make_env("wheels")
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"net_arch": [8]}).learn(64)
    assert LearnedPolicy(model).trained_mode == "wheels"  # from model.get_env()
    msg = "trained with action_mode='wheels' and cannot drive an env with action_mode='body'"
    with pytest.raises(ValueError, match=msg):
        LearnedPolicy(model, action_mode="body")
    path = tmp_path / "wheels.zip"
    model.save(path)
    path.with_suffix(".json").write_text(json.dumps({"action_mode": "wheels"}))
    assert LearnedPolicy.load(path, env=env).action_mode == "wheels"
    with pytest.raises(ValueError, match=msg) as err:
        LearnedPolicy.load(path, env=make_env("body"))
    assert "\n" not in str(err.value)
    env.close()


def test_a_model_without_its_mode_is_refused(ppo_path, tmp_path):
    bare = tmp_path / "bare.zip"
    bare.write_bytes(ppo_path.read_bytes())
    with pytest.raises(ValueError, match="action mode it was trained in is unknown"):
        LearnedPolicy.load(bare)
    assert LearnedPolicy.load(bare, trained_mode="body").trained_mode == "body"
    bare.with_suffix(".json").write_text('{"config": {"action_mode": "body"},\n "x": }')
    with pytest.raises(ValueError, match=r"bare.json:2: not valid JSON"):
        LearnedPolicy.load(bare)
    bare.with_suffix(".json").write_text('{"action_mode": "torque"}')
    with pytest.raises(ValueError, match="bare.json: action_mode must be one of"):
        LearnedPolicy.load(bare)
    bare.with_suffix(".json").write_text('{"action_mode": "wheels"}')
    with pytest.raises(ValueError, match="its JSON says 'wheels'"):
        LearnedPolicy.load(bare, trained_mode="body")
    with pytest.raises(ValueError, match="trained_mode="):
        LearnedPolicy(PPO.load(ppo_path, device="cpu"))  # a loaded model has no env


def test_a_mismatched_agent_is_caught_before_the_episode():
    env = make_env("body")
    nav = WaypointNavigator()  # wheels
    with pytest.raises(ValueError, match="emits 'wheels' actions but the env has action_mode="):
        check_agent_env(nav, env)
    with pytest.raises(ValueError, match="for_env"):
        run_episode(nav, env, seed=0)
    check_agent_env(WaypointNavigator.for_env(env), env)
    env.close()
