"""``omni-nav evaluate``: compare agents on a suite of worlds, one harness for every agent.

    omni-nav evaluate --agents waypoint,ppo --suite test --episodes 5 --out out/evaluate

For every agent, world and seed it runs one episode of ``OmniEnv/Nav-v0`` and measures, from the
env's ``info`` (ground truth; the agents never see it): success (route done without a collision),
collisions, time to goal [s], true path length over the planned route length, minimum true IR
distance [m] and minimum body clearance to the walls [m], EKF position RMSE [m] and heading RMSE
[rad] against the true pose. Writes ``episodes.csv``, ``summary.json``, ``summary.md`` (the table),
``trajectories.png`` (true paths over the mazes, ``draw_world``) and ``errors.png`` (EKF error
over time).

Suites: ``test``, ``train`` (``worlds/suites/<name>/*.xml``), ``worlds`` (``worlds/*.xml`` and
the micromouse mazes ``worlds/mazes/*.txt``),
``paper`` (``worlds/paper_maze.xml``), ``all`` (all of them), or a comma list; a path to a world
file or a directory of them also works, and so does a shipped world's name (``corridor.xml``).
The suites are package data (``omni_env.resources``): they work from any folder.
"""

from __future__ import annotations

import csv
import json
import math
import re
import time
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from omni_env.model.kinematics import wrap_angle
from omni_env.resources import SUITES_DIR, WORLDS_DIR

from .cli import UserError, check_choices, check_file

# the shipped PPO model (package data of ``baselines``)
DEFAULT_MODEL = Path(str(resources.files("baselines") / "models" / "ppo_omni.zip"))
AGENTS = ("waypoint", "waypoint-body", "ppo")  # the names ``make_agent`` knows
RANDOM = Path("random")  # the suite of unseen random mazes (``evaluate``)

__all__ = [
    "Args",
    "EpisodeResult",
    "PlantGap",
    "evaluate",
    "format_table",
    "main",
    "make_agent",
    "plot_errors",
    "plot_trajectories",
    "run_episode",
    "run_world",
    "suite_worlds",
    "summarize",
    "with_slip",
    "world_label",
]


@dataclass
class Args:
    """Options of ``omni-nav evaluate``."""

    agents: str = "waypoint,ppo"
    """comma list of agents: waypoint, waypoint-body (the navigator in body action mode), ppo"""
    suite: str = "test"
    """test | train | worlds | paper | all, a comma list of them, or a world file / directory;
    or random: unseen random mazes, one per episode (OmniEnv/RandomMaze-v0)"""
    episodes: int = 5
    """episodes (seeds) per world (for random: the number of mazes)"""
    seed: int = 0
    """first seed; episode k of a world uses seed + k"""
    max_worlds: int | None = None
    """use only the first N worlds of the suite (None = all)"""
    model: Path = DEFAULT_MODEL
    """the PPO model zip for the ppo agent (loading unpickles it: use only trusted files)"""
    max_steps: int = 3000
    """step limit per episode (25 Hz: 3000 steps = 120 s)"""
    action_mode: str = "wheels"
    """the envs' action mode; every agent follows it (a PPO trained in body mode is converted)"""
    slip_std: float | None = None
    """wheel slip (relative std per wheel loop step) of the simulator and the EKF's Q, e.g. 0.05
    as omni-nav paper runs; None keeps the robot file's"""
    plant_error: float = 0.0
    """scale of a model mismatch between the simulated robot and the nominal one the EKF and
    agents use (``PlantGap``: wheel radius +2 %, centre distance -3 %, IR gains +-4 %, beams
    +-1 deg, per unit); 0 = none"""
    ir_latency: bool = False
    """IR readings one period late in the simulated robot (a ``PlantGap``)"""
    randomize: str | None = None
    """domain randomization: a comma list of presets (ideal, paper, realistic, harsh) or ranges
    files; every agent runs on every world under each, each episode's simulated robot drawn
    from it (the EKF and the agents keep the nominal robot file); none: the robot file itself"""
    out: Path = Path("out/evaluate")
    """output directory (relative to the current folder)"""
    plots: bool = True
    """write trajectories.png and errors.png"""
    plot_worlds: int = 6
    """worlds shown in trajectories.png"""


