"""``omni-nav sweep``: evaluate agents x worlds x seeds, and train seeds, as Ray tasks.

    omni-nav sweep --agents waypoint,ppo --suite test --episodes 20 --out out/sweep
    omni-nav sweep --train-seeds 0,1,2 --train-timesteps 1000000 --agents waypoint --out out/s
    omni-nav sweep --address ray://head:10001 ...          # a Ray cluster instead of a local one

It takes ``omni-nav evaluate``'s options and writes the same outputs (``episodes.csv``,
``summary.json``, ``summary.md``, ``trajectories.png``, ``errors.png``), so a sweep is an
evaluation spread over processes or machines. One task is one agent on one world for a chunk of
``--chunk`` seeds (default all ``--episodes`` of it); the tasks run on a local Ray (``--workers``
processes, default one per CPU) or, with ``--address``, on a cluster whose nodes have omni-nav
installed.

``--train-seeds`` first trains one PPO policy per seed (``omni-nav train`` with
``--train-timesteps``, as Ray tasks too, ``OUT/train/seed_<s>``); each one then joins the sweep
as the agent ``ppo-seed<s>``.

Resumable: every finished task appends its episodes to ``OUT/cells.jsonl`` (and the traces it
recorded to ``OUT/traces/``); a rerun with the same ``--out`` skips the (agent, world, seed)
cells already there and trained seeds whose ``model.json`` says done. Without ray installed
(``pip install 'omni-nav[ray]'``) the same tasks run one after the other in this process.

``--randomize ideal,realistic,harsh`` adds a fourth axis: every cell runs under each preset
(or ranges file), as in ``omni-nav evaluate``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from .cli import UserError
from .evaluate import Args as EvaluateArgs
from .evaluate import (
    EpisodeResult,
    check_args,
    format_table,
    presets_of,
    world_label,
    write_outputs,
)

__all__ = ["Args", "Task", "main", "plan_tasks", "run_task", "sweep"]


@dataclass
class Args(EvaluateArgs):
    """Options of ``omni-nav sweep``: those of ``omni-nav evaluate`` and these."""

    out: Path = Path("out/sweep")
    """output directory (relative to the current folder); a rerun resumes it"""
    address: str | None = None
    """Ray cluster address (ray://host:10001 or host:6379); none: a local Ray"""
    workers: int | None = None
    """processes of the local Ray (none: one per CPU); ignored with --address"""
    chunk: int | None = None
    """seeds per task (none: all --episodes of an agent on a world in one task)"""
    train_seeds: str = ""
    """comma list of seeds to train a PPO policy for first (e.g. 0,1,2); each is then
    evaluated as the agent ppo-seed<s>"""
    train_timesteps: int = 1_000_000
    """environment steps of each training run"""
    no_ray: bool = False
    """run the tasks in this process even when ray is installed"""


@dataclass(frozen=True)
class Task:
    """One agent on one world for some seeds (the unit of work of a sweep)."""

    label: str  # the agent's name in the results (ppo-seed0 for a trained seed)
    agent: str  # the name make_agent knows
    model: str  # model zip for ppo agents
    world: str  # world file
    seeds: tuple[int, ...]
    record_seeds: tuple[int, ...]
    max_steps: int
    randomize: str | None = None  # the preset (or ranges file) of every episode of the task

Cell = tuple[str, str, int, str]  # (label, world, seed, preset): one episode of a sweep


def cell(r: EpisodeResult) -> Cell:
    """The cell an episode fills."""
    return (r.agent, r.world, r.seed, r.preset)


def plan_tasks(agents: dict[str, tuple[str, Path]], worlds: list[Path], seeds: list[int],
               chunk: int, max_steps: int, record_worlds: int,
               done: set[Cell], presets: list[str | None] | None = None) -> list[Task]:
    """The tasks still to run: every (label, world, seed, preset) cell not in ``done``, in
    chunks of ``chunk`` seeds; traces recorded for the first seed of the first
    ``record_worlds`` worlds under the first preset."""
    tasks = []
    presets = presets or [None]
    for pi, preset in enumerate(presets):
        for label, (agent, model) in agents.items():
            for wi, path in enumerate(worlds):
                todo = [s for s in seeds
                        if (label, world_label(path), s, preset or "") not in done]
                record = (seeds[0],) if wi < record_worlds and pi == 0 else ()
                for k in range(0, len(todo), chunk):
                    part = tuple(todo[k:k + chunk])
                    tasks.append(Task(label, agent, str(model), str(path), part,
                                      tuple(s for s in record if s in part), max_steps,
                                      preset))
    return tasks


def run_task(task: Task) -> list[EpisodeResult]:
    """Run one task (in a Ray worker or in this process)."""
    from .evaluate import make_agent, run_world

    agent, mode = make_agent(task.agent, Path(task.model))
    results = run_world(agent, mode, Path(task.world), task.seeds, task.max_steps, task.agent,
                        record_seeds=task.record_seeds, randomize=task.randomize)
    for r in results:
        r.agent = task.label
    return results


def train_seed(seed: int, timesteps: int, out: Path) -> str:
    """Train one PPO seed with ``omni-nav train``'s defaults into ``out``; returns the model."""
    from .train import Args as TrainArgs
    from .train import train

    train(TrainArgs(timesteps=timesteps, seed=seed, out=out, progress_bar=False, verbose=0,
                    final_episodes=0), [f"--seed={seed}", f"--timesteps={timesteps}"])
    return str(out / "model.zip")


# --- the results store of a sweep: OUT/cells.jsonl + OUT/traces/*.npz -------------------------

_ROW_FIELDS = [f.name for f in fields(EpisodeResult) if f.name != "trace"]


def _trace_path(out: Path, r: EpisodeResult) -> Path:
    preset = f"__{Path(r.preset).name}" if r.preset else ""
    return out / "traces" / f"{r.agent}__{r.world.replace('/', '_')}__{r.seed}{preset}.npz"


def save_results(out: Path, results: list[EpisodeResult]) -> None:
    """Append finished episodes to the store (and their traces)."""
    with open(out / "cells.jsonl", "a") as f:
        for r in results:
            f.write(json.dumps(r.row()) + "\n")
            if r.trace is not None:
                path = _trace_path(out, r)
                path.parent.mkdir(exist_ok=True)
                # the arrays; the World is rebuilt from the results when plotted
                np.savez_compressed(path, **{k: v for k, v in r.trace.items() if k != "world"})


def load_results(out: Path) -> list[EpisodeResult]:
    """The episodes of the store, each once (the last row of a cell wins), with traces."""
    path = out / "cells.jsonl"
    if not path.is_file():
        return []
    cells: dict[Cell, EpisodeResult] = {}
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # a line cut by an interrupted run: that cell reruns
            continue
        r = EpisodeResult(**{k: row[k] for k in _ROW_FIELDS if k in row})
        trace = _trace_path(out, r)
        if trace.is_file():
            with np.load(trace) as z:
                r.trace = {k: z[k] for k in z.files}
        cells[cell(r)] = r
    return list(cells.values())


def check_settings(out: Path, settings: dict[str, Any]) -> None:
    """Record the options that change an episode in ``OUT/sweep.json``; a resumed sweep must
    use the same ones (else its cells would mix two experiments): UserError otherwise."""
    path = out / "sweep.json"
    if path.is_file():
        old = json.loads(path.read_text())
        changed = {k: (old.get(k), v) for k, v in settings.items() if old.get(k) != v}
        if changed:
            what = ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in changed.items())
            raise UserError(f"{out} holds a sweep with other settings ({what}): "
                            f"use another --out, or remove it to start over")
    else:
        path.write_text(json.dumps(settings, indent=2))


