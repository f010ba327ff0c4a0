"""Validation of what users hand to the envs (issue 17, "small ones"): action kinds, reset poses,
reset masks, and a rejected RandomMaze reset leaving ``env.world`` alone."""

from __future__ import annotations

import numpy as np
import pytest

from omni_env.env import OmniNavEnv, RandomMazeEnv
from omni_env.vector_env import OmniNavVectorEnv


@pytest.fixture(scope="module")
def env():
    e = OmniNavEnv()
    e.reset(seed=0)
    yield e
    e.close()


@pytest.mark.parametrize("action", [
    np.array([1 + 1j, 0, 0]),
    np.array([True, False, True]),
    [True, 0.5, 0.0],
    ["0.5", "0", "0"],
    np.array(["0.5", "0", "0"]),
    [0.1j, 0.0, 0.0],
    np.array([0.1, 0.2, 0.3], dtype=object),
])
def test_non_real_actions_are_refused(env, action):
    with pytest.raises(TypeError, match="real numbers"):
        env.step(action)


def test_real_actions_of_any_numeric_dtype_pass(env):
    for a in ([0.1, 0.0, -0.1], np.array([1, 0, -1]), np.float32([0.2, 0.2, 0.2])):
        env.step(a)
    with pytest.raises(ValueError, match="shape"):
        env.step([0.1, 0.2])


@pytest.mark.parametrize(("pose", "fragment"), [
    ((1e6, 0.5, 0.0), "outside the arena"),
    ((np.nan, 0.5, 0.0), "finite"),
    ((0.0, 0.0, 0.0), "from a wall"),  # the corner block
])
def test_bad_reset_poses_are_refused(env, pose, fragment):
    with pytest.raises(ValueError, match=fragment):
        env.reset(options={"pose": pose})


def test_reset_pose_inside_a_wall_is_refused(env):
    b = env.world.blocks[len(env.world.blocks) // 2]
    with pytest.raises(ValueError, match="from a wall"):
        env.reset(options={"pose": (b.cx, b.cy, 0.0)})
    env.reset(options={"pose": env.world.start})  # a good one still works


def test_rejected_random_maze_reset_keeps_the_world():
    e = RandomMazeEnv()
    try:
        e.reset(seed=1)
        before = e.world
        with pytest.raises(ValueError, match="outside the arena"):
            e.reset(options={"pose": (1e6, 1e6, 0.0)})
        assert e.world is before
    finally:
        e.close()


def test_vector_reset_mask_length_and_dtype_are_checked():
    v = OmniNavVectorEnv(num_envs=4)
    try:
        v.reset(seed=0)
        with pytest.raises(ValueError, match=r"shape \(4,\) for 4 envs"):
            v.reset(options={"reset_mask": np.array([True, False, True])})
        with pytest.raises(TypeError, match="bool"):
            v.reset(options={"reset_mask": np.array([1, 0, 1, 0])})
        v.reset(options={"reset_mask": np.array([True, False, False, False])})
        with pytest.raises(TypeError, match="real numbers"):
            v.step(np.full((4, 3), 1j))
        with pytest.raises(ValueError, match="outside the arena"):
            v.reset(options={"pose": (1e6, 0.5, 0.0)})
    finally:
        v.close()
