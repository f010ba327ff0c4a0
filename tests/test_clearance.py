"""The body's clearance to the walls, computed by the engine, and the ``clear`` reward term.

The engine's clearance (``engine.geometry._clearance`` in the plant row and the reset kernel)
is held equal to the model tier's reference ``model.geometry.circle_clearance`` minus the body
radius, and both to a point-to-segment distance written here by projection (no code shared),
on random poses in random mazes, per env of a ``WallBatch``, for robots with 0 to 8 sensors, in
the core and in both envs' ``info["clearance"]``. The ``clear`` term is checked against hand
values and, in the vector env, against its formula on the info's clearance.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import omni_env  # noqa: F401  (registers the ids)
from omni_env.engine.core import SimCore
from omni_env.env import task_route
from omni_env.maze import generate_maze
from omni_env.model import task as tk
from omni_env.model.geometry import WallBatch, circle_clearance
from omni_env.wallmap import HORIZONTAL
from tests.test_core import SENSOR_ROBOTS


def projected_clearance(point: np.ndarray, walls) -> float:
    """Distance [m] from ``point`` to the nearest wall segment, by projecting it onto each
    segment's end points a, b: ``|p - (a + clip(t, 0, 1) (b - a))|``."""
    best = np.inf
    for kind, c, lo, hi in np.asarray(walls.lines):
        a, b = ((lo, c), (hi, c)) if kind == HORIZONTAL else ((c, lo), (c, hi))
        a, b = np.array(a), np.array(b)
        ab = b - a
        t = np.clip(np.dot(point - a, ab) / max(np.dot(ab, ab), 1e-300), 0.0, 1.0)
        best = min(best, float(np.hypot(*(point - (a + t * ab)))))
    return best


def _mazes(seed: int, n: int) -> list:
    rng = np.random.default_rng(seed)
    return [generate_maze(rng, int(rng.integers(2, 6)), int(rng.integers(2, 6)),
                          loops=float(rng.uniform(0, 0.2))) for _ in range(n)]


def _random_poses(rng, worlds) -> np.ndarray:
    """One pose per world, uniform over its walls' bounding box (some inside a wall)."""
    out = []
    for w in worlds:
        lines = np.asarray(w.walls.lines)
        lo, hi = lines[:, 2].min() - 0.05, lines[:, 3].max() + 0.05
        out.append([*rng.uniform(lo, hi, 2), rng.uniform(-np.pi, np.pi)])
    return np.array(out)


@pytest.mark.parametrize("n_sensors", sorted(SENSOR_ROBOTS))
def test_engine_clearance_equals_the_references_on_random_poses(n_sensors):
    """Reset at random poses (the reset kernel's value) and after random periods (the plant
    row's), each robot in its own random maze: the engine equals circle_clearance - radius to
    1e-12 and the projected distance - radius to 1e-9."""
    robot = SENSOR_ROBOTS[n_sensors]
    worlds = _mazes(n_sensors, 12)
    n = len(worlds)
    core = SimCore(n, robot, tk.TaskParams(terminate_on_collision=False), "body",
                   sensor_noise=False, slip=False)
    batch = WallBatch.stack([w.walls for w in worlds])
    core.set_walls(batch)
    core.set_routes(np.arange(n), [task_route(w) for w in worlds])
    rng = np.random.default_rng(100 + n_sensors)
    radius = robot.body_radius
    overlaps = 0
    for _ in range(6):
        core.reset_rows(np.arange(n), _random_poses(rng, worlds), None)
        for k in range(4):
            if k:
                core.step(rng.uniform(-1, 1, (n, 3)), None, None)
            want = circle_clearance(core.pose[:, :2], batch) - radius
            overlaps += int(np.sum(core.clearance < 0))
            np.testing.assert_allclose(core.clearance, want, rtol=0, atol=1e-12)
            for i, w in enumerate(worlds):
                assert core.clearance[i] == pytest.approx(
                    projected_clearance(core.pose[i, :2], w.walls) - radius, abs=1e-9)
    assert overlaps > 0  # some poses overlap a wall: negative clearances are checked too


def test_engine_clearance_without_walls_is_inf():
    from omni_env.wallmap import WallMap

    robot = SENSOR_ROBOTS[4]
    core = SimCore(2, robot, tk.TaskParams(), sensor_noise=False, slip=False)
    core.set_walls(WallMap.from_rows())
    core.set_routes(np.arange(2), [np.array([[1.0, 1.0]])] * 2)
    core.reset_rows(np.arange(2), np.zeros((2, 3)), None)
    core.step(np.ones((2, 3)) * 0.3, None, None)
    assert np.all(core.clearance == np.inf)