@dataclass
class EpisodeResult:
    """Metrics of one episode (SI units) and, optionally, its trajectory."""

    agent: str
    world: str
    seed: int
    success: bool
    collisions: int
    steps: int
    time_to_goal: float  # [s], NaN unless success
    path_length: float  # [m] true path
    route_length: float  # [m] start -> planned waypoints
    path_ratio: float  # path_length / route_length
    min_ir_true: float  # [m] smallest true IR distance seen
    min_clearance: float  # [m] smallest distance from the body (circle) to a wall
    pos_rmse: float  # [m] EKF position vs true
    heading_rmse: float  # [rad] EKF heading vs true
    waypoints_reached: int
    waypoints: int
    preset: str = ""  # the randomization preset (or ranges file) of the episode, "" = none
    mean_nees: float = math.nan  # mean over the steps of e' P^-1 e (EKF error against truth)
    trace: dict[str, np.ndarray] | None = field(default=None, repr=False)

    def row(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("trace")
        return d


SUITES = ("test", "train", "worlds", "paper", "all")


def suite_worlds(suite: str) -> list[Path]:
    """World files of a suite name (see the module docstring), in a stable order.

    Raises:
        UserError: a name that is no suite, world file, shipped world or directory of worlds.
    """
    from omni_env.resources import find_file

    paths: list[Path] = []
    for name in [s.strip() for s in suite.split(",") if s.strip()]:
        if name == "random":
            found = [RANDOM]
        elif name in ("test", "train"):
            found = sorted((SUITES_DIR / name).glob("*.xml"))
        elif name == "worlds":
            found = sorted(WORLDS_DIR.glob("*.xml")) + sorted(WORLDS_DIR.glob("mazes/*.txt"))
        elif name == "paper":
            found = [WORLDS_DIR / "paper_maze.xml"]
        elif name == "all":
            found = suite_worlds("worlds,train,test")
        else:
            p = find_file(name)
            found = sorted(p.glob("*.xml")) if p.is_dir() else [p]
        missing = [str(p) for p in found if p != RANDOM and not p.is_file()]
        if not found or missing:
            raise UserError(f"suite {name!r}: no world files "
                            f"({', '.join(missing) or 'none found'}); use "
                            f"{', '.join(SUITES)}, a world file or a directory of them")
        paths += [p for p in found if p not in paths]
    if not paths:
        raise UserError(f"empty suite {suite!r}: use {', '.join(SUITES)} or world files")
    return paths


def world_label(path: Path) -> str:
    """A unique short name: ``test/maze_000`` for suite mazes, the file stem otherwise."""
    p = Path(path).resolve()
    try:
        rel = p.relative_to(SUITES_DIR.resolve())
        return str(rel.with_suffix(""))
    except ValueError:
        return p.stem


def model_config(model: Path) -> dict[str, Any]:
    """The JSON written beside a model zip by ``omni-nav train`` ({} when absent)."""
    meta = Path(model).with_suffix(".json")
    return json.loads(meta.read_text()) if meta.is_file() else {}


def make_agent(name: str, model: Path = DEFAULT_MODEL, robot: Any = None,
               action_mode: str = "wheels") -> tuple[Any, str]:
    """An agent by name and the env action mode it drives: ``waypoint`` (the navigator),
    ``waypoint-body`` (the navigator on a body-mode env) or ``ppo`` (``LearnedPolicy.load(model)``,
    its actions converted from the mode it was trained in when that differs)."""
    from baselines.waypoint import WaypointNavigator

    if name == "waypoint":
        return WaypointNavigator(robot, action_mode=action_mode), action_mode
    if name == "waypoint-body":
        return WaypointNavigator(robot, action_mode="body"), "body"
    if name == "ppo":
        from baselines.learned import LearnedPolicy

        return LearnedPolicy.load(model, action_mode=action_mode, robot=robot), action_mode
    raise UserError(f"unknown agent {name!r}: use {', '.join(AGENTS)}")


def _polyline_length(points: np.ndarray) -> float:
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return float(np.sum(np.hypot(*np.diff(p, axis=0).T))) if len(p) > 1 else 0.0


def run_episode(
    agent: Any,
    env: Any,
    seed: int,
    agent_name: str = "agent",
    world_name: str = "world",
    record: bool = False,
) -> EpisodeResult:
    """One episode of ``agent`` on ``env`` (a Gymnasium env of this package) from ``seed``.

    The agent gets only observations; metrics come from ``info``. ``record`` keeps the trace:
    ``t`` (n,) [s], ``true`` and ``est`` (n, 3) poses, ``std`` (n, 3) EKF standard deviations,
    ``route`` (m, 2), ``world`` (the episode's ``World``).
    """
    from baselines.agent import check_agent_env

    check_agent_env(agent, env)  # a mode mismatch drives garbage: refuse it
    base = env.unwrapped
    obs, info = env.reset(seed=seed)
    agent.reset()
    true, est, std, ir_min, nees = [], [], [], [], []
    collisions = 0
    steps = 0
    period = float(getattr(getattr(base, "robot", None), "period", 0.04))
    body = float(base.robot.body_radius) if hasattr(base, "robot") else 0.0
    world = getattr(base, "world", None)  # after reset: a random-maze env draws a new one

    def log(info: dict[str, Any]) -> None:
        true.append(np.asarray(info["true_pose"], dtype=np.float64))
        est.append(np.asarray(info["pose_estimate"], dtype=np.float64))
        cov = np.asarray(info["pose_cov"], dtype=np.float64)
        std.append(np.sqrt(np.clip(np.diag(cov), 0.0, None)))
        e = np.asarray(info["pose_estimate"], dtype=np.float64) - true[-1]
        e[2] = wrap_angle(e[2])
        try:
            nees.append(float(e @ np.linalg.solve(cov, e)))
        except np.linalg.LinAlgError:
            nees.append(math.inf)
        ir = np.asarray(info["ir_true"], dtype=np.float64)
        ir_min.append(float(np.min(ir)) if np.any(np.isfinite(ir)) else math.inf)

    log(info)
    route = np.asarray(info["route"], dtype=np.float64)
    episode_start = np.ones(1, dtype=bool)
    state = None
    terminated = truncated = False
    while not (terminated or truncated):
        action, state = agent.predict(obs, state=state, episode_start=episode_start,
                                      deterministic=True)
        episode_start = np.zeros(1, dtype=bool)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        collisions += int(bool(info["collision"]))
        log(info)
    true_a, est_a, std_a = np.array(true), np.array(est), np.array(std)
    reached = int(info["waypoint_index"])
    success = reached >= len(route) and collisions == 0
    if world is not None:
        clear_m = float(np.min(world.clearance(true_a[:, :2]))) - body
    else:
        clear_m = math.nan
    err = est_a - true_a
    dth = wrap_angle(err[:, 2])
    route_len = _polyline_length(np.vstack([true_a[:1, :2], route]))
    path_len = _polyline_length(true_a[:, :2])
    trace = None
    if record:
        trace = {"t": np.arange(len(true_a)) * period, "true": true_a, "est": est_a,
                 "std": std_a, "route": route, "world": world}
    return EpisodeResult(
        agent=agent_name,
        world=world_name,
        seed=seed,
        success=bool(success),
        collisions=collisions,
        steps=steps,
        time_to_goal=steps * period if success else math.nan,
        path_length=path_len,
        route_length=route_len,
        path_ratio=path_len / route_len if route_len > 0 else math.nan,
        min_ir_true=float(np.min(ir_min)),
        min_clearance=clear_m,
        pos_rmse=float(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1)))),
        heading_rmse=float(np.sqrt(np.mean(dth**2))),
        waypoints_reached=min(reached, len(route)),
        waypoints=len(route),
        mean_nees=float(np.mean(nees)),
        trace=trace,
    )


