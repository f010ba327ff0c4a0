"""Run logs: record an episode of the simulated env, reload it, survive a truncated file, and
replay it through a fresh localizer to the recorded estimates."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from omni_env.recorder import (
    KIND_RESET,
    KIND_STEP,
    MAGIC,
    LogWriter,
    RunRecorder,
    list_logs,
    load_log,
    record_dtype,
    robot_from_dict,
    robot_to_dict,
)
from omni_env.robot import default_robot

# the robot starts 0.37 m from the east wall with its front pair: inside the localizer's noise
# gate (~0.40 m), so the IR fixes, and with them the sensor constants, shape the estimates
ROOM = """<scene name="room">
  <obstacles>
    <cuboid><size x="1.24" y="0.02" z="0.15"/><pos x="0.6" y="-0.01" z="0.075"/></cuboid>
    <cuboid><size x="1.24" y="0.02" z="0.15"/><pos x="0.6" y="1.21" z="0.075"/></cuboid>
    <cuboid><size x="0.02" y="1.2" z="0.15"/><pos x="-0.01" y="0.6" z="0.075"/></cuboid>
    <cuboid><size x="0.02" y="1.2" z="0.15"/><pos x="1.21" y="0.6" z="0.075"/></cuboid>
  </obstacles>
  <robot><pos x="0.75" y="0.6"/><rot_deg z="0"/></robot>
  <route><waypoint x="1.05" y="1.05"/></route>
