"""The ATmega8 firmware in the loop: the real .elf in simavr (``make firmware``), real ptys.

Lockstep tests drive ``FirmwareRobot`` on the MCU's own clock (no wall-clock timing); the route
and the gate run in real time on a pseudo-terminal. The module builds the firmware first
(``make firmware``, which installs the Debian toolchain where it is missing) and skips, saying
why, where that fails.
"""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omni_env.protocol import serial_link as sl
from omni_env.world_xml import load_world
from tests.test_hardware import ROOM  # the test room the hardware tests drive

ROOT = Path(__file__).resolve().parents[1]
WORLDS = ROOT / "worlds"
CONFIG_H = ROOT / "firmware" / "config.h"
T = 0.04


@pytest.fixture(scope="module")
def elf() -> Path:
    """The firmware, (re)built by ``make firmware``; skips where the toolchain cannot be had."""
    try:
        out = subprocess.run(["make", "--no-print-directory", "firmware"], cwd=ROOT,
                             capture_output=True, text=True, timeout=900, check=False)
    except (OSError, subprocess.TimeoutExpired) as e:
        pytest.skip(f"cannot run `make firmware`: {e}")
    from omni_env.firmware_loop import DEFAULT_ELF, firmware_available

    if out.returncode != 0 or firmware_available() is not None:
        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
        pytest.skip(f"`make firmware` failed (gcc-avr/simavr not installable here?): {last}")
    return DEFAULT_ELF


@pytest.fixture(scope="module")
def maze():
    return load_world(WORLDS / "paper_maze.xml")


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    p = tmp_path_factory.mktemp("worlds") / "room.xml"
    p.write_text(ROOM)
    return load_world(p)


def robot_at(world, pose=(1.0, 1.0, 0.0), noise=False, **kw):
    from omni_env.firmware_loop import FirmwareRobot

    return FirmwareRobot(world, np.random.default_rng(0), np.array(pose), sensor_noise=noise,
                         keep_telemetry=True, **kw)


def command(seq, refs_mm_s, flags=sl.CMD_ENABLE) -> bytes:
    return sl.encode_frame(sl.CommandFrame(seq & 0xFFFF, tuple(refs_mm_s), flags))


def drive_for(robot, refs_mm_s, seconds, seq0=0, flags=sl.CMD_ENABLE) -> int:
    """Command ``refs_mm_s`` every 40 ms for ``seconds`` of robot time; returns the next seq."""
    seq = seq0
    for _ in range(round(seconds / T)):
        robot.receive(command(seq, refs_mm_s, flags))
        robot.advance(T)
        seq += 1
    return seq


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


