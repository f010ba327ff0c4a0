"""omni-nav train, a few thousand steps: trains, saves, reloads through LearnedPolicy, evaluates."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np

import omni_env  # noqa: F401
from baselines.learned import LearnedPolicy
from scripts.evaluate import run_episode, suite_worlds
from scripts.train import Args, train


def test_train_smoke(tmp_path, capsys):
    args = Args(
        timesteps=2048, n_envs=4, n_steps=128, batch_size=256, n_epochs=2, net=(16, 16),
        maze_rows=(2, 3), maze_cols=(2, 3), eval_freq=1024, eval_worlds=1, eval_max_steps=100,
        final_episodes=1, out=tmp_path, progress_bar=False,
    )
    result = train(args, ["--timesteps", "2048"])
    for name in ("model.zip", "last.zip", "model.json", "learning_curve.png", "progress.csv"):
        assert (tmp_path / name).is_file(), name
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))  # TensorBoard
    assert "rollout/" in capsys.readouterr().out  # SB3's table (verbose=1)
    meta = json.loads((tmp_path / "model.json").read_text())
    assert meta == json.loads(json.dumps(result))
    assert meta["command"] == "omni-nav train --timesteps 2048"
    assert meta["config"]["action_mode"] == "body" and meta["config"]["net"] == [16, 16]
    steps = [c["timesteps"] for c in meta["learning_curve"]]
    assert steps[0] >= 1024 and steps == sorted(steps) and steps[-1] >= 2048
    assert 0.0 <= meta["final_eval"]["success_rate"] <= 1.0
    assert meta["selected"] in meta["learning_curve"]  # the evaluation model.zip is from
    log = meta["training_log"]  # SB3's rollout statistics, one row per update
    assert len(log) == 2048 // (4 * 128) and "rollout/ep_rew_mean" in log[-1]
    assert log[-1]["time/total_timesteps"] == 2048
    assert meta["final_eval"]["episodes"] == len(suite_worlds("test"))

    env = gym.make("OmniEnv/Nav-v0", world=str(suite_worlds("test")[0]), action_mode="body",
                   max_episode_steps=50)
    agent = LearnedPolicy.load(tmp_path / "model.zip", env=env)
    assert agent.trained_mode == meta["action_mode"] == "body"
    assert agent.model.policy.mlp_extractor.policy_net[0].out_features == 16
    r = run_episode(agent, env, seed=0)
    env.close()
    assert 1 <= r.steps <= 50 and np.isfinite(r.pos_rmse)


def test_train_cli_passes_randomize_and_the_clearance_term(tmp_path):
    """``--randomize``, ``--w-clear``, ``--clear-margin``, ``--w-loc`` and ``--loc-scale`` reach
    the training envs (read back from the env into model.json) and the evaluations; bad values
    are one-line errors."""
    import pytest

    from scripts.cli import UserError
    from scripts.train import main

    argv = ["--timesteps", "1024", "--n-envs", "4", "--n-steps", "128", "--batch-size", "256",
            "--n-epochs", "1", "--net", "8", "--maze-rows", "2", "3", "--maze-cols", "2", "3",
            "--eval-freq", "0", "--final-episodes", "1", "--eval-worlds", "1",
            "--eval-max-steps", "50", "--no-progress-bar", "--no-tensorboard", "--verbose", "0",
            "--randomize", "realistic", "--w-clear", "-0.2", "--clear-margin", "0.05",
            "--w-loc", "-0.05", "--loc-scale", "0.01", "--out", str(tmp_path)]
    assert main(argv) == 0
    meta = json.loads((tmp_path / "model.json").read_text())
    assert meta["command"] == "omni-nav train " + " ".join(argv)
    assert meta["config"]["randomize"] == "realistic"
    assert meta["env"]["randomize"] == "realistic"
    task = meta["env"]["task"]
    assert task["w_clear"] == -0.2 and task["clear_margin"] == 0.05 and task["w_near"] == 0.0
    assert task["w_loc"] == -0.05 and task["loc_scale"] == 0.01
    assert meta["config"]["w_loc"] == -0.05 and meta["config"]["loc_scale"] == 0.01
    assert meta["learning_curve"][-1]["timesteps"] >= 1024  # the evaluation ran, randomized
    assert meta["final_eval"]["randomize"] == "realistic"
    assert meta["final_eval"]["episodes"] == len(suite_worlds("test"))
    with pytest.raises(UserError, match="--randomize"):
        main(argv[:-2] + ["--randomize", "nonsense", "--out", str(tmp_path)])
    with pytest.raises(UserError, match="--clear-margin"):
        main(argv[:-10] + ["--clear-margin", "0", "--out", str(tmp_path)])
    with pytest.raises(UserError, match="--loc-scale"):
        main(argv[:-4] + ["--loc-scale", "0", "--out", str(tmp_path)])


def test_checkpoint_selection_prefers_success_then_clearance():
    """Success rate first; at equal success the larger worst clearance, capped (above the cap the
    later model wins a tie, as ``>=`` in the callback); a run that never moved (no clearance) is
    last."""
    from scripts.train import selection_key

    def key(success, clearance, cap=0.03):
        return selection_key({"success_rate": success, "min_clearance_m": clearance}, cap)

    assert key(0.9, 0.05) > key(0.8, 0.06)
    assert key(0.9, 0.02) > key(0.9, 0.01) > key(0.9, -0.001)
    assert key(0.9, 0.04) == key(0.9, 0.05) == (0.9, 0.03)  # both "enough": the later one
    assert key(0.9, float("nan")) < key(0.9, -0.01)
    assert key(0.9, 0.001, cap=0.0) == key(0.9, 0.05, cap=0.0)  # success rate only