</scene>
"""
STEPS = 60


def actions(k: int) -> np.ndarray:
    """A gentle wandering in body mode: translate on a circle, turn a little."""
    return np.array([0.25 * np.cos(k / 12), 0.25 * np.sin(k / 12), 0.15 * np.sin(k / 9)])


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("world") / "room.xml"
    p.write_text(ROOM)
    return p


@pytest.fixture(scope="module")
def recorded(room, tmp_path_factory):
    """One episode of STEPS steps recorded, with what the env reported at each step."""
    from omni_env.env import OmniNavEnv

    out = tmp_path_factory.mktemp("logs")
    env = RunRecorder(OmniNavEnv(world=room, action_mode="body"), out, metadata={"who": "test"})
    _, info = env.reset(seed=11)
    infos, acts = [info], []
    for k in range(STEPS):
        a = actions(k)
        _, _, term, trunc, info = env.step(a)
        infos.append(info)
        acts.append(a)
        assert not (term or trunc)
    env.close()
    return env, infos, np.array(acts)


def test_dtype_is_packed_little_endian():
    dt = record_dtype(6)
    assert dt.itemsize == 4 + 8 * (2 + 2 + 3 + 6) + 8 * (6 + 3 + 3 + 3 + 6 + 3 + 9 + 1)
    assert all(dt[n].base.byteorder in "<|=" for n in dt.names)
    assert dt.fields["seq"][1] == 4  # no padding after the four byte flags


def test_robot_dict_round_trip():
    r = default_robot()
    r2 = dataclasses.replace(r, wheels=dataclasses.replace(r.wheels, radius=0.0412),
                             sensors=r.sensors[:4], pairs=((0, 1), (2, 3)), name="x")
    for robot in (r, r2):
        d = json.loads(json.dumps(robot_to_dict(robot)))
        assert robot_from_dict(d) == robot


def test_episode_reloads_with_everything(recorded):
    env, infos, acts = recorded
    assert len(env.paths) == 1 and env.paths[0].name == "episode_0000.omnilog"
    log = load_log(env.paths[0])
    assert len(log) == STEPS + 1 and log.truncated_bytes == 0
    assert log.kind[0] == KIND_RESET and np.all(log.kind[1:] == KIND_STEP)
    u = env.unwrapped
    h = log.header
    assert h["seed"] == 11 and h["world"]["name"] == "room" and h["user"] == {"who": "test"}
    assert h["package"]["name"] == "omni-nav" and h["package"]["version"]
    assert h["action_mode"] == "body" and h["n_sensors"] == 6
    assert log.robot == u.robot
    np.testing.assert_array_equal(log.walls.lines, u.world.walls.lines)
    np.testing.assert_array_equal(log.walls.visible_from_low, u.world.walls.visible_from_low)
    for i, info in enumerate(infos):
        np.testing.assert_array_equal(log.pose[i], info["pose_estimate"])
        np.testing.assert_array_equal(log.cov[i], info["pose_cov"])
        np.testing.assert_array_equal(log.true_pose[i], info["true_pose"])
        np.testing.assert_array_equal(log.ir[i], info["ir_measured"])
        np.testing.assert_array_equal(log.ir_true[i], info["ir_true"])
    # the last frame, field by field
    f = u.last_frame
    assert log.t[-1] == f.t and log.seq[-1] == f.seq and log.flags[-1] == f.flags
    np.testing.assert_array_equal(log.encoders[-1], f.encoders)
    np.testing.assert_array_equal(log.ir_adc[-1], f.ir_adc)
    assert np.all(log.ir_adc[1:] > 0) and np.any(log.encoders[1:] != 0)
    # the command: actions as given, wheel references as the env scales them
    from omni_env.env import action_to_wheels

    np.testing.assert_array_equal(log.action[1:], acts)
    np.testing.assert_allclose(log.wheel_refs[1:], action_to_wheels(acts, "body", u.robot),
                               rtol=0, atol=1e-15)
    assert np.all(np.isnan(log.action[0])) and np.all(np.isfinite(log.reward[1:]))
    assert np.diff(log.t).min() == pytest.approx(u.robot.period)
    frame = log.frame(5)
    np.testing.assert_array_equal(frame.true_pose, log.true_pose[5])
    assert len(log.frames()) == STEPS


def test_replay_reproduces_the_estimates(recorded):
    from scripts.replay import replay

    env, _, _ = recorded
    log = load_log(env.paths[0])
    res = replay(log)
    np.testing.assert_allclose(res.pose, log.pose[1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.cov, log.cov[1:], rtol=0, atol=1e-9)
    # the IR distances re-derived from the raw ADC sums are the recorded ones
    same = replay(log, robot=log.robot, ir_from_adc=True)
    np.testing.assert_allclose(same.pose, log.pose[1:], rtol=0, atol=1e-9)
    # other sensor constants change the distances and so the estimates
    other = dataclasses.replace(log.robot, sensors=tuple(
        dataclasses.replace(s, k1=s.k1 * 1.05) for s in log.robot.sensors))
    moved = replay(log, robot=other)
    assert np.max(np.abs(moved.pose - log.pose[1:])) > 1e-4


def test_flushed_every_25_steps_while_running(room, tmp_path):
    """A crash loses at most the unflushed records: the file is readable mid-episode."""
    from omni_env.env import OmniNavEnv

    env = RunRecorder(OmniNavEnv(world=room, action_mode="body"), tmp_path, flush_every=25)
    env.reset(seed=1)
    assert len(load_log(env.paths[0])) == 1  # header and reset record are out at once
    for k in range(30):
        env.step(actions(k))
    mid = load_log(env.paths[0])
    assert 26 <= len(mid) <= 31 and mid.truncated_bytes == 0
    # a second episode goes to the next file; closing flushes the first completely
    env.reset(seed=2)
    assert len(load_log(env.paths[0])) == 31
    env.step(actions(0))
    env.close()
    assert [p.name for p in list_logs(tmp_path)] == ["episode_0000.omnilog", "episode_0001.omnilog"]
    assert len(load_log(env.paths[1])) == 2
    # an existing log is never overwritten: a new recorder continues the numbering
    env2 = RunRecorder(OmniNavEnv(world=room, action_mode="body"), tmp_path)
    env2.reset(seed=3)
    env2.close()
    assert env2.paths[0].name == "episode_0002.omnilog"
    with pytest.raises(ValueError, match="3 logs"):
        load_log(tmp_path)


def test_truncated_file_is_tolerated(recorded, tmp_path):
    env, _, _ = recorded
    full = load_log(env.paths[0])
    size = full.header["record_size"]
    raw = env.paths[0].read_bytes()
    cut = tmp_path / "cut.omnilog"
    cut.write_bytes(raw[: len(raw) - size // 3])  # killed in the middle of the last record
    log = load_log(cut)
    assert len(log) == len(full) - 1 and log.truncated_bytes == size - size // 3
    np.testing.assert_array_equal(log.pose, full.pose[:-1])
    np.testing.assert_array_equal(log.ir_adc, full.ir_adc[:-1])
    body_start = len(raw) - len(full) * size
    cut.write_bytes(raw[:body_start])  # header only
    assert len(load_log(cut)) == 0
    cut.write_bytes(raw[: body_start - 5])  # header incomplete
    with pytest.raises(ValueError, match="header incomplete"):
        load_log(cut)
    cut.write_bytes(b"PK\x03\x04 not a log")
    with pytest.raises(ValueError, match="not an omnilog"):
        load_log(cut)


def test_log_writer_alone(tmp_path):
    """The low-level writer: blank records are NaN / 0, records land in order."""
    w = LogWriter(tmp_path / "a.omnilog", {"robot": robot_to_dict(default_robot())}, 6,
                  flush_every=4)
    for k in range(10):
        r = w.blank()
        assert np.isnan(r["pose"]).all() and r["seq"] == 0
        r["kind"], r["seq"], r["t"] = KIND_STEP, k, 0.04 * k
        w.append(r)
    w.close()
    log = load_log(tmp_path / "a.omnilog")
    assert log.seq.tolist() == list(range(10)) and log.walls is None
    assert (tmp_path / "a.omnilog").read_bytes().startswith(MAGIC)
    with pytest.raises(FileExistsError):
        LogWriter(tmp_path / "a.omnilog", {}, 6)


def test_replay_command(recorded, tmp_path):
    from scripts import replay as replay_cmd

    env, _, _ = recorded
    out = tmp_path / "replay"
    assert replay_cmd.main([str(env.paths[0]), "-o", str(out), "--fit-odometry"]) == 0
    summary = json.loads((out / "replay.json").read_text())[0]
    assert summary["steps"] == STEPS
    assert summary["max_abs_diff_vs_recorded"]["pose"] <= 1e-9
    # the env's fused EKF equals filterpy's to rounding, not bit for bit (tests/test_core.py)
    assert summary["rmse_replayed"] == pytest.approx(summary["rmse_recorded"], rel=1e-12)
    assert summary["rmse_replayed"]["position"] < 0.05  # [m]
    assert (out / "episode_0000_errors.png").stat().st_size > 10_000
    assert "odometry_fit" in summary
    assert replay_cmd.main([str(tmp_path / "nothing_here.omnilog")]) == 2


def test_records_the_hardware_env_on_the_robot_emulator(room, tmp_path):
    """The same wrapper on ``HardwareEnv`` (serial plant, emulator on a pty, no vision): raw
    frames are logged, ground truth is absent (NaN, not the estimate), replay reproduces."""
    import threading

    from omni_env.hardware_env import HardwareEnv
    from omni_env.world_xml import load_world
    from scripts.replay import replay
    from scripts.robot_emulator import make_emulator

    world = load_world(room)
    emu = make_emulator(world, seed=8)
    thread = threading.Thread(target=emu.run, kwargs={"duration": 30.0}, daemon=True)
    thread.start()
    try:
        env = RunRecorder(HardwareEnv(emu.device, world=world, action_mode="body",
                                      preflight=False, verbose=False), tmp_path)
        env.reset(options={"pose": world.start})
        for k in range(20):
            env.step(actions(k))
        env.close()
    finally:
        emu.stop()
        thread.join(5)
        emu.close()
    log = load_log(env.paths[0])
    assert len(log) == 21 and log.header["env_class"].endswith("HardwareEnv")
    assert np.all(np.isnan(log.true_pose)) and not log.has_truth.any()
    assert np.all(np.isnan(log.ir_true))
    assert np.all(log.ir_adc[1:] > 0) and np.any(log.encoders[1:] != 0)
    res = replay(log)
    np.testing.assert_allclose(res.pose, log.pose[1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.cov, log.cov[1:], rtol=0, atol=1e-9)
