"""``omni-nav train``: PPO (stable-baselines3) on the native vector env.

    omni-nav train --timesteps 2000000 --n-envs 16 --seed 0 --out out/train

Trains on random mazes (``OmniEnv/RandomMaze-v0``, a new seeded maze each episode, its route
planned by ``omni_env.planner``) through the SB3 adapter ``omni_env.sb3_vec``; every
``eval_freq`` steps it runs the current policy on the first ``eval_worlds`` mazes of the
evaluation suite (held out of training; seeds from ``eval_seed``) and keeps the model with the
best success rate, among those the one with the largest worst body clearance (capped at
``select_clearance``, beyond which the later model wins). At the end it evaluates the best model on the whole suite for
``final_episodes`` seeds (0, 1, ...) and writes to ``out``:

- ``model.zip``: the best model (``LearnedPolicy.load`` it); ``last.zip``: the final one;
- ``model.json``: the command, the options, the training env's reward weights and
  randomization (``env``, read back from the env), the learning curve (periodic evaluations),
  the training log (SB3's rollout statistics per update) and the final results;
- ``learning_curve.png``: evaluation success rate and training episode return over steps;
- ``progress.csv``: SB3's log, one row per PPO update (``rollout/ep_rew_mean``,
  ``rollout/success_rate``, losses, ...), and ``eval/success_rate`` at the evaluations;
- ``tb/``: the same as TensorBoard events (``tensorboard --logdir out/train/tb``; the ``rl``
  extra installs tensorboard).

``--randomize PRESET`` (or a ranges file) trains on randomized robots, each env drawing its own
per episode, and the evaluations use the same randomization; ``--w-clear``, ``--clear-margin``,
``--w-loc``, ``--loc-scale`` and ``--w-near`` set the reward terms of docs/env.md (the clearance
term: the engine's body clearance; the localization term: the EKF's true position error; both
off by default)::

    omni-nav train --randomize realistic --w-clear -0.1 --clear-margin 0.04 --out out/robust
    omni-nav train --randomize realistic --w-clear -0.3 --w-loc -0.05 --out out/accurate

While it runs it shows SB3's progress bar and, with ``--verbose 1`` (the default), SB3's table
of rollout statistics after every update.

Loading a zip unpickles it: load only models you trust.
"""

from __future__ import annotations

import csv
import json
import math
import platform
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from .cli import UserError

__all__ = ["Args", "main", "train"]


@dataclass
class Args:
    """Options of ``omni-nav train``."""

    timesteps: int = 4_000_000
    """total environment steps"""
    n_envs: int = 32
    """robots simulated in parallel (one process, the native vector env)"""
    seed: int = 0
    """seed of the mazes, the noise and the network initialisation"""
    out: Path = Path("out/train")
    """output directory"""
    env_id: str = "OmniEnv/RandomMaze-v0"
    """training env id"""
    maze_rows: tuple[int, int] = (2, 8)
    """random maze size range in cells (inclusive), rows"""
    maze_cols: tuple[int, int] = (2, 8)
    """random maze size range in cells (inclusive), columns"""
    maze_loops: float = 0.1
    """fraction of inner maze walls removed (loops), as in the suites (0 to 0.2)"""
    max_episode_steps: int = 1500
    """step limit of a training episode (25 Hz)"""
    action_mode: str = "body"
    """env action mode: body (robot-frame velocities) or wheels (rim speeds)"""
    net: tuple[int, ...] = (64, 64)
    """hidden layer sizes of the policy and value networks"""
    n_steps: int = 256
    """PPO rollout length per env"""
    batch_size: int = 2048
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    log_std_init: float = -0.5
    """initial log standard deviation of the Gaussian policy (exploration noise)"""
    clip_range: float = 0.2
    eval_freq: int = 250_000
    """evaluate every this many environment steps (0 = never)"""
    eval_suite: str = "test"
    """suite for the periodic evaluation and the final one (see omni-nav evaluate)"""
    eval_worlds: int = 10
    """mazes of the suite in the periodic evaluation"""
    eval_seed: int = 1000
    """seed of the periodic evaluation episodes (the final one uses 0, 1, ...)"""
    eval_max_steps: int = 3000
    """step limit of an evaluation episode (25 Hz)"""
    final_episodes: int = 5
    """seeds per maze in the final evaluation of the best model on the whole suite (0 = skip)"""
    max_minutes: float | None = None
    """wall-clock budget of the training loop [min]: stop early (then evaluate and write)"""
    torch_threads: int = 1
    """torch CPU threads (the machine is shared)"""
    progress_bar: bool = True
    """SB3's progress bar"""
    curriculum: bool = False
    """grow the random mazes with the training success rate (omni_env.curriculum): levels of
    two sizes from the smallest of --maze-rows up to its largest, promoted at 80 % over 200
    episodes (the sizes apply to rows and columns alike)"""
    verbose: int = 1
    """SB3's verbosity: 0 quiet, 1 a table of rollout statistics after every update"""
    tensorboard: bool = True
    """write TensorBoard events to OUT/tb (needs the tensorboard package, in the rl extra)"""
    randomize: str | None = None
    """domain randomization of the training envs and the evaluations: a preset (ideal, paper,
    realistic, harsh) or a ranges file (docs/randomization.md); each env draws its own true
    robot per episode"""
    w_clear: float = 0.0
    """weight of the body-clearance reward term (docs/env.md; e.g. -0.1; 0 = off)"""
    clear_margin: float = 0.04
    """body clearance [m] below which the clearance term grows"""
    w_loc: float = 0.0
    """weight of the localization reward term, the EKF's true position error up to --loc-scale
    (docs/env.md; e.g. -0.05; 0 = off)"""
    loc_scale: float = 0.02
    """EKF position error [m] at which the localization term reaches its cap of 1"""
    w_near: float = 0.0
    """weight of the near-wall (nearest true IR distance) reward term (0 = off)"""
    select_clearance: float = 0.03
    """checkpoint selection [m]: among the periodic evaluations with the best success rate keep
    the one whose worst body clearance is largest, counting clearances above this as equal (then
    the later model wins); 0 = success rate only"""