def with_slip(robot: Any, slip_std: float | None) -> Any:
    """``robot`` with its wheel slip (relative std per wheel loop step, the simulator's and the
    EKF's Q) replaced; ``robot`` itself for None."""
    if slip_std is None:
        return robot
    import dataclasses

    return dataclasses.replace(robot, wheels=dataclasses.replace(robot.wheels,
                                                                 slip_std=float(slip_std)))


@dataclass(frozen=True)
class PlantGap:
    """A simulated robot that differs from the nominal robot file the EKF and the agents use:
    a fixed model mismatch and IR latency, a stand-in for a randomized plant. The plant gets
    (scaled by ``scale``) wheel radius +2 %, centre distance -3 %, per-sensor IR gain k2 +-4 %
    and beam angle +-1 deg (alternating signs), and IR readings one period late with
    ``ir_latency``."""

    scale: float = 1.0
    ir_latency: bool = True

    def robot(self, nominal: Any) -> Any:
        """The plant's true robot for a ``nominal`` one."""
        import dataclasses

        k = self.scale
        w = nominal.wheels
        wheels = dataclasses.replace(w, radius=w.radius * (1 + 0.02 * k),
                                     center_dist=w.center_dist * (1 - 0.03 * k))
        sensors = tuple(
            dataclasses.replace(sn, k2=sn.k2 * (1 + 0.04 * k * sign),
                                angle=sn.angle + math.radians(1.0) * k * sign)
            for sn, sign in zip(nominal.sensors, [1, -1] * len(nominal.sensors))
        )
        return dataclasses.replace(nominal, wheels=wheels, sensors=sensors)

    def env(self, world: Any, mode: str, slip_std: float | None, max_steps: int,
            seed: int) -> Any:
        """``OmniEnv/Nav-v0`` on ``world`` (nominal robot, slip replaced by ``slip_std``) with a
        ``SimPlant`` of the true robot, its noise seeded by ``seed``."""
        import dataclasses

        import gymnasium as gym

        from omni_env.sim_plant import SimPlant

        nominal = with_slip(world.robot, slip_std)
        plant = SimPlant(dataclasses.replace(world, robot=self.robot(nominal)),
                         np.random.default_rng(seed), ir_latency=self.ir_latency)
        return gym.make("OmniEnv/Nav-v0", world=world, robot=nominal, action_mode=mode,
                        plant=plant, max_episode_steps=max_steps)


