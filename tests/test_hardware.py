"""The serial gate on a real pseudo-terminal: robot emulator, SerialPlant, Hardware-v0, gate.

Real-time tests are bounded (emulator durations, link timeouts) and use loopback UDP only.
Timing claims are checked on the emulator's own clock (robot time) where possible.
"""

from __future__ import annotations

import itertools
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from baselines.waypoint import WaypointNavigator
from omni_env.plants.serial_plant import PreflightLimits
from omni_env.protocol import serial_link as sl
from omni_env.world_xml import load_world
from scripts.robot_emulator import Faults, RobotFirmware, make_emulator

ROOT = Path(__file__).resolve().parents[1]
ROOM = """<scene name="room">
  <obstacles>
    <cuboid><size x="2.0" y="0.02" z="0.15"/><pos x="1.0" y="0.0" z="0.075"/></cuboid>
    <cuboid><size x="2.0" y="0.02" z="0.15"/><pos x="1.0" y="1.2" z="0.075"/></cuboid>
    <cuboid><size x="0.02" y="1.2" z="0.15"/><pos x="0.0" y="0.6" z="0.075"/></cuboid>
    <cuboid><size x="0.02" y="1.2" z="0.15"/><pos x="2.0" y="0.6" z="0.075"/></cuboid>
  </obstacles>
  <robot><pos x="0.4" y="0.4"/><rot_deg z="0"/></robot>
  <route><waypoint x="0.9" y="0.4"/><waypoint x="0.9" y="0.7"/></route>
</scene>
"""
T = 0.04
# the product's pre-flight wants 20 Hz; a shared, loaded test machine may pause a thread briefly
LENIENT = PreflightLimits(min_rate=15.0)
SLACK = 0.5  # [s] link timeout (and telemetry age bound) where they are not what a test is about


