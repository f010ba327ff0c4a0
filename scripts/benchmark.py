"""``omni-nav benchmark``: steps/s and memory of the envs and of their batched components.

Measures, on the paper's maze with uniformly random actions (episodes reset when they end):

- the raw ``OmniNavEnv`` and the ``gym.make`` env (with Gymnasium's default wrappers);
- where the raw env's step goes, timed inside a running env (random actions): ``SimCore.step``
  (the fused kernel: simulator, localizer, task, observation), the resets, and the env's own code
  (the rest: action check, outputs, info);
- the native vector env at each N of ``--sizes`` (env-steps/s = N * steps/s), and at the
  largest N with the sensor noise and slip off (no random draws: the ceiling of the pipeline);
- the components at the largest N: ``SimCore.step`` (the fused engine kernel the envs call), the
  numba-free model tier's batched stages for scale (``model.plant.plant_step``, the simulator
  alone; ``localization.localize_step``, the localizer alone; the ray cast alone,
  ``sensor_rays`` + ``cast_rays``, N x 6 beams; the ADC chain); and, timed inside the running
  vector env, its ``SimCore.step`` and its own code (actions, info, resets: vector step minus
  the core);
- peak memory: tracemalloc's peak while building and stepping the vector env at the largest N,
  and the process's peak resident set size;
- with ``--peers``: Gymnasium-Robotics ``PointMaze_UMaze-v3`` (if installed), and the ratios.

``--quick`` runs everything briefly at small N (the CI smoke test). Figures are printed as a table
(and written as JSON with ``--json PATH``); docs/benchmarks.md records them with the machine.
"""

from __future__ import annotations

import gc
import json
import os
import platform
import resource
import sys
import time
import tracemalloc
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # `python scripts/benchmark.py` from a checkout
    sys.path.insert(0, str(ROOT))


@dataclass
class Args:
    """Benchmark the environments and their components."""

    quick: bool = False
    """a short run at small N (CI smoke test): 0.2 s per figure, sizes 1 and 64"""
    peers: bool = False
    """also time Gymnasium-Robotics PointMaze_UMaze-v3 (when installed) and print ratios"""
    seconds: float = 3.0
    """wall time per figure [s]"""
    sizes: tuple[int, ...] = (1, 64, 1024, 4096)
    """vector env sizes N"""
    world: str = "paper_maze.xml"
    """world file (relative to worlds/ or a path)"""
    seed: int = 0
    """seed of the envs and of the random actions"""
    json: Path | None = None
    """write the figures to this JSON file"""


WINDOWS = 5  # a figure is the median of this many consecutive windows


def _rate(fn: Callable[[], Any], seconds: float,
          min_calls: int = 3) -> tuple[float, list[float]]:
    """Calls per second of ``fn`` over about ``seconds`` (after one warm-up call): the median
    of ``WINDOWS`` consecutive windows of ``seconds / WINDOWS`` each, and every window's rate.
    The test machines are shared virtual machines whose speed changes from second to second
    (the same code ran 0.79x-1.04x of a figure in three runs in a row); a window in which
    the host stalled moves the median less than the mean."""
    fn()
    rates = []
    for _ in range(WINDOWS):
        calls = 0
        t0 = time.perf_counter()
        while True:
            fn()
            calls += 1
            dt = time.perf_counter() - t0
            if dt >= seconds / WINDOWS and calls >= min_calls:
                rates.append(calls / dt)
                break
    return float(np.median(rates)), rates


def _single_env_rate(env: Any, seconds: float, seed: int) -> float:
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (4096, 3)).astype(np.float32)
    env.reset(seed=seed)
    k = [0]

    def step() -> None:
        for _ in range(64):
            _, _, term, trunc, _ = env.step(actions[k[0] % 4096])
            k[0] += 1
            if term or trunc:
                env.reset()

    t_warm = time.perf_counter() + min(1.0, seconds)  # warm-up: first calls, caches, clocks
    while time.perf_counter() < t_warm:
        step()
    rate, _ = _rate(step, seconds)
    return 64 * rate


def _randomize_rates(env_id: str, n: int, kwargs: dict[str, Any], seconds: float,
                     seed: int, rounds: int = 5) -> dict[str, Any]:
    """Env-steps/s of the vector env with ``randomize="ideal"`` and ``"realistic"`` (every
    plant effect on), timed in alternating rounds so that both see the same host: the medians
    over the rounds, each round's ratio and their median (the figure: a round's two envs ran
    in the same seconds, so its ratio is the least noisy). Collisions do not end the episodes here: random
    actions hit walls often, and the count of resets in a window (each draws a plant in
    Python) would make the figure a lottery; this is the step's cost."""
    import gymnasium as gym

    envs = {name: gym.make_vec(env_id, num_envs=n, randomize=name,
                               terminate_on_collision=False, **kwargs)
            for name in ("ideal", "realistic")}
    rates: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(rounds):
        for name, venv in envs.items():
            rates[name].append(_vector_rate(venv, seconds, seed)[0])
    for venv in envs.values():
        venv.close()
    ratios = [r / i for r, i in zip(rates["realistic"], rates["ideal"], strict=True)]
    return {"ideal": float(np.median(rates["ideal"])),
            "realistic": float(np.median(rates["realistic"])),
            "ratios": ratios, "ratio": float(np.median(ratios))}


