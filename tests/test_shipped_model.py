"""The shipped PPO model (baselines/models/ppo_omni.zip) still does what its JSON claims, and both
shipped agents, built the documented way, solve unseen mazes on one default env."""

from __future__ import annotations

import json

import gymnasium as gym
from conftest import ROOT

import omni_env  # noqa: F401
from baselines import LearnedPolicy, WaypointNavigator
from scripts.evaluate import run_episode, suite_worlds, world_label

MODEL = ROOT / "baselines" / "models" / "ppo_omni.zip"
META = MODEL.with_suffix(".json")
N_WORLDS = 4  # the first test mazes, seed 0 (part of the claimed sweep: seeds 0..4)
MARGIN = 0.25  # one episode of the four


def test_shipped_model_is_small_and_documented():
    assert MODEL.is_file() and META.is_file()
    assert MODEL.stat().st_size < 2 * 1024 * 1024
    meta = json.loads(META.read_text())
    assert meta["command"].startswith("omni-nav train")
    assert meta["final_eval"]["suite"] == "test"
    assert 0.0 <= meta["final_eval"]["success_rate"] <= 1.0
    assert meta["action_mode"] == meta["config"]["action_mode"] == "body"  # as it was trained


def test_shipped_model_success_rate_holds():
    meta = json.loads(META.read_text())
    claimed = meta["final_eval"]["success_rate"]
    mode = meta["action_mode"]
    results = []
    for path in suite_worlds("test")[:N_WORLDS]:
        env = gym.make("OmniEnv/Nav-v0", world=str(path), action_mode=mode)
        agent = LearnedPolicy.load(MODEL, env=env)
        results.append(run_episode(agent, env, seed=0, world_name=world_label(path)))
        env.close()
    rate = sum(r.success for r in results) / len(results)
    detail = {(e["world"], e["seed"]): e["success"] for e in meta["reproduced"]["per_episode"]}
    recorded = [detail[(r.world, 0)] for r in results]
    assert rate >= claimed - MARGIN, (
        f"shipped model: {rate:.0%} on {N_WORLDS} test mazes, claimed {claimed:.0%} "
        f"(recorded on these episodes: {recorded})"
    )



UNSEEN = range(50_000, 50_006)  # RandomMaze seeds: mazes no training run drew


def test_both_agents_solve_unseen_mazes_on_one_default_env():
    """The issue's user: one ``gym.make`` with defaults (action_mode "wheels"), each agent built
    as docs/agents.md shows; the body-trained PPO is converted through the kinematics."""
    env = gym.make("OmniEnv/RandomMaze-v0")
    agents = {"waypoint": WaypointNavigator.for_env(env),
              "ppo": LearnedPolicy.load(MODEL, env=env)}
    assert agents["ppo"].trained_mode == "body" and agents["ppo"].action_mode == "wheels"
    for name, agent in agents.items():
        results = [run_episode(agent, env, seed) for seed in UNSEEN]
        solved = sum(r.success for r in results)
        assert solved >= len(UNSEEN) - 1, f"{name}: {solved}/{len(UNSEEN)} unseen mazes"
        assert all(r.collisions == 0 for r in results), name
    env.close()