@pytest.mark.parametrize("n_sensors", [0, 4, 6, 8])
def test_both_envs_report_the_engines_clearance(n_sensors):
    """info["clearance"] (with randomize=) is the engine's: circle_clearance of the true pose
    minus the body radius, in the single env and the vector env of random mazes."""
    robot = None if n_sensors == 6 else SENSOR_ROBOTS[n_sensors]
    kw = {} if robot is None else {"robot": robot}
    env = gym.make("OmniEnv/RandomMaze-v0", randomize="realistic", max_episode_steps=60, **kw)
    u = env.unwrapped
    _, info = env.reset(seed=n_sensors)
    rng = np.random.default_rng(5)
    for _ in range(60):
        radius = u.robot.body_radius
        want = circle_clearance(info["true_pose"][:2], u.world.walls) - radius
        assert info["clearance"] == pytest.approx(float(want), abs=1e-12)
        _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 3))
        if term or trunc:
            _, info = env.reset()
    env.close()
    venv = gym.make_vec("OmniEnv/RandomMaze-v0", num_envs=3, randomize="realistic",
                        max_episode_steps=40, vectorization_mode="vector_entry_point", **kw)
    v = venv.unwrapped
    _, info = venv.reset(seed=n_sensors)
    for _ in range(80):  # through autoresets into new mazes
        want = circle_clearance(info["true_pose"][:, :2], v.core.walls) - v.robot.body_radius
        np.testing.assert_allclose(info["clearance"], want, rtol=0, atol=1e-12)
        _, _, _, _, info = venv.step(rng.uniform(-1, 1, (3, 3)))
    venv.close()


def test_clearance_penalty_by_hand():
    """clip(1 - c / margin, 0, 1)^2 with margin 4 cm; NaN (unknown) and inf (no walls) give
    nothing, an overlap counts as contact."""
    c = np.array([0.02, 0.03, 0.04, 0.05, 0.0, -0.001, np.inf, np.nan])
    np.testing.assert_array_equal(tk.clearance_penalty(c, 0.04),
                                  [0.25, 0.0625, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0])
    p = tk.TaskParams(w_clear=-0.1)  # clear_margin 0.04 m
    terms, reward = tk.reward_terms(np.zeros(3), np.zeros(3, bool), np.zeros(3, bool), p,
                                    clearance=np.array([0.01, 0.04, 0.1]))
    np.testing.assert_allclose(terms["clear"], [-0.1 * 0.75**2, 0.0, 0.0])
    np.testing.assert_allclose(reward, terms["time"] + terms["clear"])
    with pytest.raises(ValueError, match="clear_margin"):
        tk.TaskParams(clear_margin=0.0)


def vector_steps(task: tk.TaskParams, randomize: str, keys: tuple[str, ...]) -> list[tuple]:
    """150 seeded random steps of a 4-env ``RandomMaze-v0`` vector env on ``task``: per step
    ``(obs, reward, terminated, truncated, *info[k] for k in keys, weighted reward terms)``."""
    venv = gym.make_vec("OmniEnv/RandomMaze-v0", num_envs=4, randomize=randomize, task=task,
                        max_episode_steps=100, vectorization_mode="vector_entry_point")
    venv.reset(seed=3)
    rng = np.random.default_rng(8)
    out = []
    for _ in range(150):
        obs, reward, term, trunc, info = venv.step(rng.uniform(-1, 1, (4, 3)))
        out.append((obs, reward, term, trunc, *(info[k] for k in keys),
                    {k: v for k, v in info["reward_terms"].items() if not k.startswith("_")}))
    venv.close()
    return out


def test_clear_term_in_the_vector_env():
    """Weight 0 (the default) leaves every reward as it was (the same numbers with or without
    a margin, the term reported as 0); a weight adds exactly w_clear * clearance_penalty of the
    info's clearance to the reward and changes nothing else."""
    def run(task):
        return vector_steps(task, "ideal", ("clearance",))

    base = run(tk.TaskParams())
    other_margin = run(tk.TaskParams(clear_margin=0.1))
    weighted = run(tk.TaskParams(w_clear=-0.5, clear_margin=0.1))
    near = 0
    for (o0, r0, t0, tr0, c0, k0), (o1, r1, _, _, _, k1), (o2, r2, t2, tr2, c2, k2) in zip(
            base, other_margin, weighted):
        np.testing.assert_array_equal(r0, r1)
        np.testing.assert_array_equal(r0, sum(k0[k] for k in tk.TERMS if k != "clear"))
        assert np.all(k0["clear"] == 0.0) and np.all(k1["clear"] == 0.0)
        # the same motion (the term only changes the reward), the reward moved by the term
        np.testing.assert_array_equal(o0, o2)
        np.testing.assert_array_equal(c0, c2)
        np.testing.assert_array_equal(t0 | tr0, t2 | tr2)
        started = (k0["time"] != 0.0)  # an env that reset this step has reward 0
        want = np.where(started, -0.5 * np.clip(1 - c0 / 0.1, 0, 1) ** 2, 0.0)
        np.testing.assert_allclose(k2["clear"], want, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(r2, r0 + k2["clear"], rtol=0, atol=1e-12)
        near += int(np.sum(k2["clear"] < 0))
    assert near > 0  # the robots came within the margin: the term was exercised


def test_clearance_on_the_threaded_path():
    """From PARALLEL_MIN_ROBOTS robots the step runs in chunks on threads (and the info is
    gathered per chunk): the clearance still equals the reference for every robot."""
    from omni_env.engine.core import PARALLEL_MIN_ROBOTS

    n = PARALLEL_MIN_ROBOTS + 44
    venv = gym.make_vec("OmniEnv/RandomMaze-v0", num_envs=n, randomize="ideal",
                        vectorization_mode="vector_entry_point")
    v = venv.unwrapped
    _, info = venv.reset(seed=1)
    rng = np.random.default_rng(2)
    for _ in range(5):
        _, _, _, _, info = venv.step(rng.uniform(-1, 1, (n, 3)))
        want = circle_clearance(info["true_pose"][:, :2], v.core.walls) - v.robot.body_radius
        np.testing.assert_allclose(info["clearance"], want, rtol=0, atol=1e-12)
    venv.close()
