"""The pygame renderer: frame shape, what is drawn where, headless human mode, lazy pygame."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import WORLDS

from omni_env.env import OmniNavEnv
from omni_env.render import RENDER_SIZE, Renderer, RenderState, covariance_ellipse
from omni_env.world_xml import load_world

PAPER = WORLDS / "paper_maze.xml"


def _state(pose, ir, cov=None, est=None, route=((1.0, 0.3),), index=0):
    pose = np.asarray(pose, dtype=float)
    return RenderState(
        true_pose=pose, est_pose=pose if est is None else np.asarray(est, float),
        cov=np.diag([1e-4, 1e-4, 1e-4]) if cov is None else np.asarray(cov, float),
        ir_measured=np.asarray(ir, float), route=np.asarray(route, float),
        waypoint_index=index,
    )


def test_covariance_ellipse_is_the_2_sigma_contour():
    cov = np.array([[0.04, 0.01], [0.01, 0.02]])
    pts = covariance_ellipse(np.array([1.0, 2.0]), cov)
    d = pts - [1.0, 2.0]
    m = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
    np.testing.assert_allclose(m, 4.0, rtol=1e-9)  # Mahalanobis distance 2


def test_frame_shape_and_content():
    world = load_world(PAPER)
    r = Renderer("rgb_array")
    frame = r.draw(world, _state([1.0, 0.3, 0.0], [0.5] * 6))
    assert frame.shape == (RENDER_SIZE[1], RENDER_SIZE[0], 3) and frame.dtype == np.uint8
    # a block's interior is drawn in the block grey: the island centre (1.0, 0.8)
    px, py = r.to_px(np.array([1.0, 0.8])).astype(int)
    assert tuple(frame[py, px]) == (150, 150, 150)
    # free floor is background
    px, py = r.to_px(np.array([1.6, 1.3])).astype(int)
    assert tuple(frame[py, px]) == (250, 250, 250)


def _colour_count(frame, rgb):
    return int(np.all(frame == np.array(rgb, np.uint8), axis=-1).sum())


def test_beams_coloured_by_validity():
    world = load_world(PAPER)
    r = Renderer("rgb_array")
    valid = r.draw(world, _state([1.0, 0.3, 0.0], [0.5] * 6))
    invalid = r.draw(world, _state([1.0, 0.3, 0.0], [np.nan] * 6))
    green, red = (40, 200, 80), (230, 50, 50)
    assert _colour_count(valid, green) > 50 and _colour_count(valid, red) == 0
    assert _colour_count(invalid, red) > 50 and _colour_count(invalid, green) == 0


def test_the_ellipse_grows_with_the_covariance():
    world = load_world(PAPER)
    r = Renderer("rgb_array")
    blue = (30, 80, 220)
    small = r.draw(world, _state([1.0, 0.3, 0.0], [0.5] * 6, cov=np.diag([1e-4, 1e-4, 1e-4])))
    big = r.draw(world, _state([1.0, 0.3, 0.0], [0.5] * 6, cov=np.diag([1e-2, 1e-2, 1e-4])))
    assert _colour_count(big, blue) > 3 * _colour_count(small, blue)


def test_env_trails_and_human_mode_headless():
    env = OmniNavEnv(world=str(PAPER), render_mode="human")
    env.reset(seed=0)
    for _ in range(5):
        assert env.step(np.array([0.3, -0.3, 0.0], np.float32))[0] is not None
    assert len(env._trail_true) == 6 and env.render() is None
    assert env._renderer.window.get_size() == RENDER_SIZE
    env.close()
    rgb = OmniNavEnv(world=str(PAPER), render_mode="rgb_array")
    rgb.reset(seed=0)
    a = rgb.render()
    for _ in range(20):
        rgb.step(np.array([0.5, -0.5, 0.0], np.float32))
    b = rgb.render()
    assert a.shape == b.shape and not np.array_equal(a, b)  # the robot moved, trails drawn
    assert _colour_count(b, (20, 140, 40)) > 0  # the true trail


def test_bad_render_mode_and_render_without_mode():
    with pytest.raises(ValueError):
        OmniNavEnv(world=str(PAPER), render_mode="ascii")
    with pytest.raises(ValueError):
        Renderer("ascii")
    env = OmniNavEnv(world=str(PAPER))
    env.reset(seed=0)
    with pytest.warns(UserWarning):
        assert env.render() is None


def test_missing_pygame_raises_dependency_not_installed():
    code = (
        "import sys; sys.modules['pygame'] = None\n"  # makes `import pygame` fail
        "from gymnasium.error import DependencyNotInstalled\n"
        "from omni_env.render import Renderer\n"
        "try:\n    Renderer('rgb_array')\nexcept DependencyNotInstalled as e:\n"
        "    print('ok', e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.startswith("ok") and "pygame" in out


def test_heading_line_points_along_theta():
    world = load_world(PAPER)
    r = Renderer("rgb_array")
    up = r.draw(world, _state([1.6, 1.1, math.pi / 2], [np.nan] * 6, route=()))
    # the heading line ends at the body radius straight above the centre
    px, py = r.to_px(np.array([1.6, 1.1 + 0.06])).astype(int)
    assert tuple(up[py, px]) != (250, 250, 250)
    px, py = r.to_px(np.array([1.6, 1.1 - 0.06])).astype(int)
    assert tuple(up[py, px]) == (250, 250, 250)