# -- the firmware's constants against the robot file ----------------------------------------------
def test_config_h_matches_the_robot_file():
    """Every robot-derived constant of firmware/config.h, recomputed from omni3.xml."""
    from omni_env.robot_xml import load_robot

    defs = dict(re.findall(r"^#define (\w+) \(?(\d+)U?L?", CONFIG_H.read_text(), re.MULTILINE))
    c = {k: int(v) for k, v in defs.items()}
    rob = load_robot(WORLDS / "robots" / "omni3.xml")
    w = rob.wheels
    f_cpu, baud = c["F_CPU"], c["BAUD"]
    def baud_error(f: float, divisor: int) -> float:  # best UBRR for 8N1 at divisor 16 or 8
        ubrr = round(f / (divisor * baud)) - 1
        return f / (divisor * (ubrr + 1)) / baud - 1

    assert baud_error(f_cpu, 16) == 0.0  # 115200 baud exact at 7.3728 MHz (UBRR 3)
    assert min(abs(baud_error(8e6, d)) for d in (16, 8)) > 0.03  # 8 MHz: -3.5 % at best
    assert (5 * f_cpu) % 1000 == 0 and c["TICK_CYCLES"] == 512  # the drift-free ms clock
    assert c["PERIOD_MS"] == round(rob.period * 1000) and c["LOOP_MS"] == round(w.loop_dt * 1000)
    assert all(s.samples == c["PERIOD_MS"] // c["ADC_BURST_MS"] for s in rob.sensors)
    assert all(s.vref == 2.56 and s.adc_bits == 8 for s in rob.sensors)
    counts_per_tick = w.loop_dt / w.metres_per_count  # per m/s
    q8 = counts_per_tick / 1000 * 256  # Q8 counts per tick per mm/s
    assert abs(c["MM_S_TO_Q8_MUL"] / 2 ** c["MM_S_TO_Q8_SHIFT"] / q8 - 1) < 1e-4
    assert c["MAX_SPEED_MM_S"] == round(w.max_speed * 1000)
    assert c["ACCEL_STEP_MM_S"] == round(w.max_accel * w.loop_dt * 1000)
    k = w.free_rim_speed / 256 * counts_per_tick  # counts per tick per PWM count (duty u/256)
    kp = w.motor_time_constant / (k * w.motor_tau)  # pole-zero cancellation, tau_cl = tau
    ki = kp * w.loop_dt / w.motor_time_constant
    assert c["KP_Q8"] == round(kp * 256) and c["KI_Q8"] == round(ki * 256)
    d = math.exp(-w.loop_dt / w.motor_time_constant)  # the motor's decay over one tick
    assert c["FF_Q8"] == round(256 / k) and c["FF_ACC_Q8"] == round(256 * d / (1 - d))
    assert c["LAG_Q10"] == round(1024 * (1 - math.exp(-w.loop_dt / w.motor_tau)))
    # the watchdog: the protocol's timeout, and braked (0 V) from max_speed the motor's decay
    # brings the rims below the stop speed within the stop time, counting one check interval
    assert c["WATCHDOG_MS"] == round(sl.WATCHDOG_TIMEOUT * 1000)
    brake = w.motor_time_constant * math.log(w.max_speed / sl.WATCHDOG_STOP_SPEED)
    assert (c["WATCHDOG_MS"] + 1) / 1000 + brake < sl.WATCHDOG_STOP_TIME


# -- lockstep: the firmware on the MCU's clock ---------------------------------------------------
def test_telemetry_at_25_hz_with_a_drift_free_clock_and_little_jitter(elf, maze):
    robot = robot_at(maze)
    try:
        robot.advance(2.0)
        frames = robot.log.telemetry
        starts = np.array(robot.log.frame_starts)
        busy, stack = robot.log.busy_share, robot.log.stack_bytes
    finally:
        robot.close()
    assert len(frames) == 50 and robot.decoder_stats.errors == 0
    assert [f.seq for f in frames] == list(range(50))
    assert [f.t_ms for f in frames] == [40 * (k + 1) for k in range(50)]
    period = np.diff(starts)
    jitter = np.abs(period - T)
    print(f"\nframe period {period.mean() * 1e3:.6f} ms, jitter max {jitter.max() * 1e6:.1f} us, "
          f"CPU awake {busy:.1%}, stack peak {stack} B")
    assert abs(period.mean() - T) < 1e-6 and jitter.max() < 200e-6
    assert all(f.watchdog_tripped and not f.motors_enabled for f in frames)  # never commanded
    assert all(f.encoders == (0, 0, 0) for f in frames)
    assert busy < 0.5 and 0 < stack < 300  # SRAM: 1 KB, ~300 B static


def test_adc_channels_are_the_sensors_in_order_on_eq1_scale(elf, maze):
    """Noise-free voltages: each sum is 10 samples of round(255 v / 2.56), in sensor order."""
    from omni_env.model.ir_sensor import adc_sums

    robot = robot_at(maze, pose=(0.3, 0.42, 0.3))
    try:
        robot.advance(0.2)
        got = np.array(robot.log.telemetry[-1].adc)
        want = adc_sums(robot.ir_true[None], robot.params.ir, None)[0]
    finally:
        robot.close()
    assert len(set(want)) == 6  # six different readings: a swapped channel would show
    # simavr's 1 mV pins and 10-bit ADC before the 8-bit mapping: at most 1 count per sample
    assert np.all(np.abs(got - want) <= 10), (got, want)
    assert np.sum(np.abs(got - want)) <= 20


def test_encoder_signs_and_wheel_order_match_the_simulator(elf, maze):
    """One wheel at a time forward: its encoder counts up, the others stay, and the robot moves
    as the simulator moves it for the same wheel references."""
    from omni_env.sim_plant import SimPlant

    start = np.array([1.0, 1.0, 0.3])
    for i in range(3):
        refs = np.zeros(3, dtype=int)
        refs[i] = 200
        robot = robot_at(maze, pose=start)
        try:
            robot.advance(0.1)
            drive_for(robot, refs, 1.0)
            enc = np.sum([f.encoders for f in robot.log.telemetry], axis=0)
            moved = robot.pose - start
        finally:
            robot.close()
        sim = SimPlant(maze, np.random.default_rng(0), sensor_noise=False)
        sim.reset(start)
        sim_enc = np.sum([sim.step(refs / 1000.0).encoders for _ in range(25)], axis=0)
        sim_moved = sim.pose - start
        assert enc[i] > 500 and np.all(enc[np.arange(3) != i] == 0), enc
        assert abs(enc[i] / sim_enc[i] - 1) < 0.05, (enc, sim_enc)  # ~20 ms behind it
        assert np.linalg.norm(moved[:2] - sim_moved[:2]) < 0.1 * np.linalg.norm(sim_moved[:2])
        assert abs(moved[2] - sim_moved[2]) < 0.1 * abs(sim_moved[2])


def test_speed_loop_follows_the_reference_like_the_simulated_motor(elf, maze):
    """Steps of the references: the firmware's shaped reference (the simulator's lag and
    acceleration limit), feedforward and PI on the DC motor, against the simulator's motor."""
    from omni_env.sim_plant import SimPlant

    robot = robot_at(maze)
    sim = SimPlant(maze, np.random.default_rng(0), sensor_noise=False)
    sim.reset(np.array([1.0, 1.0, 0.0]))
    refs = [(300, -300, 150)] * 10 + [(-200, 100, 0)] * 10
    try:
        robot.advance(0.1)  # boot: the UART is not listening before its first microseconds
        ours, theirs, enc, sim_enc = [], [], 0, 0
        for k, r in enumerate(refs):
            robot.receive(command(k, r))
            robot.advance(T)
            ours.append(robot.speed.copy())
            sim_enc = sim_enc + sim.step(np.array(r) / 1000.0).encoders
            theirs.append(sim.wheel_speeds)
        enc = np.sum([f.encoders for f in robot.log.telemetry[-len(refs):]], axis=0)
    finally:
        robot.close()
    ours, theirs = np.array(ours), np.array(theirs)
    lag = np.max(np.abs(ours - theirs))
    print(f"\nspeed loop: largest speed gap to the simulator {lag * 1e3:.0f} mm/s, "
          f"travel gap {np.max(np.abs(enc - sim_enc))} counts of {np.max(np.abs(sim_enc))}")
    # the firmware acts on a reference at its next loop tick and the simulator holds it over
    # the period: apart by at most a tick plus half a period of the acceleration ramp
    assert lag < 4.0 * 0.025
    for k in (8, 9, 18, 19):  # settled on the reference
        assert np.max(np.abs(ours[k] - np.array(refs[k]) / 1000.0)) < 0.02
    assert np.max(np.abs(enc - sim_enc)) < 40  # 1 cm of rim


@pytest.mark.parametrize("speed_mm_s", [1000, 300])
def test_watchdog_brakes_the_wheels_within_100ms_of_the_last_command_then_resumes(
        elf, maze, speed_mm_s):
    """Commands cut at full speed and at 0.3 m/s: the watchdog trips 60 ms after the last one
    (checked every millisecond) and brakes (0 V: the DC motors stop with their own time
    constant, no ramp), so the rims are below 2 cm/s within 100 ms of it; the status bit is set
    from the trip until commands return, then the wheels follow again."""
    from omni_env.robot_xml import load_robot

    w = load_robot(WORLDS / "robots" / "omni3.xml").wheels
    refs = (speed_mm_s,) * 3  # a turn on the spot: no wall in the way at any speed
    robot = robot_at(maze, step_us=1000)
    try:
        robot.advance(0.1)
        seq = drive_for(robot, refs, 0.6)
        cut = robot.time
        # the last command's last byte: fed to the UART from the start of the last 40 ms
        last_cmd = cut - T + len(command(seq, refs)) * 10 / 115200
        speeds, times = [], []
        while robot.time < cut + 0.16:
            robot.step()
            speeds.append(np.max(np.abs(robot.speed)))
            times.append(robot.time)
        cut_frames = list(robot.log.telemetry)
        drive_for(robot, refs, 0.6, seq)  # commands return
        back_frames = robot.log.telemetry[len(cut_frames):]
        back_speed = robot.speed
    finally:
        robot.close()
    v, speeds, times = speed_mm_s / 1000, np.array(speeds), np.array(times)
    assert np.all(speeds[times < last_cmd + sl.WATCHDOG_TIMEOUT] > 0.97 * v)  # still driving
    braking = times[np.argmax(speeds < 0.97 * v)] - last_cmd
    stop = times[np.argmax(speeds < sl.WATCHDOG_STOP_SPEED)] - last_cmd
    print(f"\nfirmware watchdog from {v} m/s: braking {braking * 1e3:.1f} ms and below "
          f"{sl.WATCHDOG_STOP_SPEED * 100:.0f} cm/s {stop * 1e3:.1f} ms after the last command")
    # the trip: 60-61 ms (a 1 ms check), seen in the motor after one 1 ms step of duty
    assert sl.WATCHDOG_TIMEOUT < braking <= sl.WATCHDOG_TIMEOUT + 0.001 + 0.002
    assert stop <= sl.WATCHDOG_STOP_TIME
    # braked, not ramped: the motor's own decay, tau_m ln(v / 2 cm/s) (a ramp at 4 m/s^2 would
    # take v / 4 s)
    decay = w.motor_time_constant * math.log(speeds[times <= last_cmd + braking][-1]
                                             / sl.WATCHDOG_STOP_SPEED)
    assert abs(stop - braking - decay) < 0.002
    assert speeds[-1] < 1e-3
    after = [f for f in cut_frames if f.t_ms / 1000 > last_cmd + sl.WATCHDOG_TIMEOUT + 0.001]
    before = [f for f in cut_frames if last_cmd - 0.5 < f.t_ms / 1000 <= last_cmd + 0.06]
    assert after and all(f.watchdog_tripped and not f.motors_enabled for f in after)
    assert before and all(f.motors_enabled and not f.watchdog_tripped for f in before)
    # resumed: the next valid command clears the bit and enables; the reference restarts
    # from rest (the 4 m/s^2 ramp and the 30 ms lag)
    assert all(f.motors_enabled and not f.watchdog_tripped for f in back_frames[1:])
    assert np.all(np.abs(back_speed - v) < 0.02)


def test_watchdog_tolerates_a_late_command_not_a_lost_one(elf, maze):
    """Commands 40 ms apart but one 15 ms late (a 55 ms gap): no trip; one command lost (an
    80 ms gap): the watchdog trips, brakes, and the next command resumes."""
    refs = (300, 300, 300)
    robot = robot_at(maze, step_us=1000)
    try:
        seq = drive_for(robot, refs, 0.4)
        robot.advance(0.015)  # late
        seq = drive_for(robot, refs, 0.2, seq)
        late_min = min(np.abs(robot.speed))
        n_late = len(robot.log.telemetry)
        robot.advance(T)  # one lost
        low = []
        for _ in range(5):
            robot.receive(command(seq, refs))
            seq += 1
            for _ in range(round(T / 0.001)):
                robot.step()
                low.append(np.max(np.abs(robot.speed)))
        frames = robot.log.telemetry
        speed = robot.speed
    finally:
        robot.close()
    assert not any(f.watchdog_tripped for f in frames[5:n_late])
    assert late_min > 0.29
    assert min(low) < 0.2  # braked for the 20 ms until the next command
    assert any(f.watchdog_tripped for f in frames[n_late:])
    assert frames[-1].motors_enabled and not frames[-1].watchdog_tripped
    assert np.all(np.abs(speed - 0.3) < 0.03)


def test_stop_flag_and_disable_bring_the_wheels_to_rest(elf, maze):
    for flags in (sl.CMD_ENABLE | sl.CMD_STOP, 0):
        robot = robot_at(maze)
        try:
            robot.advance(0.1)
            seq = drive_for(robot, (300, 300, 300), 0.6)
            drive_for(robot, (300, 300, 300), 0.4, seq, flags)
            last = robot.log.telemetry[-1]
            speed = robot.speed
        finally:
            robot.close()
        assert not last.motors_enabled and not last.watchdog_tripped
        assert np.max(np.abs(speed)) < 1e-3 and last.encoders == (0, 0, 0)


def test_crc_errors_and_garbage_on_the_wire_are_rejected(elf, maze):
    """Commands with one bit flipped never move the wheels nor feed the watchdog; garbage and
    oversize chunks cost nothing but themselves: the next valid frame is taken."""
    rng = np.random.default_rng(3)
    robot = robot_at(maze)
    try:
        for k in range(25):  # 1 s of corrupted commands only
            b = bytearray(command(k, (300, 300, 300)))
            b[int(rng.integers(1, len(b) - 1))] ^= 1 << int(rng.integers(0, 8))
            robot.receive(bytes(b))
            robot.advance(T)
        assert np.max(np.abs(robot.speed)) == 0.0
        assert all(f.watchdog_tripped for f in robot.log.telemetry)
        garbage = rng.integers(1, 256, 100, dtype=np.uint8).tobytes()  # no delimiter: oversize
        for k in range(25):  # valid commands, each after a garbage burst and a bad frame
            robot.receive(garbage + b"\x00" + b"\x05\x43\x01\x02\x00" + command(100 + k,
                                                                              (300, 300, 300)))
            robot.advance(T)
        last = robot.log.telemetry[-1]
        speed = robot.speed
    finally:
        robot.close()
    assert last.motors_enabled and not last.watchdog_tripped
    assert np.max(np.abs(speed - 0.3)) < 0.03


# -- real time, real pseudo-terminals --------------------------------------------------------
class Running:
    """``robot-emulator --firmware`` in a thread for at most ``duration`` seconds, under
    SCHED_FIFO where the host allows it (as the robot's MCU, the simulated one must keep wall
    time: a loaded host stalling it for tens of ms delays its telemetry and so the commands, and
    trips the 60 ms watchdog)."""

    def __init__(self, world, elf, duration=60.0, rt_priority=10, **kw):
        from scripts.robot_emulator import make_emulator

        self.emu = make_emulator(world, firmware=elf, rt_priority=rt_priority, **kw)
        self.thread = threading.Thread(target=self.emu.run, args=(duration,), daemon=True)
        self.thread.start()

    def __enter__(self):
        return self.emu

    def __exit__(self, *exc):
        self.emu.stop()
        self.thread.join(5.0)
        self.emu.close()


def in_process_route(world):
    """The paper maze route with the navigator on the in-process simulator (true poses)."""
    import gymnasium as gym

    import omni_env  # noqa: F401 - registers the ids
    from baselines.waypoint import WaypointNavigator

    env = gym.make("OmniEnv/Nav-v0", world=world)
    nav = WaypointNavigator(env.unwrapped.robot)
    obs, info = env.reset(seed=0)
    poses = [info["true_pose"]]
    for _ in range(1000):
        action, _ = nav.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        poses.append(info["true_pose"])
        if terminated or truncated:
            break
    env.close()
    assert terminated
    return np.array(poses)


def test_hardware_env_completes_the_paper_maze_route_against_the_firmware(elf, maze):
    import gymnasium as gym

    import omni_env  # noqa: F401 - registers the ids
    from baselines.waypoint import WaypointNavigator
    from omni_env.plants.serial_plant import PreflightLimits

    vp = free_udp_port()
    with Running(maze, elf, seed=0, vision_port=vp) as emu:
        env = gym.make("OmniEnv/Hardware-v0", port=emu.device, vision_port=vp, world=maze,
                       verbose=False, preflight_limits=PreflightLimits(min_rate=15.0),
                       timeout=1.0, max_age=1.0)  # link loss and staleness are not under test
        nav = WaypointNavigator(env.unwrapped.robot)
        try:
            obs, info = env.reset(seed=0)
            nav.reset()
            t0 = time.monotonic()
            errors, poses, frames0 = [], [], None
            for _ in range(1500):
                action, _ = nav.predict(obs)
                obs, _, terminated, truncated, info = env.step(action)
                if frames0 is None:
                    frames0, t0 = info["link"]["frames"], time.monotonic()
                errors.append(info["pose_estimate"][:2] - info["true_pose"][:2])
                poses.append(info["true_pose"])
                if terminated or truncated:
                    break
            elapsed = time.monotonic() - t0
            link = info["link"]
        finally:
            env.close()
        fw_log = emu.fw.robot.log
        starts = np.diff(fw_log.frame_starts)
    assert terminated and not truncated, info.get("reason")
    assert info["waypoint_index"] == len(maze.route)
    rmse = float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))
    ref = in_process_route(maze)
    poses = np.array(poses)
    # the largest distance of the firmware run's path from the in-process path
    gap = np.max(np.min(np.linalg.norm(poses[:, None, :2] - ref[None, :, :2], axis=2), axis=1))
    print(f"\nfirmware route: {len(poses)} steps in {elapsed:.1f} s, EKF RMSE {rmse * 1e3:.1f} mm, "
          f"path gap to the in-process run max {gap * 1e3:.1f} mm, final poses "
          f"{np.linalg.norm(poses[-1, :2] - ref[-1, :2]) * 1e3:.1f} mm apart; gate side "
          f"{(link['frames'] - frames0) / elapsed:.1f} frames/s ({link['crc_errors']} CRC errors, "
          f"{link['merged']} merged, {link['watchdog_frames']} watchdog frames); in simavr: frame period jitter p50/p99/max "
          + "/".join(f"{np.percentile(np.abs(starts - T), q) * 1e6:.0f}" for q in (50, 99, 100))
          + f" us, CPU awake {fw_log.busy_share:.1%}, stack peak {fw_log.stack_bytes} B")
    assert rmse < 0.03 and gap < 0.1
    assert link["crc_errors"] == 0 and link["lost"] == 0