def task_params(args: Args) -> Any:
    """The training envs' reward (``model.task.TaskParams``) from the options."""
    from omni_env.model.task import TaskParams

    return TaskParams(w_clear=args.w_clear, clear_margin=args.clear_margin, w_near=args.w_near,
                      w_loc=args.w_loc, loc_scale=args.loc_scale)


def _evaluate_policy(model: Any, worlds: list[Path], seed: int, action_mode: str,
                     max_steps: int, randomize: str | None = None) -> dict[str, float]:
    import gymnasium as gym

    from baselines.learned import LearnedPolicy

    from .evaluate import run_episode, summarize, world_label

    agent = LearnedPolicy(model, action_mode=action_mode)  # trained mode: the model's env's
    results = []
    extra = {} if randomize is None else {"randomize": randomize}
    for k, path in enumerate(worlds):
        env = gym.make("OmniEnv/Nav-v0", world=str(path), action_mode=action_mode,
                       max_episode_steps=max_steps, **extra)
        results.append(run_episode(agent, env, seed + k, "ppo", world_label(path)))
        env.close()
    return summarize(results)["ppo"]


def selection_key(summary: dict[str, Any], clearance: float) -> tuple[float, float]:
    """The order of the periodic evaluations for keeping a checkpoint: success rate first, then
    the worst body clearance [m] capped at ``clearance`` (0: success rate only)."""
    worst = summary["min_clearance_m"]
    cap = min(worst, clearance) if math.isfinite(worst) else -math.inf
    return (summary["success_rate"], cap if clearance > 0 else 0.0)


def _make_callback(args: Args, worlds: list[Path], out: Path, curve: list[dict[str, Any]],
                   on_eval: Any = None):
    from stable_baselines3.common.callbacks import BaseCallback

    class SuccessEval(BaseCallback):
        """Every ``eval_freq`` steps: success rate on the evaluation mazes; keep the best."""

        def __init__(self) -> None:
            super().__init__()
            self.best: tuple[float, float] = (-1.0, -math.inf)
            self.selected: dict[str, Any] | None = None
            self.next_eval = args.eval_freq
            self.stopped_early = False

        def _record(self) -> None:
            t0 = time.perf_counter()
            s = _evaluate_policy(self.model, worlds, args.eval_seed, args.action_mode,
                                 args.eval_max_steps, args.randomize)
            buf = self.model.ep_info_buffer
            ep_ret = float(np.mean([e["r"] for e in buf])) if buf else math.nan
            ep_len = float(np.mean([e["l"] for e in buf])) if buf else math.nan
            row = {"timesteps": int(self.num_timesteps), "success_rate": s["success_rate"],
                   "collision_episodes": s["collision_episodes"],
                   "min_clearance_m": s["min_clearance_m"],
                   "train_ep_return": ep_ret, "train_ep_length": ep_len,
                   "wall_time_s": round(time.perf_counter() - self.t_start, 1),
                   "eval_time_s": round(time.perf_counter() - t0, 1)}
            curve.append(row)
            self.logger.record("eval/success_rate", s["success_rate"])
            key = selection_key(s, args.select_clearance)
            if key >= self.best:  # ties: the later (longer trained) model
                self.best = key
                self.selected = row
                self.model.save(out / "model.zip")
            if on_eval is not None:
                on_eval()

        def _on_training_start(self) -> None:
            self.t_start = time.perf_counter()

        def _on_step(self) -> bool:
            if args.eval_freq > 0 and self.num_timesteps >= self.next_eval:
                self.next_eval += args.eval_freq
                self._record()
            budget = args.max_minutes
            if budget is not None and time.perf_counter() - self.t_start > 60.0 * budget:
                self.stopped_early = True
                return False
            return True

        def _on_training_end(self) -> None:
            if not curve or curve[-1]["timesteps"] != self.num_timesteps:
                self._record()

    return SuccessEval()