def _sim_env(path: Path, mode: str, slip_std: float | None, max_steps: int,
             randomize: str | None = None) -> Any:
    """The simulated env of a suite entry: one ``RandomMaze-v0`` for ``RANDOM``, else
    ``Nav-v0`` on the file; ``slip_std`` replaces the robot's wheel slip; ``randomize`` (a
    preset or ranges file) draws each episode's simulated robot."""
    import gymnasium as gym

    import omni_env  # noqa: F401  (registers the ids)
    from omni_env.robot import default_robot
    from omni_env.world_xml import load_world

    extra = {} if randomize is None else {"randomize": randomize}
    if path == RANDOM:
        return gym.make("OmniEnv/RandomMaze-v0", action_mode=mode,
                        robot=with_slip(default_robot(), slip_std), max_episode_steps=max_steps,
                        **extra)
    robot = None if slip_std is None else with_slip(load_world(path).robot, slip_std)
    return gym.make("OmniEnv/Nav-v0", world=str(path), action_mode=mode, robot=robot,
                    max_episode_steps=max_steps, **extra)


def _episode_world(path: Path, seed: int) -> Any:
    """The world of an episode: the file's, or for ``RANDOM`` the maze that
    ``OmniEnv/RandomMaze-v0`` draws for ``seed`` (the same mazes with and without a gap)."""
    from omni_env.world_xml import load_world

    if path != RANDOM:
        return load_world(path)
    env = _sim_env(RANDOM, "wheels", None, 1)
    env.reset(seed=seed)
    world = env.unwrapped.world
    env.close()
    return world