def test_gate_bridges_the_firmware_to_the_simtwo_link(elf, room):
    """Fig. 5 with the firmware, 10 % of its telemetry frames with a bit flipped on the wire."""
    from baselines.waypoint import WaypointNavigator
    from omni_env.env import OmniNavEnv
    from omni_env.plants import SerialPlant, UdpPlant
    from scripts.gate import Gate
    from scripts.robot_emulator import Faults

    vp = free_udp_port()
    with Running(room, elf, seed=8, vision_port=vp, faults=Faults(corrupt=0.1)) as emu:
        gate = Gate(SerialPlant(emu.device, room.robot, vp, timeout=0.5, max_age=1.0), udp_port=0,
                    client_port=0)
        th = threading.Thread(target=gate.run, args=(20.0,), daemon=True)
        th.start()
        udp = UdpPlant(gate.address, listen_port=0, robot=room.robot, timeout=0.5)
        env = OmniNavEnv(room, plant=udp)
        try:
            obs, info = env.reset(seed=0, options={"pose": room.start})
            nav = WaypointNavigator(room.robot)
            t0, states0, sent0 = time.monotonic(), gate.stats.states, emu.fw.stats.sent
            for _ in range(400):
                action, _ = nav.predict(obs)
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
            elapsed = time.monotonic() - t0
            rate = (gate.stats.states - states0) / elapsed
            sent = (emu.fw.stats.sent - sent0) / elapsed
            wire = gate.plant.stats.decoder
        finally:
            env.close()
            gate.stop()
            th.join(2.0)
            gate.close()
    print(f"\ngate against the firmware: {rate:.1f} state packets/s, the firmware sent "
          f"{sent:.1f} frames/s; {emu.fw.stats.corrupted} corrupted on the wire, the gate "
          f"counted {wire.crc_errors} CRC errors and {wire.partial} partial frames")
    assert terminated and info["waypoint_index"] == 2
    assert emu.fw.stats.corrupted > 0 and wire.crc_errors + wire.partial > 0
    # a state per frame (frames that arrive together are merged into one): 25 Hz on an idle
    # machine; a loaded one may slow the simulation
    assert 15.0 < rate <= 1.02 * sent and sent < 26.0
    assert np.hypot(*(info["true_pose"][:2] - [0.9, 0.7])) < 0.1