def _vector_rate(venv: Any, seconds: float, seed: int) -> tuple[float, float, float]:
    """Env-steps/s of the vector env under random actions: the median window, the slowest
    and the fastest."""
    n = venv.num_envs
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (8, n, 3)).astype(np.float32)
    venv.reset(seed=seed)
    k = [0]

    def step() -> None:
        venv.step(actions[k[0] % 8])
        k[0] += 1

    rate, windows = _rate(step, seconds)
    return n * rate, n * min(windows), n * max(windows)


@contextmanager
def _timed(owner: Any, name: str, spent: dict[str, float], key: str) -> Iterator[None]:
    """Within the block, ``owner.name`` (a class's method or a module's function) adds its wall
    time [s] to ``spent[key]`` (about 0.3 us of timer overhead per call)."""
    orig = getattr(owner, name)
    clock = time.perf_counter

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        try:
            return orig(*args, **kwargs)
        finally:
            spent[key] += clock() - t0

    setattr(owner, name, timed)
    try:
        yield
    finally:
        setattr(owner, name, orig)


def _single_breakdown(env: Any, seconds: float, seed: int) -> dict[str, float]:
    """Microseconds per step of a raw env running random actions (as ``_single_env_rate``):
    the whole step, its ``SimCore.step`` calls (the fused kernel, with numba's dispatch), the
    resets (per step), and the env's own code (the rest), each timed inside the running env."""
    from omni_env.engine.core import SimCore

    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (4096, 3)).astype(np.float32)
    spent = dict.fromkeys(("core", "reset"), 0.0)
    clock = time.perf_counter
    with _timed(SimCore, "step", spent, "core"):
        env.reset(seed=seed)
        for k in range(64):  # warm-up
            env.step(actions[k])
        env.reset(seed=seed)
        spent.update(dict.fromkeys(spent, 0.0))
        steps, t0 = 0, clock()
        while True:
            for _ in range(64):
                _, _, term, trunc, _ = env.step(actions[steps % 4096])
                steps += 1
                if term or trunc:
                    t1 = clock()
                    env.reset()
                    spent["reset"] += clock() - t1
            total = clock() - t0
            if total >= seconds:
                break
    us = {k: v / steps * 1e6 for k, v in spent.items()}
    us["step"] = total / steps * 1e6
    us["env"] = us["step"] - us["core"] - us["reset"]
    return us


def _vector_breakdown(venv: Any, seconds: float, seed: int) -> dict[str, float]:
    """Milliseconds per step of the running vector env (random actions): the whole step, its
    ``SimCore.step`` calls (the fused kernel), and its own code (the rest: actions, info and the
    resets of finished envs)."""
    from omni_env.engine.core import SimCore

    spent = dict.fromkeys(("core",), 0.0)
    with ExitStack() as stack:
        stack.enter_context(_timed(SimCore, "step", spent, "core"))
        n = venv.num_envs
        actions = np.random.default_rng(seed).uniform(-1, 1, (8, n, 3)).astype(np.float32)
        venv.reset(seed=seed)
        venv.step(actions[0])
        spent.update(dict.fromkeys(spent, 0.0))
        steps, t0 = 0, time.perf_counter()
        while True:
            venv.step(actions[steps % 8])
            steps += 1
            total = time.perf_counter() - t0
            if total >= seconds and steps >= 3:
                break
    ms = {k: v / steps * 1e3 for k, v in spent.items()}
    ms["step"] = total / steps * 1e3
    ms["env"] = ms["step"] - ms["core"]
    return ms