def evaluate(
    agents: list[str],
    worlds: list[Path],
    episodes: int,
    seed: int = 0,
    model: Path = DEFAULT_MODEL,
    max_steps: int = 3000,
    record_worlds: int = 6,
    progress: bool = True,
    ppo_action_mode: str | None = None,
    action_mode: str = "wheels",
    slip_std: float | None = None,
    gap: PlantGap | None = None,
    presets: list[str | None] | None = None,
) -> list[EpisodeResult]:
    """Run every agent on every world for ``episodes`` seeds; traces kept for the first seed of
    the first ``record_worlds`` worlds. The envs have ``action_mode`` (``ppo_action_mode`` for
    the ppo agent when given) and every agent follows it; ``slip_std`` replaces the worlds'
    wheel slip; ``gap`` makes the simulated robot differ from the nominal one (``PlantGap``).

    ``RANDOM`` among the worlds (the ``random`` suite): ``episodes`` unseen random mazes, the
    episodes of one ``OmniEnv/RandomMaze-v0`` env with seeds ``seed, seed + 1, ...`` (a new maze
    per seed, labelled ``random/<seed>``; the first ``record_worlds`` recorded).
    ``presets``: randomization presets or ranges files (``None`` among them: the robot file);
    every agent runs every world under each.
    """
    from tqdm import tqdm

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    results: list[EpisodeResult] = []
    presets = [None] if not presets else list(presets)
    bar = tqdm(total=len(presets) * len(agents) * len(worlds) * episodes, desc="evaluate",
               unit="ep", disable=not progress)
    for preset, name in ((p, n) for p in presets for n in agents):
        mode = ppo_action_mode if name == "ppo" and ppo_action_mode is not None else action_mode
        agent, mode = make_agent(name, model, action_mode=mode)

        def tick(res: EpisodeResult, name: str = name) -> None:
            results.append(res)
            bar.update(1)
            ok = np.mean([r.success for r in results if r.agent == name])
            bar.set_postfix(agent=name, ok=f"{ok:.2f}")

        shown = record_worlds if preset == presets[0] else 0  # traces of the first preset
        for wi, path in enumerate(worlds):
            if path == RANDOM:  # every seed a new maze: the first record_worlds recorded
                record = tuple(range(seed, seed + min(shown, episodes)))
            else:
                record = (seed,) if wi < shown else ()
            run_world(agent, mode, path, range(seed, seed + episodes), max_steps, name,
                      record_seeds=record, on_episode=tick, slip_std=slip_std, gap=gap,
                      randomize=preset)
    bar.close()
    return results


def run_world(agent: Any, mode: str, path: Path, seeds: Any, max_steps: int, name: str,
              record_seeds: tuple[int, ...] = (), on_episode: Any = None,
              slip_std: float | None = None, gap: PlantGap | None = None,
              randomize: str | None = None) -> list[EpisodeResult]:
    """One episode of ``agent`` (driving action mode ``mode``) per seed on the world file
    ``path`` (``RANDOM``: a new unseen maze per seed, labelled ``random/<seed>``); traces kept for
    ``record_seeds``; ``on_episode(result)`` after each episode. ``slip_std`` replaces the
    robot's wheel slip, ``gap`` gives each episode a plant that differs from the nominal robot,
    ``randomize`` (a preset or ranges file) draws each episode's simulated robot."""
    if gap is not None and randomize is not None:
        raise ValueError("a plant gap and randomize exclude each other")
    env = None if gap is not None else _sim_env(path, mode, slip_std, max_steps, randomize)
    out = []
    try:
        for s in map(int, seeds):
            if gap is not None:  # its own plant per episode, its noise from the seed
                env = gap.env(_episode_world(path, s), mode, slip_std, max_steps, s)
            label = f"random/{s}" if path == RANDOM else world_label(path)
            try:
                out.append(run_episode(agent, env, s, name, label, record=s in record_seeds))
                out[-1].preset = randomize or ""
            finally:
                if gap is not None:
                    env.close()
            if on_episode is not None:
                on_episode(out[-1])
    finally:
        if gap is None:
            env.close()
    return out