# --- running the tasks --------------------------------------------------------------------------


class InProcess:
    """The executor without ray: tasks one after the other, here."""

    name = "in-process"

    def close(self) -> None:
        pass

    def map(self, fn: Any, items: list[Any]):
        for item in items:
            yield item, fn(item)


class RayPool:
    """Tasks as Ray remote functions on a local Ray or a cluster; results as they finish."""

    def __init__(self, address: str | None, workers: int | None) -> None:
        import ray

        self.ray = ray
        self.owned = not ray.is_initialized()  # shut down at close() only what we started
        if self.owned:
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "configure_logging": False}
            if address is None:
                kw["num_cpus"] = workers
            ray.init(address=address, **kw)
        self.name = f"ray ({address or 'local'}, {int(ray.cluster_resources().get('CPU', 0))} CPUs)"

    def close(self) -> None:
        if self.owned:
            self.ray.shutdown()

    def map(self, fn: Any, items: list[Any]):
        remote = self.ray.remote(num_cpus=1)(fn)
        pending = {remote.remote(item): item for item in items}
        while pending:
            ready, _ = self.ray.wait(list(pending), num_returns=1)
            for ref in ready:
                yield pending.pop(ref), self.ray.get(ref)


def make_executor(args: Args) -> InProcess | RayPool:
    if args.no_ray:
        return InProcess()
    try:
        import ray  # noqa: F401
    except ImportError:
        if args.address is not None:
            raise UserError("--address needs ray: pip install 'omni-nav[ray]'") from None
        print("omni-nav sweep: ray is not installed (pip install 'omni-nav[ray]'): "
              "running the tasks in this process")
        return InProcess()
    return RayPool(args.address, args.workers)


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--train-seeds must be a comma list of integers, got {text!r}") from None
    if len(set(seeds)) != len(seeds):
        raise UserError(f"--train-seeds has a seed twice: {text!r}")
    return seeds


