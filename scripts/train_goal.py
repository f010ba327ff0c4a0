"""``omni-nav train-goal``: SAC with hindsight experience replay on ``OmniEnv/NavGoal-v0``.

    omni-nav train-goal --timesteps 40000 --out out/train_goal

SB3's ``SAC`` with a ``HerReplayBuffer`` ("future" goals) learns to reach a random goal cell of a
random maze from the EKF belief alone (``omni_env.goal_env``). Every ``eval_freq`` steps the
current policy runs ``eval_episodes`` held-out episodes (seeds from ``eval_seed``, deterministic
actions); the success rate (``info["is_success"]``, judged on the true position) makes the
learning curve, and the best model is kept. Writes to ``out``: ``model.zip`` (best), ``last.zip``,
``model.json`` (command, options, curve, SB3's training log), ``learning_curve.png``,
``progress.csv`` and ``tb/`` (TensorBoard), as ``omni-nav train`` does.

Loading a zip unpickles it: load only models you trust.
"""

from __future__ import annotations

import json
import math
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from .cli import UserError
from .train import make_logger, plot_curve, read_progress

__all__ = ["Args", "evaluate_goal_policy", "main", "train_goal"]


@dataclass
class Args:
    """Options of ``omni-nav train-goal``."""

    timesteps: int = 40_000
    """total environment steps (one gradient step each)"""
    seed: int = 0
    """seed of the mazes, the noise and the network initialisation"""
    out: Path = Path("out/train_goal")
    """output directory (relative to the current folder)"""
    rows: tuple[int, int] = (2, 3)
    """random maze size range in cells (inclusive), rows"""
    cols: tuple[int, int] = (2, 3)
    """random maze size range in cells (inclusive), columns"""
    loops: float = 0.2
    """fraction of inner maze walls removed"""
    max_episode_steps: int = 400
    """step limit of an episode (25 Hz)"""
    n_sampled_goal: int = 4
    """relabelled goals per transition (HER)"""
    learning_starts: int = 1000
    """steps collected before the first update (at least one episode)"""
    batch_size: int = 256
    learning_rate: float = 1e-3
    gamma: float = 0.95
    net: tuple[int, ...] = (256, 256)
    """hidden layer sizes of the actor and the critics"""
    eval_freq: int = 5000
    """evaluate every this many steps (0 = only at the end)"""
    eval_episodes: int = 20
    """held-out episodes per evaluation"""
    eval_seed: int = 100_000
    """seed of the first evaluation episode"""
    torch_threads: int = 1
    """torch CPU threads (the machine is shared)"""
    progress_bar: bool = True
    verbose: int = 1
    """SB3's verbosity: 0 quiet, 1 a table of rollout statistics per episode batch"""
    tensorboard: bool = True
    """write TensorBoard events to OUT/tb"""


def evaluate_goal_policy(model: Any, env_kwargs: dict[str, Any], episodes: int,
                         seed: int) -> dict[str, float]:
    """Success rate and mean final true distance to the goal [m] over ``episodes`` episodes."""
    import gymnasium as gym

    env = gym.make("OmniEnv/NavGoal-v0", **env_kwargs)
    ok, dist, steps = [], [], []
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        done, n = False, 0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(action)
            done, n = term or trunc, n + 1
        ok.append(bool(info["is_success"]))
        dist.append(float(info["goal_distance"]))
        steps.append(n)
    env.close()
    return {"success_rate": float(np.mean(ok)), "final_distance_m": float(np.mean(dist)),
            "mean_steps": float(np.mean(steps))}


def train_goal(args: Args, argv: list[str] | None = None) -> dict[str, Any]:
    """Train, evaluate, write the outputs; returns the JSON written to ``model.json``."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback

    import omni_env  # noqa: F401

    if args.timesteps < 1 or args.learning_starts < 1:
        raise UserError("--timesteps and --learning-starts must be >= 1")
    if args.learning_starts <= args.max_episode_steps:
        raise UserError(f"--learning-starts ({args.learning_starts}) must exceed "
                        f"--max-episode-steps ({args.max_episode_steps}): HER samples only "
                        f"finished episodes")
    torch.set_num_threads(max(1, args.torch_threads))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = {"rows": tuple(args.rows), "cols": tuple(args.cols), "loops": args.loops,
                  "max_episode_steps": args.max_episode_steps}
    env = gym.make("OmniEnv/NavGoal-v0", **env_kwargs)  # a bad size is a ValueError here
    model = SAC(
        "MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": args.n_sampled_goal,
                              "goal_selection_strategy": "future"},
        learning_starts=args.learning_starts, batch_size=args.batch_size,
        learning_rate=args.learning_rate, gamma=args.gamma,
        policy_kwargs={"net_arch": list(args.net)}, seed=args.seed, device="cpu",
        verbose=args.verbose,
    )
    model.set_logger(make_logger(out, args.verbose, args.tensorboard))
    curve: list[dict[str, Any]] = []
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
    result: dict[str, Any] = {
        "command": "omni-nav train-goal " + shlex.join(sys.argv[1:] if argv is None else argv),
        "config": config, "status": "training", "learning_curve": curve,
    }
    t0 = time.perf_counter()

    def record(num_timesteps: int) -> None:
        t_eval = time.perf_counter()
        s = evaluate_goal_policy(model, env_kwargs, args.eval_episodes, args.eval_seed)
        buf = model.ep_info_buffer
        curve.append({"timesteps": int(num_timesteps), **s,
                      "train_ep_return": float(np.mean([e["r"] for e in buf])) if buf
                      else math.nan,
                      "wall_time_s": round(time.perf_counter() - t0, 1),
                      "eval_time_s": round(time.perf_counter() - t_eval, 1)})
        model.logger.record("eval/success_rate", s["success_rate"])
        if s["success_rate"] >= max(c["success_rate"] for c in curve):
            model.save(out / "model.zip")
        result["best_eval_success_rate"] = max(c["success_rate"] for c in curve)
        (out / "model.json").write_text(json.dumps(result, indent=2))
        plot_curve(curve, out / "learning_curve.png",
                   f"SAC + HER on OmniEnv/NavGoal-v0, {args.rows} x {args.cols} cells, "
                   f"seed {args.seed}")

    class Periodic(BaseCallback):
        def _on_step(self) -> bool:
            if args.eval_freq > 0 and self.num_timesteps % args.eval_freq == 0:
                record(self.num_timesteps)
            return True

    model.learn(total_timesteps=args.timesteps, callback=Periodic(),
                progress_bar=args.progress_bar)
    if not curve or curve[-1]["timesteps"] != model.num_timesteps:
        record(model.num_timesteps)
    model.save(out / "last.zip")
    env.close()
    result.update(status="done", train_time_s=round(time.perf_counter() - t0, 1),
                  timesteps_trained=int(model.num_timesteps),
                  training_log=read_progress(out / "progress.csv"))
    (out / "model.json").write_text(json.dumps(result, indent=2))
    return result


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav train-goal")
    result = train_goal(args, argv)
    last = result["learning_curve"][-1]
    print(f"trained {result['timesteps_trained']} steps in {result['train_time_s']:.0f} s; "
          f"best eval success {result['best_eval_success_rate']:.0%}, last {last['success_rate']:.0%}"
          f" (final distance {last['final_distance_m']:.2f} m)")
    print(f"wrote {args.out}/model.zip, last.zip, model.json, learning_curve.png, progress.csv")
    return 0