def make_logger(out: Path, verbose: int, tensorboard: bool) -> Any:
    """SB3's logger writing ``out/progress.csv``, ``out/tb`` (TensorBoard) and, when
    ``verbose``, the table on stdout."""
    from stable_baselines3.common.logger import Logger, make_output_format

    formats = [make_output_format("csv", str(out))]
    if verbose:
        formats.append(make_output_format("stdout", str(out)))
    if tensorboard:
        try:
            formats.append(make_output_format("tensorboard", str(out / "tb")))
        except AssertionError as exc:  # SB3 asserts the package is there
            raise UserError("--tensorboard needs the tensorboard package "
                            "(pip install 'omni-nav[rl]'), or pass --no-tensorboard") from exc
    return Logger(str(out), formats)


# SB3 progress.csv columns kept in model.json's training_log
LOG_COLUMNS = ("time/total_timesteps", "rollout/ep_rew_mean", "rollout/ep_len_mean",
               "rollout/success_rate", "eval/success_rate")


def read_progress(path: Path) -> list[dict[str, float]]:
    """The rows of SB3's ``progress.csv`` (``LOG_COLUMNS`` that have a value) as floats."""
    if not Path(path).is_file():
        return []
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: float(r[k]) for k in LOG_COLUMNS if r.get(k) not in (None, "")} for r in rows]


