"""Hash every output of the simulated envs, to prove a refactor changed no number.

Runs seeded episodes of the single env (``OmniNavEnv``, ``RandomMazeEnv``) and the vector env
(``OmniNavVectorEnv``, ``RandomMazeVectorEnv``) in a grid of settings (noise on and off, wheel
and body actions, NEXT_STEP and SAME_STEP autoreset, one thread and the threaded path from
``PARALLEL_MIN_ROBOTS`` robots), plus the stand-alone ``SimPlant`` and ``Localizer``, and prints
one SHA-256 per setting over every observation, reward, flag and info array, bit for bit.

    python scripts/output_hashes.py            # print the hashes
    python scripts/output_hashes.py --check F  # compare with a file of earlier output

Run it on two versions (``PYTHONPATH=OTHER_TREE python scripts/output_hashes.py``) and diff.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np


def _feed(h: Any, value: Any) -> None:
    """Every number of ``value`` (arrays, scalars, dicts, lists) into the hash, with its type."""
    if isinstance(value, dict):
        for k in sorted(value):
            h.update(str(k).encode())
            _feed(h, value[k])
    elif isinstance(value, (list, tuple)):
        h.update(b"[%d" % len(value))
        for v in value:
            _feed(h, v)
    elif value is None:
        h.update(b"None")
    else:
        a = np.asarray(value)
        if a.dtype == object:
            for v in a.ravel():
                _feed(h, v)
            return
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())


def _single(env_id: str, steps: int, **kwargs: Any) -> Callable[[Any], None]:
    def run(h: Any) -> None:
        import gymnasium as gym

        import omni_env  # noqa: F401  (registers the ids)

        env = gym.make(env_id, **kwargs)
        rng = np.random.default_rng(7)
        _feed(h, env.reset(seed=3))
        for _ in range(steps):
            out = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
            _feed(h, out)
            if out[2] or out[3]:
                _feed(h, env.reset())
        env.close()

    return run


def _vector(env_id: str, n: int, steps: int, **kwargs: Any) -> Callable[[Any], None]:
    def run(h: Any) -> None:
        import gymnasium as gym

        import omni_env  # noqa: F401

        env = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                           **kwargs)
        rng = np.random.default_rng(11)
        _feed(h, env.reset(seed=5))
        for _ in range(steps):
            _feed(h, env.step(rng.uniform(-1, 1, (n, 3)).astype(np.float32)))
        env.close()

    return run


def _plant(h: Any) -> None:
    from omni_env import WORLDS_DIR
    from omni_env.sim_plant import SimPlant
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    plant = SimPlant(world, np.random.default_rng(1))
    rng = np.random.default_rng(2)
    _feed(h, vars(plant.reset()))
    for _ in range(150):
        _feed(h, vars(plant.step(rng.uniform(-0.5, 0.5, 3))))
        _feed(h, plant.pose)


def _localizer(h: Any) -> None:
    from omni_env import WORLDS_DIR
    from omni_env.localization import Localizer
    from omni_env.sim_plant import SimPlant
    from omni_env.world_xml import load_world

    world = load_world(WORLDS_DIR / "paper_maze.xml")
    plant = SimPlant(world, np.random.default_rng(4))
    loc = Localizer(world.walls, world.robot)
    frame = plant.reset()
    loc.reset(world.start)
    rng = np.random.default_rng(5)
    for _ in range(150):
        frame = plant.step(rng.uniform(-0.4, 0.4, 3))
        est = loc.update(frame)
        _feed(h, vars(est))


def cases() -> Iterator[tuple[str, Callable[[Any], None]]]:
    """(name, run) of every setting hashed."""
    paper = "OmniEnv/PaperMaze-v0"
    yield "single paper noise", _single(paper, 400)
    yield "single paper quiet", _single(paper, 400, sensor_noise=False, slip=False)
    yield "single paper body", _single(paper, 400, action_mode="body")
    yield "single paper no-terminate", _single(paper, 400, terminate_on_collision=False)
    yield "single random", _single("OmniEnv/RandomMaze-v0", 400)
    yield "vector paper N=8 next", _vector(paper, 8, 150)
    yield "vector paper N=8 same", _vector(paper, 8, 150, autoreset_mode="SameStep")
    yield "vector paper N=8 quiet", _vector(paper, 8, 150, sensor_noise=False, slip=False)
    yield "vector paper N=8 body", _vector(paper, 8, 150, action_mode="body")
    yield "vector paper N=300 threads", _vector(paper, 300, 60)
    yield "vector random N=6 next", _vector("OmniEnv/RandomMaze-v0", 6, 150)
    yield "vector random N=6 same", _vector("OmniEnv/RandomMaze-v0", 6, 150,
                                            autoreset_mode="SameStep")
    yield "vector random N=300 threads", _vector("OmniEnv/RandomMaze-v0", 300, 40)
    # randomization: every plant effect, the beam cones of three rays and of five
    yield "vector paper N=8 realistic", _vector(paper, 8, 150, randomize="realistic")
    yield "vector paper N=8 harsh", _vector(paper, 8, 150, randomize="harsh")
    yield "vector random N=300 realistic threads", _vector("OmniEnv/RandomMaze-v0", 300, 40,
                                                           randomize="realistic")
    yield "sim plant", _plant
    yield "localizer", _localizer


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", help="file with an earlier run's output to compare with")
    args = parser.parse_args(argv)
    lines = []
    for name, run in cases():
        h = hashlib.sha256()
        run(h)
        lines.append(f"{h.hexdigest()[:32]}  {name}")
        print(lines[-1], flush=True)
    if args.check:
        with open(args.check) as f:
            old = dict(line.split("  ", 1)[::-1] for line in f.read().splitlines() if line)
        diff = [ln for ln in lines if old.get(ln.split("  ", 1)[1]) != ln.split("  ", 1)[0]]
        print(f"{len(diff)} of {len(lines)} differ" + "".join(f"\n  {d}" for d in diff))
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