@pytest.fixture(scope="module")
def room_path(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("worlds") / "room.xml"
    p.write_text(ROOM)
    return p


@pytest.fixture(scope="module")
def world(room_path):
    return load_world(room_path)


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Running:
    """An emulator running in a thread for at most ``duration`` seconds."""

    def __init__(self, world, duration=20.0, **kw):
        self.emu = make_emulator(world, **kw)
        self.thread = threading.Thread(target=self.emu.run, args=(duration,), daemon=True)
        self.thread.start()

    def __enter__(self):
        return self.emu

    def __exit__(self, *exc):
        self.emu.stop()
        self.thread.join(5.0)
        self.emu.close()


def drive(env, nav, max_steps=400, options=None):
    obs, info = env.reset(seed=0, options=options)
    nav.reset()
    for _ in range(max_steps):
        action, _ = nav.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return terminated, truncated, info
    return False, False, info


# -- the firmware's logic under a test clock ---------------------------------------------------
@pytest.mark.parametrize("speed", [1.0, 0.3])
@pytest.mark.parametrize("phase", [0.001, 0.01, 0.02, 0.039])
def test_watchdog_trips_and_the_wheels_are_at_rest_within_100ms_then_resume(world, speed, phase):
    """Commands cut at ``speed`` [m/s], the last one ``phase`` [s] after a period boundary: the
    watchdog trips at the first boundary more than 60 ms after it, the wheels are at rest there
    (within 100 ms of the last command), the status bit stays set until commands return, and
    then the wheels follow again."""
    fw = RobotFirmware(world, np.random.default_rng(0), sensor_noise=False)
    dec = sl.StreamDecoder()
    refs = [speed, speed, speed]  # a turn on the spot: no wall in the way at any speed
    cut, resume = 0.8, 1.2  # [s] no commands in between
    rows, last_cmd, back = [], None, None
    for k in range(1, 50):
        now = k * T
        t_cmd = now - T + phase  # a command arrives `phase` after the previous boundary
        if t_cmd <= cut or t_cmd >= resume:
            fw.receive(sl.encode_frame(sl.CommandFrame.from_rim(k, refs)), t_cmd)
            last_cmd = t_cmd if t_cmd <= cut else last_cmd
            back = now if t_cmd >= resume and back is None else back  # commands returned
        (frame,) = dec.feed(fw.tick(now))
        rows.append((now, frame, fw.plant.wheel_speeds))
    trip = fw.trip_time
    stop = trip - last_cmd
    print(f"\nemulator watchdog ({speed} m/s, command {phase * 1e3:.0f} ms into its period): "
          f"tripped and at rest {stop * 1e3:.0f} ms after the last command")
    assert fw.stats.watchdog_trips == 1
    assert sl.WATCHDOG_TIMEOUT < stop <= sl.WATCHDOG_TIMEOUT + T + 1e-9  # next boundary
    assert stop <= sl.WATCHDOG_STOP_TIME + 1e-9
    for now, frame, v in rows:
        off = trip - 1e-9 <= now < back - 1e-9
        assert frame.watchdog_tripped == off and frame.motors_enabled == (not off), now
        if 0.4 <= now < trip or now > back + 0.4:  # driving (before the cut, after resuming)
            assert np.all(np.abs(v - speed) < 0.02 * speed), (now, v)
        if off:
            assert np.all(v == 0.0), (now, v)  # at rest at the trip's boundary already
        if trip + 1e-9 < now < back - 1e-9:
            assert frame.encoders == (0, 0, 0)


def test_stop_flag_and_disable_zero_the_wheels_at_once(world):
    fw = RobotFirmware(world, np.random.default_rng(0))
    fw.receive(sl.encode_frame(sl.CommandFrame.from_rim(0, [0.3, 0.3, 0.3])), 0.0)
    fw.tick(T)
    assert np.allclose(fw.applied, 0.3)
    fw.receive(sl.encode_frame(sl.CommandFrame(1, (300, 300, 300), sl.CMD_STOP)), 0.05)
    fw.tick(2 * T)
    assert np.all(fw.applied == 0.0) and not fw.enabled


def test_fault_injection_is_counted_and_never_passes_a_bad_frame(world):
    fw = RobotFirmware(world, np.random.default_rng(5),
                       Faults(corrupt=0.05, drop=0.02, garbage_bursts=2.0))
    dec = sl.StreamDecoder()
    good = []
    for k in range(1, 1001):
        fw.receive(sl.encode_frame(sl.CommandFrame.from_rim(k, [0.0, 0.0, 0.0])), k * T)
        good += dec.feed(fw.tick(k * T))
    s = fw.stats
    assert 30 < s.corrupted < 80 and 5 < s.dropped < 40 and 40 < s.garbage_bursts < 120
    # every corrupted frame is rejected; a garbage burst can take the next frame with it
    assert s.sent - s.corrupted - s.garbage_bursts <= len(good) <= s.sent - s.corrupted
    assert dec.stats.crc_errors + dec.stats.partial + dec.stats.unknown_type >= s.corrupted
    assert dec.stats.lost == good[-1].seq - good[0].seq + 1 - len(good)  # gaps in the sequence
    assert [f.t_ms for f in good] == sorted(f.t_ms for f in good)


# -- on a real pseudo-terminal ----------------------------------------------------------------
def test_cli_emulator_prints_its_device_and_streams_telemetry(room_path):
    import serial

    cmd = [sys.executable, "-m", "scripts.cli", "robot-emulator", "--world", str(room_path),
           "--duration", "3"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        device = proc.stdout.readline().strip()
        assert device.startswith("/dev/")
        port = serial.serial_for_url(device, baudrate=115200, timeout=0.1)
        dec = sl.StreamDecoder()
        frames = []
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            frames += dec.feed(port.read(256))
        port.close()
    finally:
        proc.kill()
        proc.communicate(timeout=5)
    seqs = [f.seq for f in frames]
    assert len(frames) >= 10 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    dt = [b.t_ms - a.t_ms for a, b in itertools.pairwise(frames)]  # robot clock [ms]
    assert all(d > 0 and d % 40 == 0 for d in dt) and np.median(dt) == 40  # (late: skips)
    assert all(f.watchdog_tripped and not f.motors_enabled for f in frames)  # nobody commands
    assert dec.stats.errors == 0


def test_hardware_env_reaches_the_waypoints(world):
    from omni_env.hardware_env import HardwareEnv

    vp = free_udp_port()
    with Running(world, vision_port=vp, seed=1) as emu:
        env = HardwareEnv(emu.device, vp, world, preflight_limits=LENIENT, timeout=SLACK,
                          max_age=SLACK)
        try:
            terminated, truncated, info = drive(env, WaypointNavigator(world.robot))
            report = env.preflight_report
        finally:
            env.close()
    assert report.ok and report.rate > LENIENT.min_rate and report.vision_rate > 15
    assert terminated and not truncated and info["waypoint_index"] == 2, info.get("reason")
    assert info["is_success"]
    assert np.hypot(*(info["true_pose"][:2] - [0.9, 0.7])) < 0.11  # tolerance 0.1
    assert np.hypot(*(info["pose_estimate"][:2] - info["true_pose"][:2])) < 0.03
    assert info["link"]["crc_errors"] == 0 and info["link"]["frames"] > 50


def test_hardware_episode_completes_with_5_percent_corrupted_frames(world):

    vp = free_udp_port()
    faults = Faults(corrupt=0.05, garbage_bursts=0.5)
    with Running(world, vision_port=vp, seed=2, faults=faults) as emu:
        env = gym_make_hardware(emu.device, vp, world)
        try:
            terminated, truncated, info = drive(env, WaypointNavigator(world.robot))
        finally:
            env.close()
        fw = emu.fw.stats
    link = info["link"]
    print(f"\n5% corruption: {fw.corrupted} corrupted, {fw.garbage_bursts} garbage bursts of "
          f"{fw.sent} frames sent; gate: {link['frames']} frames, {link['crc_errors']} CRC "
          f"errors, {link['partial']} partial, {link['lost']} lost, {link['filled']} filled")
    assert terminated and not truncated and info["waypoint_index"] == 2 and info["is_success"]
    assert fw.corrupted > 0
    assert link["crc_errors"] + link["partial"] + link["unknown_type"] >= 1
    assert link["lost"] >= 1


def gym_make_hardware(port, vision_port, world):
    import gymnasium as gym

    import omni_env  # noqa: F401 - registers the ids

    return gym.make("OmniEnv/Hardware-v0", port=port, vision_port=vision_port, world=world,
                    verbose=False, preflight_limits=LENIENT, timeout=SLACK, max_age=SLACK)


def test_disconnect_truncates_within_200ms_with_a_reason(world):
    from omni_env.hardware_env import HardwareEnv

    with Running(world, seed=3, faults=Faults(disconnect_after=1.0)) as emu:
        env = HardwareEnv(emu.device, None, world, preflight=False)
        try:
            terminated, truncated, info = drive(env, WaypointNavigator(world.robot),
                                                options={"pose": world.start})
            t_end = time.monotonic()
        finally:
            env.close()
        t_disc = emu.log.disconnect_time
    assert truncated and not terminated
    assert "serial port" in info["reason"] or "no telemetry" in info["reason"]
    assert t_disc is not None and 0.0 <= t_end - t_disc < 0.2


def test_robot_silence_is_link_loss(world):
    """A robot that stops sending (port still open) is lost after the timeout."""
    from omni_env.plants import LinkLost, SerialPlant

    with Running(world, seed=4, duration=0.6) as emu:
        plant = SerialPlant(emu.device, world.robot, timeout=0.15)
        try:
            plant.reset()
            with pytest.raises(LinkLost, match="no telemetry"):
                for _ in range(100):
                    plant.step(np.zeros(3))
        finally:
            plant.close()


def test_stalled_robot_truncates(world):
    from omni_env.hardware_env import HardwareEnv

    with Running(world, seed=4, faults=Faults(stall_after=1.0)) as emu:
        env = HardwareEnv(emu.device, None, world, preflight=False, timeout=SLACK,
                          max_age=SLACK)
        try:
            terminated, truncated, info = drive(env, WaypointNavigator(world.robot),
                                                options={"pose": world.start})
        finally:
            env.close()
    assert truncated and not terminated and "stalled" in info["reason"]


def test_stopping_the_references_stops_the_wheels(world):
    """On the pty: references stop -> the watchdog flag in the telemetry after 60 ms (plus at
    most one period, its granularity), the wheels at rest from that frame on, within 100 ms of
    the last reference; on the robot's clock."""
    from omni_env.plants import SerialPlant

    with Running(world, seed=6) as emu:
        plant = SerialPlant(emu.device, world.robot, timeout=SLACK)
        try:
            plant.reset()
            for _ in range(15):
                plant.step(np.array([0.3, -0.3, 0.0]))
            frames = []
            end = time.monotonic() + 0.6
            while time.monotonic() < end:
                frames += plant.wait_frames()
            last_cmd = emu.fw.last_valid  # robot time of the last reference (before close()
        finally:  # sends its stop frames)
            plant.close()
    t = np.array([f.t_ms for f in frames]) / 1000.0  # robot clock [s]
    tripped = np.array([f.watchdog_tripped for f in frames])
    counts = np.array([np.max(np.abs(f.encoders)) for f in frames])
    assert np.all(counts[t < last_cmd + sl.WATCHDOG_TIMEOUT] > 30)  # driving at 0.3 m/s (48)
    first_trip = t[tripped][0]
    wd = sl.WATCHDOG_TIMEOUT
    assert last_cmd + wd < first_trip <= min(last_cmd + wd + T, last_cmd + 0.1) + 1e-9
    assert np.all(counts[t > first_trip] == 0)  # at rest from the trip's frame on
    assert tripped[t >= first_trip].all()


def test_preflight_refuses_without_vision(world):
    from omni_env.hardware_env import HardwareEnv, PreflightError

    vp = free_udp_port()
    with Running(world, seed=7) as emu:  # the emulator sends no vision
        env = HardwareEnv(emu.device, vp, world, verbose=False, preflight_limits=LENIENT)
        try:
            with pytest.raises(PreflightError, match="no vision pose") as e:
                env.reset()
            assert e.value.report.rate > LENIENT.min_rate and not e.value.report.ok
        finally:
            env.close()


def test_gate_bridges_the_robot_to_the_simtwo_link(world):
    """Fig. 5: the env on UdpPlant drives the emulated robot through the gate."""
    from omni_env.env import OmniNavEnv
    from omni_env.plants import SerialPlant, UdpPlant
    from scripts.gate import Gate

    vp = free_udp_port()
    with Running(world, vision_port=vp, seed=8) as emu:
        gate = Gate(SerialPlant(emu.device, world.robot, vp, timeout=SLACK), udp_port=0,
                    client_port=0)
        th = threading.Thread(target=gate.run, args=(15.0,), daemon=True)
        th.start()
        udp = UdpPlant(gate.address, listen_port=0, robot=world.robot, timeout=0.5)
        env = OmniNavEnv(world, plant=udp)
        try:
            terminated, _, info = drive(env, WaypointNavigator(world.robot),
                                        options={"pose": world.start})
        finally:
            env.close()
            gate.stop()
            th.join(2.0)
            gate.close()
    assert terminated and info["waypoint_index"] == 2
    # every control the env sent went through the gate, and a state came back for each
    assert udp.stats.sent > 40 and gate.stats.controls >= udp.stats.sent - 1
    assert gate.stats.states >= udp.stats.received >= udp.stats.sent - 1
    assert np.hypot(*(info["true_pose"][:2] - [0.9, 0.7])) < 0.1  # the vision pose


def test_gate_cli_runs_bounded(world):
    with Running(world, seed=9) as emu:
        cmd = [sys.executable, "-m", "scripts.cli", "gate", "--port", emu.device, "--udp-port",
               "0", "--duration", "1.0"]
        out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=30,
                             check=False)
    assert out.returncode == 0, out.stderr
    assert "gate: robot on" in out.stdout and "states sent" in out.stdout
    sent = int(out.stdout.split("gate done: ")[1].split()[0])
    assert sent >= 15  # about 25 state packets per second, one per telemetry frame


def test_vision_datagram_noise_and_latency():
    from omni_env.vision import (
        VISION_SIZE,
        VisionPose,
        VisionReceiver,
        VisionSender,
        pack_vision,
        unpack_vision,
    )

    v = VisionPose(7, 12.5, 0.25, -0.5, 3.0)
    data = pack_vision(v)
    assert len(data) == VISION_SIZE == 40 and data[:4] == b"OVIS"
    assert unpack_vision(data) == v
    with pytest.raises(ValueError, match="magic"):
        unpack_vision(b"XXXX" + data[4:])
    rx = VisionReceiver(0)
    tx = VisionSender(("127.0.0.1", rx.port), np.random.default_rng(0), noise_xy=0.01,
                      noise_theta=0.02, latency=0.1)
    try:
        tx.capture(np.array([1.0, 2.0, 0.5]), t=100.0)
        assert tx.service(100.05) == 0 and tx.service(100.1) == 1  # sent 100 ms after capture
        rx.sock.setblocking(True)
        rx.sock.settimeout(2.0)
        got = unpack_vision(rx.sock.recv(64))
        rx.sock.setblocking(False)
        assert got.seq == 0 and got.t == 100.0
        tx.latency = 0.0
        poses = []
        end = time.monotonic() + 5.0
        for batch in range(8):  # in batches: the socket buffer holds a few hundred datagrams
            for k in range(50):
                tx.capture(np.array([1.0, 2.0, 0.5]), t=200.0 + 50 * batch + k)
            while len(poses) < 50 * (batch + 1) and time.monotonic() < end:
                try:
                    poses.append(unpack_vision(rx.sock.recv(64)).pose)
                except BlockingIOError:
                    time.sleep(0.001)
        p = np.array(poses)
        assert len(p) == 400
        np.testing.assert_allclose(p.std(axis=0), [0.01, 0.01, 0.02], rtol=0.15)
        np.testing.assert_allclose(p.mean(axis=0), [1.0, 2.0, 0.5], atol=0.004)
        t_now = time.monotonic()  # the receiver checks capture times against its clock
        tx.capture(np.array([0.0, 0.0, 0.0]), t=t_now)
        tx.sock.sendto(b"junk", ("127.0.0.1", rx.port))
        end = time.monotonic() + 2.0
        while (rx.latest is None or rx.latest.t != t_now) and time.monotonic() < end:
            rx.poll()
        assert rx.latest.t == t_now and rx.stats.bad >= 1  # newest kept, junk counted
    finally:
        tx.close()
        rx.close()