def plot_curve(curve: list[dict[str, Any]], path: Path, title: str) -> Path:
    """Success rate (left axis) and training episode return (right axis) over steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.array([c["timesteps"] for c in curve], dtype=float)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, [c["success_rate"] for c in curve], "o-", color="C0",
            label="eval success rate (held-out mazes)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate [-]", color="C0")
    ax.set_ylim(-0.02, 1.02)
    ax2 = ax.twinx()
    ax2.plot(steps, [c["train_ep_return"] for c in curve], "s--", color="C1",
             label="training episode return")
    ax2.set_ylabel("mean training episode return [-]", color="C1")
    ax.set_title(title)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def train(args: Args, argv: list[str] | None = None) -> dict[str, Any]:
    """Train, evaluate, write the outputs; returns the JSON written to ``model.json``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from omni_env.sb3_vec import make_sb3_vec_env

    from .evaluate import evaluate, suite_worlds, summarize

    if args.timesteps < 1 or args.n_envs < 1:
        raise ValueError("timesteps and n_envs must be >= 1")
    if args.action_mode not in ("body", "wheels"):
        raise ValueError(f"action_mode must be body or wheels, got {args.action_mode!r}")
    torch.set_num_threads(max(1, args.torch_threads))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    suite = suite_worlds(args.eval_suite)
    eval_worlds = suite[: args.eval_worlds]

    env_kwargs: dict[str, Any] = {"action_mode": args.action_mode,
                                  "max_episode_steps": args.max_episode_steps,
                                  "task": task_params(args), "randomize": args.randomize}
    if args.env_id == "OmniEnv/RandomMaze-v0":
        env_kwargs.update(rows=tuple(args.maze_rows), cols=tuple(args.maze_cols),
                          maze_kwargs={"loops": args.maze_loops})
    sb3_env = make_sb3_vec_env(args.env_id, num_envs=args.n_envs, seed=args.seed, **env_kwargs)
    trained_on = sb3_env.venv.unwrapped  # the native vector env itself: what it runs on
    venv = VecMonitor(sb3_env)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        learning_rate=args.learning_rate,
        gamma=args.gamma,
        gae_lambda=args.gae_lambda,
        ent_coef=args.ent_coef,
        clip_range=args.clip_range,
        policy_kwargs={"net_arch": list(args.net), "log_std_init": args.log_std_init},
        seed=args.seed,
        device="cpu",
        verbose=args.verbose,
    )
    model.set_logger(make_logger(out, args.verbose, args.tensorboard))
    curve: list[dict[str, Any]] = []
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
    command = "omni-nav train " + shlex.join(sys.argv[1:] if argv is None else argv)
    result: dict[str, Any] = {
        "command": command,
        "action_mode": args.action_mode,  # what LearnedPolicy.load reads (the trained mode)
        "config": config,
        "status": "training",
        "machine": {"torch_threads": args.torch_threads, "python": platform.python_version(),
                    "platform": platform.platform()},
        "learning_curve": curve,
        # read back from the training env: the reward it computes and its randomization
        "env": {"task": asdict(trained_on.task),
                "randomize": None if trained_on.randomize is None else args.randomize},
    }
    t0 = time.perf_counter()

    def write_progress() -> None:  # after every evaluation, so an interrupted run leaves a record
        result["train_time_s"] = round(time.perf_counter() - t0, 1)
        result["best_eval_success_rate"] = max(c["success_rate"] for c in curve)
        result["selected"] = callback.selected  # the periodic evaluation model.zip is from
        (out / "model.json").write_text(json.dumps(result, indent=2))
        plot_curve(curve, out / "learning_curve.png",
                   f"PPO on {args.env_id}, {args.n_envs} envs, seed {args.seed}")

    callback = _make_callback(args, eval_worlds, out, curve, write_progress)
    callbacks = [callback]
    if args.curriculum:
        from omni_env.curriculum import MazeCurriculum, curriculum_callback

        lo, hi = args.maze_rows
        curriculum = MazeCurriculum(levels=tuple((k, min(k + 1, hi)) for k in range(lo, hi)) or
                                    ((lo, hi),), promote=0.8, window=200)
        callbacks.append(curriculum_callback(curriculum))
        result["curriculum"] = curriculum.history  # filled as it is promoted
    model.learn(total_timesteps=args.timesteps, callback=callbacks,
                progress_bar=args.progress_bar)
    result["train_time_s"] = round(time.perf_counter() - t0, 1)
    result["timesteps_trained"] = int(model.num_timesteps)
    result["stopped_early"] = bool(callback.stopped_early)
    model.save(out / "last.zip")
    venv.close()
    if not (out / "model.zip").is_file():
        model.save(out / "model.zip")
    result["best_eval_success_rate"] = max((c["success_rate"] for c in curve), default=None)
    result["selected"] = callback.selected
    result["training_log"] = read_progress(out / "progress.csv")
    result["status"] = "evaluating"
    (out / "model.json").write_text(json.dumps(result, indent=2))  # the mode, for the loader
    if args.final_episodes > 0:
        from baselines.learned import LearnedPolicy  # noqa: F401  (fail early if missing)

        res = evaluate(["ppo"], suite, args.final_episodes, seed=0, model=out / "model.zip",
                       max_steps=args.eval_max_steps, record_worlds=0, progress=args.progress_bar,
                       ppo_action_mode=args.action_mode, presets=[args.randomize])
        (s,) = summarize(res).values()  # one agent under one preset
        result["final_eval"] = {
            "suite": args.eval_suite,
            "randomize": args.randomize,
            "worlds": len(suite),
            "episodes_per_world": args.final_episodes,
            "seeds": f"0..{args.final_episodes - 1}",
            **s,
            "per_episode": [{"world": r.world, "seed": r.seed, "success": r.success,
                             "steps": r.steps} for r in res],
        }
    result["status"] = "done"
    (out / "model.json").write_text(json.dumps(result, indent=2))
    if curve:
        plot_curve(curve, out / "learning_curve.png",
                   f"PPO on {args.env_id}, {args.n_envs} envs, seed {args.seed}")
    return result


def check_args(args: Args) -> None:
    """Every input of ``omni-nav train`` checked before any work (UserError)."""
    from .cli import check_choices, check_env_id
    from .evaluate import _check_preset, suite_worlds

    check_env_id(args.env_id)
    check_choices([args.action_mode], ("body", "wheels"), "action mode")
    if args.timesteps < 1 or args.n_envs < 1:
        raise UserError("--timesteps and --n-envs must be >= 1")
    if not args.clear_margin > 0:
        raise UserError(f"--clear-margin must be > 0 [m], got {args.clear_margin}")
    if not args.loc_scale > 0:
        raise UserError(f"--loc-scale must be > 0 [m], got {args.loc_scale}")
    _check_preset(args.randomize)
    suite_worlds(args.eval_suite)


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav train")
    check_args(args)
    result = train(args, argv)
    best = result.get("best_eval_success_rate")
    print(f"trained {result['timesteps_trained']} steps in {result['train_time_s']:.0f} s; "
          f"best periodic eval success {best if best is None else f'{best:.1%}'}")
    if "final_eval" in result:
        f = result["final_eval"]
        print(f"final: {f['success_rate']:.1%} success on {f['worlds']} {args.eval_suite} mazes x "
              f"{f['episodes_per_world']} seeds")
    print(f"wrote {args.out}/model.zip, last.zip, model.json, learning_curve.png")
    return 0