def _nanmean(x: list[float]) -> float:
    a = np.asarray(x, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(a.mean()) if len(a) else math.nan


def result_label(r: EpisodeResult) -> str:
    """The row of an episode in the summary: its agent, and its preset in brackets if any."""
    return f"{r.agent} [{r.preset}]" if r.preset else r.agent


def nees_band(episodes: int, dof: int = 3, p: float = 0.95) -> tuple[float, float]:
    """The two-sided ``p`` band of the mean NEES over ``episodes`` independent runs of a
    consistent filter with ``dof`` states: chi2(dof * M) / M (Bar-Shalom's ANEES test)."""
    from scipy.stats import chi2

    m = max(int(episodes), 1)
    return (float(chi2.ppf((1 - p) / 2, dof * m) / m), float(chi2.ppf((1 + p) / 2, dof * m) / m))


def summarize(results: list[EpisodeResult]) -> dict[str, dict[str, float]]:
    """Per agent (and preset): episodes, success rate, collisions (total and episodes with one),
    mean time to goal [s] and path ratio over successes, min IR / body clearance [m] (worst
    episode), mean EKF position RMSE [m] and heading RMSE [rad], and the mean NEES over the
    episodes with its 95 % band for a consistent filter (``nees_band``)."""
    out: dict[str, dict[str, float]] = {}
    for name in dict.fromkeys(result_label(r) for r in results):
        rs = [r for r in results if result_label(r) == name]
        ok = [r for r in rs if r.success]
        lo, hi = nees_band(len(rs))
        out[name] = {
            "episodes": len(rs),
            "success_rate": len(ok) / len(rs),
            "collisions": int(sum(r.collisions for r in rs)),
            "collision_episodes": int(sum(r.collisions > 0 for r in rs)),
            "mean_time_to_goal_s": _nanmean([r.time_to_goal for r in ok]),
            "path_ratio": _nanmean([r.path_ratio for r in ok]),
            "min_ir_true_m": float(np.min([r.min_ir_true for r in rs])),
            "min_clearance_m": float(np.nanmin([r.min_clearance for r in rs])),
            "pos_rmse_m": _nanmean([r.pos_rmse for r in rs]),
            "heading_rmse_rad": _nanmean([r.heading_rmse for r in rs]),
            "mean_nees": _nanmean([r.mean_nees for r in rs]),
            "nees_band_lo": lo,
            "nees_band_hi": hi,
        }
    return out


COLUMNS = (
    ("episodes", "episodes", "{:d}"),
    ("success_rate", "success", "{:.1%}"),
    ("collision_episodes", "collision eps", "{:d}"),
    ("mean_time_to_goal_s", "time to goal [s]", "{:.1f}"),
    ("path_ratio", "path / route", "{:.3f}"),
    ("min_ir_true_m", "min IR (true) [m]", "{:.3f}"),
    ("min_clearance_m", "min clearance [m]", "{:.3f}"),
    ("pos_rmse_m", "EKF pos RMSE [m]", "{:.4f}"),
    ("heading_rmse_rad", "EKF heading RMSE [rad]", "{:.4f}"),
    ("mean_nees", "mean NEES", "{:.2f}"),
    ("nees_band", "NEES 95 % band", "[{:.2f}, {:.2f}]"),
)


def format_table(summary: dict[str, dict[str, float]]) -> str:
    """The summary as a markdown table, one row per agent."""
    head = "| agent | " + " | ".join(c[1] for c in COLUMNS) + " |"
    rule = "|---" * (len(COLUMNS) + 1) + "|"
    rows = []
    for name, s in summary.items():
        cells = []
        for key, _, fmt in COLUMNS:
            if key == "nees_band":
                cells.append(fmt.format(s["nees_band_lo"], s["nees_band_hi"]))
                continue
            v = s[key]
            cells.append(fmt.format(int(v)) if fmt == "{:d}" else fmt.format(v))
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join([head, rule, *rows])


def _label_world(label: str, worlds: list[Path]) -> Any:
    """The World of a result's world label (a trace stored without it, as a sweep's)."""
    from omni_env.world_xml import load_world

    if label.startswith("random/"):
        return _episode_world(RANDOM, int(label.split("/", 1)[1]))
    return load_world(next(w for w in worlds if w != RANDOM and world_label(w) == label))


def plot_trajectories(results: list[EpisodeResult], worlds: list[Path], path: Path,
                      max_worlds: int = 6) -> Path:
    """True trajectories of every agent (first recorded seed) over the mazes, with the route."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from omni_env.plot_world import draw_world

    shown: dict[str, Any] = {}  # label -> World, in the order of the suite
    for label in [world_label(w) for w in worlds if w != RANDOM] + [r.world for r in results]:
        trace = next((r.trace for r in results if r.world == label and r.trace is not None), None)
        if trace is not None and label not in shown and len(shown) < max_worlds:
            shown[label] = trace.get("world") or _label_world(label, worlds)
    if not shown:
        raise ValueError("no recorded trajectories to plot")
    n = len(shown)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.2 * rows), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    agents = list(dict.fromkeys(r.agent for r in results))
    for ax, (label, world) in zip(axes.flat, shown.items()):
        draw_world(ax, world)
        if ax.get_legend() is not None:
            ax.get_legend().remove()  # one legend for the figure, below
        status = []
        for ai, name in enumerate(agents):
            for r in results:
                if r.agent == name and r.world == label and r.trace is not None:
                    tr = r.trace
                    if not len(world.route):  # a planned route: draw_world does not know it
                        rt = np.vstack([tr["true"][:1, :2], tr["route"]])
                        ax.plot(rt[:, 0], rt[:, 1], "k--", lw=0.8, label="planned route")
                    ax.plot(tr["true"][:, 0], tr["true"][:, 1], color=colors[ai % len(colors)],
                            lw=1.4, label=f"{name} (true path)")
                    status.append(f"{name} {'ok' if r.success else 'FAIL'}")
                    break
        ax.set_title(f"{label}: " + ", ".join(status), fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    handles: dict[str, Any] = {}
    for ax in axes.flat:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(re.sub(r" \([0-9][^)]*\)", "", label), h)  # drop counts, lengths
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.legend(list(handles.values()), list(handles), loc="lower center",
               ncol=min(4, len(handles)), fontsize=8)
    fig.tight_layout(rect=(0, 0.02 + 0.03 * math.ceil(len(handles) / 4), 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_errors(results: list[EpisodeResult], path: Path) -> Path:
    """EKF position and heading error over time for every recorded episode, one colour per agent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_p, ax_h) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    agents = list(dict.fromkeys(r.agent for r in results))
    for ai, name in enumerate(agents):
        first = True
        for r in results:
            if r.agent != name or r.trace is None:
                continue
            tr = r.trace
            err = tr["est"] - tr["true"]
            dth = wrap_angle(err[:, 2])
            c = colors[ai % len(colors)]
            ax_p.plot(tr["t"], np.hypot(err[:, 0], err[:, 1]), color=c, lw=0.8, alpha=0.8,
                      label=name if first else None)
            ax_h.plot(tr["t"], np.degrees(dth), color=c, lw=0.8, alpha=0.8)
            first = False
    ax_p.set_ylabel("EKF position error [m]")
    ax_h.set_ylabel("EKF heading error [deg]")
    ax_h.set_xlabel("time [s]")
    ax_p.legend()
    ax_p.set_title("EKF error against the true pose (first seed of each plotted world)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_gap(results: list[EpisodeResult], path: Path) -> Path:
    """The reality gap at a glance: per preset (x) and agent (bars), success rate, minimum
    clearance [cm], EKF position RMSE [mm] and mean NEES with its 95 % band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    presets = list(dict.fromkeys(r.preset or "file" for r in results))
    agents = list(dict.fromkeys(r.agent for r in results))
    panels = (("success rate", lambda rs: np.mean([r.success for r in rs])),
              ("min clearance [cm]", lambda rs: 100 * np.nanmin([r.min_clearance for r in rs])),
              ("EKF position RMSE [mm]", lambda rs: 1000 * _nanmean([r.pos_rmse for r in rs])),
              ("mean NEES", lambda rs: _nanmean([r.mean_nees for r in rs])))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6))
    width = 0.8 / len(agents)
    x = np.arange(len(presets))
    for ax, (title, stat) in zip(axes, panels):
        for k, name in enumerate(agents):
            vals = []
            for p in presets:
                rs = [r for r in results if r.agent == name and (r.preset or "file") == p]
                vals.append(stat(rs) if rs else math.nan)
            ax.bar(x + (k - (len(agents) - 1) / 2) * width, vals, width, label=name)
        if title == "mean NEES":
            for i, p in enumerate(presets):
                m = len([r for r in results if (r.preset or "file") == p]) // len(agents)
                lo, hi = nees_band(m)
                ax.fill_between([i - 0.45, i + 0.45], lo, hi, color="0.8", zorder=0,
                                label="95 % band" if i == 0 else None)
            ax.set_yscale("log")  # a consistent filter sits near 3, an overconfident one far above
        ax.set_xticks(x, presets)
        ax.set_title(title)
    axes[0].set_ylim(0, 1.05)
    axes[-1].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_outputs(results: list[EpisodeResult], worlds: list[Path], out: Path, meta: dict,
                  plots: bool = True, plot_worlds: int = 6) -> dict[str, Any]:
    """episodes.csv, summary.json, summary.md and (optionally) the two PNGs; returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    rows = [r.row() for r in results]
    with open(out / "episodes.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    summary = summarize(results)
    (out / "summary.json").write_text(json.dumps({"meta": meta, "summary": summary}, indent=2))
    table = format_table(summary)
    (out / "summary.md").write_text(table + "\n")
    if plots:
        plot_trajectories(results, worlds, out / "trajectories.png", plot_worlds)
        plot_errors(results, out / "errors.png")
        if any(r.preset for r in results):
            plot_gap(results, out / "gap.png")
    return summary


def presets_of(args: Any) -> list[str | None]:
    """The randomization presets of ``--randomize`` ([None]: the robot file itself)."""
    text = getattr(args, "randomize", None)
    names = [s.strip() for s in (text or "").split(",") if s.strip()]
    return names or [None]


def _check_preset(preset: str | None) -> None:
    if preset is None:
        return
    from omni_env.errors import WorldFormatError
    from omni_env.randomization import resolve_ranges

    try:
        resolve_ranges(preset)
    except (ValueError, WorldFormatError) as e:
        raise UserError(f"--randomize: {e}") from None


def check_args(args: Any) -> tuple[list[str], list[Path]]:
    """The agents and worlds of evaluate's options (shared by ``omni-nav sweep``), every input
    checked before any episode runs. Raises UserError."""
    agents = check_choices(args.agents, AGENTS, "agent")
    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    if args.max_steps < 1:
        raise UserError(f"--max-steps must be >= 1, got {args.max_steps}")
    if "ppo" in agents:
        check_file(args.model, "model")
    for preset in presets_of(args):
        _check_preset(preset)
    if (args.plant_error or args.ir_latency) and args.randomize:
        raise UserError("--randomize and --plant-error / --ir-latency exclude each other")
    worlds = suite_worlds(args.suite)
    if args.max_worlds is not None:
        if args.max_worlds < 1:
            raise UserError(f"--max-worlds must be >= 1, got {args.max_worlds}")
        worlds = worlds[: args.max_worlds]
    return agents, worlds


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav evaluate")
    agents, worlds = check_args(args)
    t0 = time.perf_counter()
    results = evaluate(agents, worlds, args.episodes, args.seed, args.model, args.max_steps,
                       record_worlds=args.plot_worlds if args.plots else 0,
                       action_mode=args.action_mode, slip_std=args.slip_std,
                       gap=(PlantGap(args.plant_error, args.ir_latency)
                            if args.plant_error or args.ir_latency else None),
                       presets=presets_of(args))
    meta = {"agents": agents, "suite": args.suite, "worlds": [world_label(w) for w in worlds],
            "episodes_per_world": args.episodes, "seed": args.seed,
            "model": str(args.model) if "ppo" in agents else None,
            "action_mode": args.action_mode, "slip_std": args.slip_std,
            "plant_error": args.plant_error, "ir_latency": args.ir_latency,
            "randomize": args.randomize,
            "wall_time_s": round(time.perf_counter() - t0, 1)}
    summary = write_outputs(results, worlds, args.out, meta, args.plots, args.plot_worlds)
    print(format_table(summary))
    failed = [f"{r.agent}:{r.world}:seed{r.seed}" for r in results if not r.success]
    if failed:
        print(f"\n{len(failed)} failed episodes: " + ", ".join(failed[:20])
              + (" ..." if len(failed) > 20 else ""))
    print(f"\nwrote {args.out}/episodes.csv, summary.json, summary.md"
          + (", trajectories.png, errors.png" if args.plots else "")
          + (", gap.png" if args.plots and args.randomize else ""))
    return 0
