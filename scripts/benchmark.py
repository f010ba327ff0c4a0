"""``omni-nav benchmark``: steps/s and memory of the envs and of their batched components.

Measures, on the paper's maze with uniformly random actions (episodes reset when they end):

- the raw ``OmniNavEnv`` (and, alone, its two stages: the simulator's step and the localizer's
  update) and the ``gym.make`` env (with Gymnasium's default wrappers);
- the native vector env at each N of ``--sizes`` (env-steps/s = N * steps/s), and at the
  largest N with the sensor noise and slip off (no random draws: the ceiling of the pipeline);
- the components at the largest N: ray cast (N x 6 beams), the IR sensor model (ADC sums with
  noise, then distances), pair estimates + fusion (from expected readings), EKF predict + update;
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
from collections.abc import Callable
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


def _rate(fn: Callable[[], Any], seconds: float, min_calls: int = 3) -> tuple[float, int]:
    """Calls per second of ``fn`` over about ``seconds`` (after one warm-up call)."""
    fn()
    calls = 0
    t0 = time.perf_counter()
    while True:
        fn()
        calls += 1
        dt = time.perf_counter() - t0
        if dt >= seconds and calls >= min_calls:
            return calls / dt, calls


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

    rate, _ = _rate(step, seconds)
    return 64 * rate


def _vector_rate(venv: Any, seconds: float, seed: int) -> float:
    n = venv.num_envs
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (8, n, 3)).astype(np.float32)
    venv.reset(seed=seed)
    k = [0]

    def step() -> None:
        venv.step(actions[k[0] % 8])
        k[0] += 1

    rate, _ = _rate(step, seconds)
    return n * rate


def _single_breakdown(env: Any, seconds: float, seed: int) -> dict[str, float]:
    """Calls/s of the two stages of one raw-env step: ``plant.step`` and ``localizer.update``."""
    env.reset(seed=seed)
    refs = np.full(3, 0.05)
    frame = env.plant.step(refs)
    return {
        "plant.step (SimPlant, N=1)": _rate(lambda: env.plant.step(refs), seconds)[0],
        "localizer.update (filterpy EKF)": _rate(lambda: env.localizer.update(frame),
                                                 seconds)[0],
    }


def _components(world: Any, n: int, seconds: float, seed: int) -> dict[str, float]:
    """Robot-steps/s of each batched component at N robots (one call = N robots, one period)."""
    from omni_env.ir_sensor import adc_sums, adc_to_distance, distance_variance
    from omni_env.localization import (
        LocalizerModel,
        ekf_predict,
        ekf_update,
        expected_readings,
        fuse,
        odometry,
        pair_estimates,
        process_noise,
    )
    from omni_env.raycast import cast_rays, sensor_rays
    from omni_env.sim_plant import PlantParams, PlantState, plant_step_batch, reset_rows

    rng = np.random.default_rng(seed)
    robot = world.robot
    params = PlantParams.from_robot(robot)
    model = LocalizerModel.from_robot(robot)
    walls = world.walls
    # poses near the start with a little spread, all inside the free space of the maze
    pose = np.tile(world.start, (n, 1)) + rng.normal(0, [0.02, 0.02, 0.05], (n, 3))
    origins, angles = sensor_rays(pose, params.mounts)
    d_true, _ = cast_rays(origins, angles, walls)
    sums = adc_sums(d_true, params.ir, rng)
    ir = adc_to_distance(sums, params.ir)
    var_d = distance_variance(ir, params.ir, include_quantization=True)
    state = PlantState.zeros(n, params.n_sensors)
    reset_rows(state, slice(None), pose, walls, params)
    refs = rng.uniform(-0.3, 0.3, (n, 3))
    enc = rng.integers(-30, 30, (n, 3))
    x = pose.copy()
    P = np.tile(model.init_cov, (n, 1, 1))
    z = pose + rng.normal(0, 0.01, (n, 3))
    r = np.full((n, 3), 1e-4)

    def raycast() -> None:
        o, a = sensor_rays(pose, params.mounts)
        cast_rays(o, a, walls)

    def sensor() -> None:
        adc_to_distance(adc_sums(d_true, params.ir, rng), params.ir)

    def pairs() -> None:
        exp, ln = expected_readings(pose, model.mounts, walls)
        est = pair_estimates(ir, var_d, exp, ln, walls, model.geometry, model.gates)
        fuse(est.z, est.var, pose[:, 2])

    def ekf() -> None:
        delta, travel = odometry(enc, model)
        Q = process_noise(x, delta, travel, model.inv_wheel_matrix, model.noise)
        xp, Pp = ekf_predict(x, P, delta, Q)
        ekf_update(xp, Pp, z, r)

    def plant() -> None:
        plant_step_batch(state, refs, walls, params, slip_rng=None, sensor_rng=rng)
        reset_rows(state, slice(None), pose, walls, params)

    out = {}
    for name, fn in (("ray cast", raycast), ("sensor model", sensor),
                     ("pair estimates + fusion", pairs), ("EKF predict + update", ekf),
                     ("plant step (all physics)", plant)):
        out[name] = n * _rate(fn, seconds)[0]
    return out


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
    import numba

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "numba_threads": numba.get_num_threads(),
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
    jobs += ["vector noise off", "components", "memory"] + (["peers"] if args.peers else [])
    fig: dict[str, Any] = {"machine": _machine(), "command": "omni-nav benchmark "
                           + " ".join(argv if argv is not None else sys.argv[1:])}
    with tqdm(total=len(jobs), desc="benchmark", file=sys.stderr, leave=False) as bar:
        raw = OmniNavEnv(**kwargs)
        fig["raw env"] = _single_env_rate(raw, args.seconds, args.seed)
        fig["raw env stages"] = _single_breakdown(raw, args.seconds, args.seed)
        bar.update()
        fig["gym.make env"] = _single_env_rate(gym.make(env_id, **kwargs), args.seconds,
                                               args.seed)
        bar.update()
        fig["vector"] = {}
        for n in args.sizes:
            venv = gym.make_vec(env_id, num_envs=n, **kwargs)
            fig["vector"][n] = _vector_rate(venv, args.seconds, args.seed)
            venv.close()
            bar.update()
        venv = gym.make_vec(env_id, num_envs=n_big, sensor_noise=False, slip=False, **kwargs)
        fig["vector noise off"] = _vector_rate(venv, args.seconds, args.seed)
        venv.close()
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
    print(f"world: {world_path.name}, random actions, {args.seconds:g} s per figure")
    print(f"{'what':<34}{'steps/s':>14}")
    print(f"{'raw OmniNavEnv':<34}{fig['raw env']:>14,.0f}")
    for name, rate in fig["raw env stages"].items():
        print(f"  {name:<32}{rate:>14,.0f}")
    print(f"{'gym.make env':<34}{fig['gym.make env']:>14,.0f}")
    for n, rate in fig["vector"].items():
        print(f"{f'vector env N={n} (env-steps/s)':<34}{rate:>14,.0f}")
    print(f"{f'vector env N={n_big}, noise off':<34}{fig['vector noise off']:>14,.0f}")
    print(f"components at N={n_big} (robot-steps/s):")
    for name, rate in fig["components"].items():
        print(f"  {name:<32}{rate:>14,.0f}")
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
