"""Hardware-v0 with robots of other IR sensor counts, against the robot emulator on a real pty.

The serial telemetry frame carries six ADC channels (the ATmega8's): sensor i is channel i, so
robots of 0 to 6 sensors run unchanged; a robot with more is refused with a clear error.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from baselines.waypoint import WaypointNavigator
from omni_env.plants.serial_plant import SerialPlant
from omni_env.protocol import serial_link as sl
from omni_env.robot import default_sensors
from omni_env.world_xml import load_world
from scripts.robot_emulator import RobotFirmware
from tests.test_hardware import LENIENT, ROOM, SLACK, Running, drive, free_udp_port


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    p = tmp_path_factory.mktemp("worlds") / "room.xml"
    p.write_text(ROOM)
    return load_world(p)


def _robot(world, sensors: tuple, pairs: tuple):
    return dataclasses.replace(world.robot, sensors=sensors, pairs=pairs)


@pytest.mark.parametrize("picked, pairs", [
    ((), ()),  # odometry only
    ((2,), ()),  # one sensor, facing a wall from the start (the pre-flight wants a reading)
    ((0, 1, 2, 3), ((0, 1), (2, 3))),
])
def test_hardware_env_runs_robots_with_other_sensor_counts(world, picked, pairs):
    from omni_env.hardware_env import HardwareEnv

    count = len(picked)
    robot = _robot(world, tuple(default_sensors()[i] for i in picked), pairs)
    w = dataclasses.replace(world, robot=robot)
    vp = free_udp_port()
    with Running(w, vision_port=vp, seed=3) as emu:
        env = HardwareEnv(emu.device, vp, w, preflight_limits=LENIENT, timeout=SLACK,
                          max_age=SLACK)
        try:
            assert env.observation_space.shape == (11 + count,)
            obs, info = env.reset(seed=0)
            assert obs.shape == (11 + count,) and info["ir_measured"].shape == (count,)
            terminated, truncated, info = drive(env, WaypointNavigator(robot))
        finally:
            env.close()
    assert terminated and not truncated and info["waypoint_index"] == 2, info.get("reason")
    assert np.all(np.isfinite(info["pose_estimate"]))


def test_more_sensors_than_adc_channels_is_a_clear_error(world):
    eight = tuple(default_sensors()) + tuple(default_sensors()[:2])
    robot = _robot(world, eight, ((0, 1), (2, 3), (4, 5), (6, 7)))
    assert robot.n_sensors > sl.ADC_CHANNELS
    with pytest.raises(ValueError, match="6 ADC channels"):
        SerialPlant("/dev/null-not-opened", robot)
    with pytest.raises(ValueError, match="6 ADC channels"):
        RobotFirmware(dataclasses.replace(world, robot=robot), np.random.default_rng(0))
