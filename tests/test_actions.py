"""The action convention (omni_env.model.action): hand-computed eq. 13 values, the inverse, exact
conversion between modes, and the fused engine applying exactly the reference scaling."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import omni_env  # noqa: F401
from omni_env.model.action import (
    ACTION_MODES,
    DEFAULT_ACTION_MODE,
    action_scale,
    action_space,
    action_to_wheels,
    check_action_mode,
    convert_action,
    converts_exactly,
    wheels_to_action,
)
from omni_env.robot import default_robot

ROBOT = default_robot()
W = ROBOT.wheels
S60 = math.sin(math.radians(60.0))
actions = arrays(np.float64, 3, elements=st.floats(-1.0, 1.0))


def test_the_modes_and_the_space():
    assert ACTION_MODES == ("wheels", "body") and DEFAULT_ACTION_MODE == "wheels"
    space = action_space()
    assert space.shape == (3,) and space.dtype == np.float32
    assert np.all(space.low == -1.0) and np.all(space.high == 1.0)
    np.testing.assert_array_equal(action_scale("wheels", ROBOT), [W.max_speed] * 3)
    np.testing.assert_array_equal(action_scale("body", ROBOT),
                                  [W.max_speed, W.max_speed, W.max_speed / W.center_dist])
    for bad in ("torque", "", None):
        with pytest.raises(ValueError, match="action_mode must be one of"):
            check_action_mode(bad)


def test_wheels_mode_is_rim_speed_over_max_speed():
    a = np.array([0.5, -1.0, 0.25])
    np.testing.assert_array_equal(action_to_wheels(a, "wheels", ROBOT), a * W.max_speed)


def test_body_mode_is_eq13_by_hand():
    # SimTwo's Omni3 wheels b = (-60, 60, 180) deg; eq. 13 at theta = 0:
    # V_i = -sin(b_i) vx + cos(b_i) vy + L w
    assert np.allclose(np.degrees(W.angles_array), [-60.0, 60.0, 180.0])
    v = W.max_speed
    # forward at half speed: (sin 60, -sin 60, 0) * v / 2, no wheel at the limit
    np.testing.assert_allclose(action_to_wheels([0.5, 0.0, 0.0], "body", ROBOT),
                               [S60 * v / 2, -S60 * v / 2, 0.0], atol=1e-12)
    # full turn rate w = v / L: every rim at v
    np.testing.assert_allclose(action_to_wheels([0.0, 0.0, 1.0], "body", ROBOT), [v, v, v],
                               atol=1e-12)
    # (1, 1, 0): (sin 60 + cos 60, -sin 60 + cos 60, -1) v, the first wheel over the limit, so
    # all three scaled by one factor 1 / (sin 60 + 0.5)
    raw = np.array([S60 + 0.5, -S60 + 0.5, -1.0]) * v
    np.testing.assert_allclose(action_to_wheels([1.0, 1.0, 0.0], "body", ROBOT),
                               raw / (S60 + 0.5), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(a=actions)
def test_wheels_to_action_inverts_action_to_wheels(a):
    np.testing.assert_allclose(wheels_to_action(action_to_wheels(a, "wheels", ROBOT), "wheels",
                                                ROBOT), a, atol=1e-15)
    wheels = action_to_wheels(a, "body", ROBOT)
    back = wheels_to_action(wheels, "body", ROBOT)
    np.testing.assert_allclose(action_to_wheels(back, "body", ROBOT), wheels, atol=1e-12)
    if np.max(np.abs(wheels)) < W.max_speed * (1 - 1e-9):  # not scaled down: a itself
        np.testing.assert_allclose(back, a, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(a=actions)
def test_body_converts_exactly_to_wheels(a):
    assert converts_exactly("body", "wheels") and converts_exactly("body", "body")
    b = convert_action(a, "body", "wheels", ROBOT)
    assert np.all(np.abs(b) <= 1.0)
    np.testing.assert_allclose(action_to_wheels(b, "wheels", ROBOT),
                               action_to_wheels(a, "body", ROBOT), atol=1e-15)


def test_wheels_to_body_is_refused_because_some_wheel_actions_have_no_body_twin():
    assert not converts_exactly("wheels", "body")
    # wheels (1, -1, 0) * v is a forward translation at v / sin 60 > v: outside the body box
    twin = wheels_to_action(action_to_wheels([1.0, -1.0, 0.0], "wheels", ROBOT), "body", ROBOT)
    np.testing.assert_allclose(twin, [1.0 / S60, 0.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="no exact 'body' equivalent"):
        convert_action(np.zeros(3), "wheels", "body", ROBOT)


@pytest.mark.parametrize("mode", ACTION_MODES)
def test_the_engine_applies_the_reference_scaling(mode):
    """The fused kernel's action stage against action_to_wheels, clipping included."""
    env = gym.make("OmniEnv/PaperMaze-v0", action_mode=mode)
    assert env.unwrapped.action_mode == mode
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(40):
        a = rng.uniform(-1.6, 1.6, 3)  # some out of range: the env clips
        env.step(a.astype(np.float32))
        expected = action_to_wheels(np.clip(a.astype(np.float32), -1.0, 1.0), mode, ROBOT)
        np.testing.assert_allclose(env.unwrapped.last_wheel_refs, expected, rtol=0, atol=1e-15)
    env.close()


def test_every_env_declares_its_mode():
    env = gym.make("OmniEnv/RandomMaze-v0")
    assert env.unwrapped.action_mode == DEFAULT_ACTION_MODE
    assert env.action_space == action_space()
    env.close()
    venv = gym.make_vec("OmniEnv/RandomMaze-v0", num_envs=2, action_mode="body")
    assert venv.unwrapped.action_mode == "body"
    assert venv.single_action_space == action_space()
    venv.close()
    with pytest.raises(ValueError, match="action_mode must be one of"):
        gym.make("OmniEnv/PaperMaze-v0", action_mode="torque")
