"""Domain randomization: presets, ranges files, and the draws of a true plant."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omni_env.errors import WorldFormatError
from omni_env.randomization import (
    PRESETS,
    Ranges,
    TrueRobot,
    load_ranges,
    resolve_ranges,
    sample_plant,
)
from omni_env.robot import default_robot


def test_no_ranges_is_the_robot_file_exactly():
    robot = default_robot()
    plant = sample_plant(robot, None, np.random.default_rng(0))
    assert plant == TrueRobot.from_robot(robot)
    assert plant.as_robot() == robot
    assert plant.wheel_radius == (0.04, 0.04, 0.04)
    assert plant.ir_latency == 0.0 and plant.cone_rays == 1


def test_ideal_preset_changes_nothing_but_slip():
    robot = dataclasses.replace(default_robot(), wheels=dataclasses.replace(
        default_robot().wheels, slip_std=0.05))
    plant = sample_plant(robot, PRESETS["ideal"], np.random.default_rng(3))
    assert plant.slip_std == 0.0
    assert plant.as_robot().sensors == robot.sensors
    assert plant.wheel_radius == (robot.wheels.radius,) * 3
    # "paper" keeps the file's slip and every other value
    assert sample_plant(robot, PRESETS["paper"], np.random.default_rng(3)).as_robot() == robot


def test_same_seed_same_plant_other_seed_other_plant():
    robot, ranges = default_robot(), PRESETS["realistic"]
    a = sample_plant(robot, ranges, np.random.default_rng(7))
    b = sample_plant(robot, ranges, np.random.default_rng(7))
    c = sample_plant(robot, ranges, np.random.default_rng(8))
    assert a == b and a != c


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), preset=st.sampled_from(sorted(PRESETS)))
def test_draws_stay_inside_their_ranges(seed, preset):
    robot, r = default_robot(), PRESETS[preset]
    p = sample_plant(robot, r, np.random.default_rng(seed))
    w = robot.wheels
    assert all(abs(x / w.radius - 1) <= r.radius_rel + 1e-12 for x in p.wheel_radius)
    assert all(abs(x / w.center_dist - 1) <= r.center_dist_rel + 1e-12 for x in p.center_dist)
    assert all(abs(a - b) <= math.radians(r.angle_deg) + 1e-12
               for a, b in zip(p.wheel_angles, w.angles))
    assert r.latency_min <= p.ir_latency <= r.latency_max
    for s, t in zip(robot.sensors, p.sensors):
        assert abs(t.x - s.x) <= r.mount_m + 1e-12 and abs(t.y - s.y) <= r.mount_m + 1e-12
        assert abs(t.k2 / s.k2 - 1) <= r.k2_rel + 1e-12
        assert 1 / r.var_scale_max - 1e-12 <= t.var_k / s.var_k <= r.var_scale_max + 1e-12
    info = p.as_info()
    assert info["sensor_mounts"].shape == (robot.n_sensors, 3)
    assert all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in info.values())


def test_realistic_draws_are_centred_and_spread_as_declared():
    robot, r = default_robot(), PRESETS["realistic"]
    rng = np.random.default_rng(11)
    radii = np.array([sample_plant(robot, r, rng).wheel_radius for _ in range(2000)]).ravel()
    rel = radii / robot.wheels.radius - 1
    assert abs(rel.mean()) < 3 * r.radius_rel / math.sqrt(3 * len(rel))
    # a uniform draw on +-a has std a / sqrt(3)
    assert rel.std() == pytest.approx(r.radius_rel / math.sqrt(3), rel=0.05)


def test_other_sensor_counts():
    robot = dataclasses.replace(default_robot(), sensors=default_robot().sensors[:1], pairs=())
    p = sample_plant(robot, PRESETS["harsh"], np.random.default_rng(0))
    assert len(p.sensors) == 1 and p.as_info()["k1"].shape == (1,)
    none = dataclasses.replace(default_robot(), sensors=(), pairs=())
    assert sample_plant(none, PRESETS["harsh"], np.random.default_rng(0)).sensors == ()


def test_ranges_file_starts_from_its_base(tmp_path):
    f = tmp_path / "r.xml"
    f.write_text('<randomization base="realistic">\n'
                 '  <wheels radius_rel="0.05" stall_on_contact="false"/>\n'
                 '  <ir cone_rays="5"/>\n'
                 '</randomization>\n')
    r = load_ranges(f)
    assert r == dataclasses.replace(PRESETS["realistic"], radius_rel=0.05,
                                    stall_on_contact=False, cone_rays=5)
    assert resolve_ranges(str(f)) == r


@pytest.mark.parametrize("body, line, what", [
    ('<randomization>\n  <wheels radius="0.1"/>\n</randomization>', 2, "radius"),
    ('<randomization base="nope"/>', 1, "expected one of"),
    ('<randomization>\n\n  <ir latency_min="0.05" latency_max="0.01"/>\n</randomization>', 1,
     "latency_min <= latency_max"),
    ('<randomization>\n  <wheels radius_rel="-1"/>\n</randomization>', 1, ">= 0"),
    ('<randomization>\n  <ir cone_rays="0"/>\n</randomization>', 2, "cone_rays"),
    ('<ranges/>', 1, "<randomization>"),
])
def test_bad_ranges_files_name_file_and_line(tmp_path, body, line, what):
    f = tmp_path / "bad.xml"
    f.write_text(body)
    with pytest.raises(WorldFormatError) as e:
        load_ranges(f)
    assert e.value.line == line and what in str(e.value) and str(f) in str(e.value)


def test_unknown_preset_is_one_clear_error():
    with pytest.raises(ValueError, match="realistic"):
        resolve_ranges("realstic")
    assert resolve_ranges(None) is None
    assert resolve_ranges("harsh") is PRESETS["harsh"]
    with pytest.raises(ValueError, match="cone_rays"):
        Ranges(cone_rays=0)