def sweep(args: Args) -> tuple[list[EpisodeResult], list[Path], dict[str, Any]]:
    """Run (or resume) the sweep; returns every episode of it, its worlds and the run's facts."""
    names, worlds = check_args(args)  # every input checked before any work
    train_seeds = _seeds(args.train_seeds)
    chunk = args.chunk or args.episodes
    if chunk < 1 or args.train_timesteps < 1:
        raise UserError("--chunk and --train-timesteps must be >= 1")
    out = Path(args.out).resolve()  # workers need not share this process's folder
    out.mkdir(parents=True, exist_ok=True)
    check_settings(out, {"max_steps": args.max_steps, "model": str(Path(args.model).resolve()),
                         "train_timesteps": args.train_timesteps})
    executor = make_executor(args)
    try:
        return _run(args, executor, names, worlds, train_seeds, chunk, out)
    finally:
        executor.close()


def _run(args: Args, executor: InProcess | RayPool, names: list[str], worlds: list[Path],
         train_seeds: list[int], chunk: int,
         out: Path) -> tuple[list[EpisodeResult], list[Path], dict[str, Any]]:
    from tqdm import tqdm

    print(f"omni-nav sweep: running on {executor.name}")
    t0 = time.perf_counter()

    agents: dict[str, tuple[str, Path]] = {n: (n, Path(args.model)) for n in names}
    to_train = []
    for s in train_seeds:
        run_dir = out / "train" / f"seed_{s}"
        meta = run_dir / "model.json"
        if not (meta.is_file() and json.loads(meta.read_text()).get("status") == "done"):
            to_train.append((s, run_dir))
        agents[f"ppo-seed{s}"] = ("ppo", run_dir / "model.zip")
    if to_train:
        bar = tqdm(total=len(to_train), desc="train", unit="seed")
        for _ in executor.map(_train_item, [(s, args.train_timesteps, d) for s, d in to_train]):
            bar.update(1)
        bar.close()

    done_results = load_results(out)
    done = {cell(r) for r in done_results}
    seeds = list(range(args.seed, args.seed + args.episodes))
    presets = presets_of(args)
    tasks = plan_tasks(agents, worlds, seeds, chunk, args.max_steps,
                       args.plot_worlds if args.plots else 0, done, presets)
    n_cells = len(presets) * len(agents) * len(worlds) * len(seeds)
    bar = tqdm(total=n_cells, initial=n_cells - sum(len(t.seeds) for t in tasks),
               desc="sweep", unit="ep")
    new: list[EpisodeResult] = []
    for _, results in executor.map(run_task, tasks):
        save_results(out, results)
        new += results
        bar.update(len(results))
        bar.set_postfix(ok=f"{np.mean([r.success for r in new]):.2f}")
    bar.close()
    wall = time.perf_counter() - t0
    order = {key: k for k, key in enumerate(
        (label, world_label(w), s, p or "") for p in presets for label in agents
        for w in worlds for s in seeds)}
    results = [r for r in load_results(out) if cell(r) in order]
    results.sort(key=lambda r: order[cell(r)])
    facts = {"executor": executor.name, "tasks_run": len(tasks), "episodes_run": len(new),
             "episodes_resumed": len(results) - len(new), "wall_time_s": round(wall, 1),
             "agents": {k: {"agent": a, "model": str(m)} for k, (a, m) in agents.items()}}
    return results, worlds, facts


def _train_item(item: tuple[int, int, Path]) -> str:
    return train_seed(*item)


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav sweep")
    results, worlds, facts = sweep(args)
    meta = {"suite": args.suite, "worlds": [world_label(w) for w in worlds],
            "episodes_per_world": args.episodes, "seed": args.seed, **facts}
    summary = write_outputs(results, worlds, Path(args.out), meta, args.plots, args.plot_worlds)
    print(format_table(summary))
    rate = facts["episodes_run"] / facts["wall_time_s"] if facts["wall_time_s"] > 0 else math.nan
    print(f"\n{facts['episodes_run']} episodes run in {facts['tasks_run']} tasks "
          f"({facts['episodes_resumed']} resumed) in {facts['wall_time_s']:.1f} s "
          f"({rate:.1f} episodes/s) on {facts['executor']}")
    print(f"wrote {args.out}/episodes.csv, summary.json, summary.md"
          + (", trajectories.png, errors.png" if args.plots else ""))
    return 0