def test_cli_firmware_emulator_streams_and_sigterm_removes_its_link(elf, tmp_path, room):
    link = tmp_path / "robot"
    cmd = [sys.executable, "-m", "scripts.cli", "robot-emulator", "--world",
           str(WORLDS / "paper_maze.xml"), "--firmware", str(elf), "--link", str(link)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        device = proc.stdout.readline().strip()
        assert device.startswith("/dev/") and link.is_symlink()
        fd = os.open(link, os.O_RDWR | os.O_NOCTTY)
        try:
            dec, frames = sl.StreamDecoder(), []
            deadline = time.monotonic() + 10.0
            while len(frames) < 10 and time.monotonic() < deadline:
                frames += dec.feed(os.read(fd, 4096))
        finally:
            os.close(fd)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert len(frames) >= 10 and dec.stats.errors == 0
    assert all(isinstance(f, sl.TelemetryFrame) for f in frames)
    assert np.all(np.diff([f.t_ms for f in frames]) == 40)
    assert proc.returncode == 0 and "robot-emulator done" in err
    assert not link.exists() and not link.is_symlink()


def test_gate_cli_runs_against_the_firmware(elf, room):
    with Running(room, elf, seed=9) as emu:
        cmd = [sys.executable, "-m", "scripts.cli", "gate", "--port", emu.device, "--udp-port",
               "0", "--duration", "2.0"]
        out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60,
                             check=False)
    assert out.returncode == 0, out.stderr
    sent = int(out.stdout.split("gate done: ")[1].split()[0])
    assert sent >= 30  # a state packet per telemetry frame, 25 per second