def _components(world: Any, n: int, seconds: float, seed: int) -> dict[str, float]:
    """Robot-steps/s of the batched functions the vector env calls, at N robots (one call = N
    robots, one period), on inputs from a plant step at poses near the start."""
    from omni_env.engine.core import SimCore
    from omni_env.env import task_route
    from omni_env.localization import LocalizerModel, localize_step
    from omni_env.model.geometry import cast_rays, sensor_rays
    from omni_env.model.plant import PlantParams, PlantState, plant_step, reset_rows, sense
    from omni_env.model.task import TaskParams

    rng = np.random.default_rng(seed)
    robot = world.robot
    params = PlantParams.from_robot(robot)
    model = LocalizerModel.from_robot(robot)
    walls = world.walls
    # poses near the start with a little spread, all inside the free space of the maze
    pose = np.tile(world.start, (n, 1)) + rng.normal(0, [0.02, 0.02, 0.05], (n, 3))
    state = PlantState.zeros(n, params.n_sensors)
    reset_rows(state, slice(None), pose, walls, params)
    refs = rng.uniform(-0.3, 0.3, (n, 3))
    out = plant_step(state, refs, walls, params, slip_rng=rng, sensor_rng=rng)
    x = pose.copy()
    P = np.tile(model.init_cov, (n, 1, 1))
    sign = [1.0]

    def plant() -> None:  # back and forth: the robots stay near their poses
        sign[0] = -sign[0]
        plant_step(state, sign[0] * refs, walls, params, slip_rng=rng, sensor_rng=rng)

    def localizer() -> None:
        localize_step(x, P, out.encoders, out.ir, walls, model)

    def raycast() -> None:
        o, a = sensor_rays(state.pose, params.mounts)
        cast_rays(o, a, walls)

    d_true = out.ir_true.copy()

    def sensor() -> None:  # the ADC chain with its noise on given distances (eq. 1-2)
        sense(state.pose, walls, params, rng, true_dist=d_true)

    core = SimCore(n, robot, TaskParams(terminate_on_collision=False))
    core.set_walls(walls)
    core.set_routes(np.arange(n), [task_route(world)] * n)
    core.reset_rows(np.arange(n), pose, rng)
    acts = np.ascontiguousarray(refs / robot.wheels.max_speed)

    def fused() -> None:
        sign[0] = -sign[0]
        core.step(sign[0] * acts, rng, rng)

    rows = (("SimCore.step (the fused kernel, noise on)", fused),
            ("model tier: plant_step (noise + slip)", plant),
            ("model tier: localize_step", localizer),
            ("model tier: ray cast", raycast),
            ("model tier: ADC chain + noise", sensor))
    return {name: n * _rate(fn, seconds)[0] for name, fn in rows}


def _vector_memory(env_id: str, n: int, kwargs: dict[str, Any], seed: int) -> float:
    """tracemalloc peak [MB] while building the vector env and stepping it 10 times."""
    import gymnasium as gym

    gc.collect()
    tracemalloc.start()
    venv = gym.make_vec(env_id, num_envs=n, **kwargs)
    venv.reset(seed=seed)
    a = np.zeros((n, 3), dtype=np.float32)
    for _ in range(10):
        venv.step(a)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    venv.close()
    return peak / 2**20


def _peer_rate(seconds: float, seed: int) -> float | None:
    try:
        import gymnasium as gym
        import gymnasium_robotics
    except ImportError:
        return None
    gym.register_envs(gymnasium_robotics)
    env = gym.make("PointMaze_UMaze-v3")
    env.action_space.seed(seed)
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1, 1, (4096, 2)).astype(np.float32)
    env.reset(seed=seed)
    k = [0]

    def step() -> None:
        for _ in range(64):
            _, _, term, trunc, _ = env.step(acts[k[0] % 4096])
            k[0] += 1
            if term or trunc:
                env.reset()

    rate, _ = _rate(step, seconds)
    env.close()
    return 64 * rate