def test_python_emulator_sigterm_removes_its_link(tmp_path):
    """Issue 17: SIGTERM ends the emulator like Ctrl-C, and its --link symlink goes with it."""
    link = tmp_path / "robot"
    cmd = [sys.executable, "-m", "scripts.cli", "robot-emulator", "--world",
           str(WORLDS / "paper_maze.xml"), "--link", str(link)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().startswith("/dev/") and link.is_symlink()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 0 and "robot-emulator done" in err
    assert not link.is_symlink()


def test_missing_firmware_is_one_clear_line(tmp_path):
    out = subprocess.run([sys.executable, "-m", "scripts.cli", "robot-emulator", "--world",
                          str(WORLDS / "paper_maze.xml"), "--firmware",
                          str(tmp_path / "none.elf"), "--duration", "1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines()[-1] == (
        f"robot-emulator: {tmp_path / 'none.elf'} is not built (run `make firmware`)")


def test_dc_motor_step_is_the_exact_first_order_solution():
    """Hand check, SimTwo Omni3's motor: no-load rim speed 12 V 0.04 m / (0.024 * 12) = 1.6667
    m/s, tau_m = 2e-3 * 0.3 / (0.024 * 12)^2 = 7.2338 ms; from rest at 6 V, after tau_m the rim
    runs at 0.8333 (1 - 1/e) m/s and has travelled 0.8333 tau_m / e."""
    from omni_env.firmware_loop import dc_motor_step
    from omni_env.robot import WheelParams

    w = WheelParams()
    tau = 2e-3 * 0.3 / (0.024 * 12) ** 2
    assert math.isclose(w.motor_time_constant, tau) and math.isclose(w.free_rim_speed, 5 / 3)
    v, travel = dc_motor_step(np.zeros(3), np.full(3, 6.0), w, tau)
    assert np.allclose(v, 5 / 6 * (1 - math.exp(-1)))
    assert np.allclose(travel, 5 / 6 * tau * math.exp(-1))
    # many small steps integrate to the same
    v2, t2 = np.zeros(3), np.zeros(3)
    for _ in range(50):
        v2, d = dc_motor_step(v2, np.full(3, 6.0), w, tau / 50)
        t2 += d
    assert np.allclose(v2, v) and np.allclose(t2, travel)


# -- link.c on the host, against the Python protocol ---------------------------------------------
@pytest.fixture(scope="module")
def link_c(tmp_path_factory):
    """firmware/link.c built for the host as a shared library (it has no hardware access)."""
    import ctypes
    import shutil

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler on this host")
    so = tmp_path_factory.mktemp("link") / "link.so"
    subprocess.run([cc, "-O1", "-std=gnu11", "-Wall", "-Werror", "-shared", "-fPIC", "-o",
                    str(so), str(ROOT / "firmware" / "link.c")], check=True)
    lib = ctypes.CDLL(str(so))
    lib.crc16.restype = ctypes.c_uint16
    lib.cobs_encode.restype = ctypes.c_uint8
    lib.cobs_decode.restype = ctypes.c_int8
    lib.command_parse.restype = ctypes.c_int8
    return lib


def test_link_c_crc_is_ccitt_false(link_c):
    assert link_c.crc16(b"123456789", 9) == 0x29B1


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=1, max_size=40))
def test_link_c_crc_and_cobs_match_the_python_protocol(link_c, data):
    import ctypes

    from cobs import cobs

    assert link_c.crc16(data, len(data)) == sl.crc16(data)
    out = ctypes.create_string_buffer(len(data) + 2)
    n = link_c.cobs_encode(data, len(data), out)
    assert out.raw[:n] == cobs.encode(data)
    buf = ctypes.create_string_buffer(out.raw[:n], n)
    assert link_c.cobs_decode(buf, n) == len(data) and buf.raw[:len(data)] == data


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 0xFFFF), st.lists(st.integers(-32768, 32767), min_size=3, max_size=3),
       st.integers(0, 255), st.integers(-1, 13 * 8 - 1))