def _machine() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        for row in Path("/proc/cpuinfo").read_text().splitlines():
            if row.startswith("model name"):
                cpu = row.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from importlib.metadata import version

    from omni_env.engine.threads import workers

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": version("numba"),
        "numba_threads": workers(),
        "load_average_1min": os.getloadavg()[0],  # other jobs on the machine skew the figures
    }


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="omni-nav benchmark")
    if args.quick:
        args.seconds = min(args.seconds, 0.2)
        args.sizes = tuple(s for s in args.sizes if s <= 64) or (1, 64)
    import gymnasium as gym
    from tqdm import tqdm

    import omni_env
    from omni_env.env import OmniNavEnv, resolve_world

    world_path = Path(args.world)
    if not world_path.exists():
        world_path = omni_env.WORLDS_DIR / args.world
    kwargs = {"world": str(world_path)}
    env_id = "OmniEnv/Nav-v0"
    world = resolve_world(world_path)
    n_big = max(args.sizes)

    jobs = ["raw env", "gym.make env"] + [f"vector N={n}" for n in args.sizes]
    jobs += ["vector noise off", "randomize", "components", "memory"]
    jobs += ["peers"] if args.peers else []
    fig: dict[str, Any] = {"machine": _machine(), "command": "omni-nav benchmark "
                           + " ".join(argv if argv is not None else sys.argv[1:])}
    with tqdm(total=len(jobs), desc="benchmark", file=sys.stderr, leave=False) as bar:
        raw = OmniNavEnv(**kwargs)
        fig["raw env"] = _single_env_rate(raw, args.seconds, args.seed)
        fig["raw env us per step"] = _single_breakdown(raw, args.seconds, args.seed)
        bar.update()
        fig["gym.make env"] = _single_env_rate(gym.make(env_id, **kwargs), args.seconds,
                                               args.seed)
        bar.update()
        fig["vector"] = {}
        fig["vector windows"] = {}  # (slowest, fastest) window of each
        for n in args.sizes:
            venv = gym.make_vec(env_id, num_envs=n, **kwargs)
            rate, slowest, fastest = _vector_rate(venv, args.seconds, args.seed)
            fig["vector"][n] = rate
            fig["vector windows"][n] = (slowest, fastest)
            if n == n_big:
                fig["vector ms per step"] = _vector_breakdown(venv, args.seconds, args.seed)
            venv.close()
            bar.update()
        venv = gym.make_vec(env_id, num_envs=n_big, sensor_noise=False, slip=False, **kwargs)
        fig["vector noise off"] = _vector_rate(venv, args.seconds, args.seed)[0]
        venv.close()
        bar.update()
        fig["randomize"] = _randomize_rates(env_id, n_big, kwargs, args.seconds, args.seed,
                                            rounds=3 if args.quick else 5)
        bar.update()
        fig["components N"] = n_big
        fig["components"] = _components(world, n_big, args.seconds, args.seed)
        bar.update()
        fig["tracemalloc peak MB"] = _vector_memory(env_id, n_big, kwargs, args.seed)
        fig["max RSS MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        bar.update()
        if args.peers:
            fig["PointMaze_UMaze-v3"] = _peer_rate(args.seconds, args.seed)
            bar.update()

    m = fig["machine"]
    print(f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, numpy "
          f"{m['numpy']}, numba {m['numba']} ({m['numba_threads']} threads), load average "
          f"{m['load_average_1min']:.2f} at the start")
    print(f"world: {world_path.name}, random actions, {args.seconds:g} s per figure (the median "
          f"of {WINDOWS} windows)")
    print(f"{'what':<34}{'steps/s':>14}")
    print(f"{'raw OmniNavEnv':<34}{fig['raw env']:>14,.0f}")
    us = fig["raw env us per step"]
    print(f"  raw env step, timed inside it: {us['step']:.1f} us = SimCore.step "
          f"{us['core']:.1f} + resets {us['reset']:.1f} + the env's own code {us['env']:.1f}")
    print(f"{'gym.make env':<34}{fig['gym.make env']:>14,.0f}")
    for n, rate in fig["vector"].items():
        lo, hi = fig["vector windows"][n]
        print(f"{f'vector env N={n} (env-steps/s)':<34}{rate:>14,.0f}   (windows "
              f"{lo:,.0f} - {hi:,.0f})")
    print(f"{f'vector env N={n_big}, noise off':<34}{fig['vector noise off']:>14,.0f}")
    rz = fig["randomize"]
    print(f"{f'vector env N={n_big}, randomize=ideal':<34}{rz['ideal']:>14,.0f}   (no "
          "collision ends an episode)")
    print(f"{f'vector env N={n_big}, randomize=realistic':<34}{rz['realistic']:>14,.0f}   "
          f"({rz['ratio']:.2f}x ideal, the median of the alternating rounds' ratios "
          f"{', '.join(f'{r:.2f}' for r in rz['ratios'])}; issue 16's target: >= 0.70)")
    print(f"components at N={n_big} (robot-steps/s):")
    for name, rate in fig["components"].items():
        print(f"  {name:<38}{rate:>14,.0f}")
    ms = fig["vector ms per step"]
    print(f"  {'the vector env own code (in situ)':<38}{n_big / ms['env'] * 1e3:>14,.0f}")
    print(f"  vector env N={n_big} step, timed inside it: {ms['step']:.2f} ms = SimCore.step "
          f"{ms['core']:.2f} + its own code {ms['env']:.2f} (actions, info, resets)")
    print(f"{f'peak memory, vector env N={n_big}':<34}{fig['tracemalloc peak MB']:>11.1f} MB"
          " (tracemalloc)")
    print(f"{'peak RSS of this process':<34}{fig['max RSS MB']:>11.1f} MB")
    best = max(fig["vector"].values())
    print(f"ratios: vector (best) / raw env = {best / fig['raw env']:.1f}x")
    if args.peers:
        peer = fig["PointMaze_UMaze-v3"]
        if peer is None:
            print("peers: gymnasium_robotics is not installed; PointMaze_UMaze-v3 not timed")
        else:
            print(f"{'PointMaze_UMaze-v3 (gym.make)':<34}{peer:>14,.0f}")
            print(f"ratios: raw env / PointMaze = {fig['raw env'] / peer:.2f}x, gym.make env / "
                  f"PointMaze = {fig['gym.make env'] / peer:.2f}x, vector (best) / PointMaze = "
                  f"{best / peer:.1f}x")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(fig, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