def test_link_c_parses_commands_as_the_python_decoder_does(link_c, seq, refs, flags, flip):
    """Every command the gate can send parses to its fields; with a bit flipped anywhere, the
    firmware takes the frame exactly when the gate's reference decoder would."""
    import ctypes

    wire = bytearray(sl.encode_frame(sl.CommandFrame(seq, tuple(refs), flags)))[:-1]
    if flip >= 0:
        wire[flip // 8] ^= 1 << (flip % 8)

    class Command(ctypes.Structure):
        _fields_ = [("seq", ctypes.c_uint16), ("refs", ctypes.c_int16 * 3),
                    ("flags", ctypes.c_uint8)]

    c = Command()
    got = link_c.command_parse(ctypes.create_string_buffer(bytes(wire), len(wire)), len(wire),
                               ctypes.byref(c))
    frames = sl.StreamDecoder().feed(bytes(wire) + b"\x00")
    want = frames[0] if frames and isinstance(frames[0], sl.CommandFrame) else None
    assert (got == 1) == (want is not None)
    if want is not None:
        assert (c.seq, tuple(c.refs), c.flags) == (want.seq, want.refs_mm_s, want.flags)
    if flip < 0:
        assert (want.seq, list(want.refs_mm_s), want.flags) == (seq, refs, flags)


def test_a_robot_the_firmware_was_not_built_for_is_named(elf, maze):
    import dataclasses

    wheels = dataclasses.replace(maze.robot.wheels, radius=0.05, gear_ratio=20.0)
    other = dataclasses.replace(maze, robot=dataclasses.replace(maze.robot, wheels=wheels))
    with pytest.warns(UserWarning, match="differs in radius, gear_ratio: recompute config.h"):
        robot_at(other).close()


def test_vcd_trace_of_the_pins(elf, maze, tmp_path, monkeypatch):
    vcd = tmp_path / "fw.vcd"
    monkeypatch.setenv("OMNI_HARNESS_VCD", str(vcd))
    robot = robot_at(maze)
    try:
        robot.advance(0.1)
        drive_for(robot, (200, 0, 0), 0.12)
    finally:
        robot.close()
    text = vcd.read_text()
    ids = dict(re.findall(r"\$var wire \d+ (\S+) (\w+) \$end", text))
    names = {v: k for k, v in ids.items()}
    assert {"pwm1", "dir1", "enc1a", "enc1b", "uart_tx", "uart_rx"} <= set(names)
    changes = re.findall(r"^([01])(\S+)$", text, re.MULTILINE)
    assert sum(1 for _, i in changes if i == names["pwm1"]) > 100  # 14.4 kHz PWM switching
    assert sum(1 for _, i in changes if i == names["enc1a"]) > 10  # wheel 1 turns
    assert sum(1 for _, i in changes if i == names["enc2a"]) <= 1  # wheel 2 does not (its
    # initial value only)
