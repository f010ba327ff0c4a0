"""Safety of the links on real loopback UDP and real pseudo-terminals (issue 17): hostile
datagrams, pinned peers, reference limits, stop frames on every exit, the e-stop, stale telemetry,
the robot's watchdog, recovery after link loss and time-aligned vision."""

from __future__ import annotations

import math
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from baselines.waypoint import WaypointNavigator
from omni_env.protocol import simtwo
from omni_env.sim_plant import SimPlant
from omni_env.world_xml import load_world
from scripts.pty_relay import PtyRelay
from tests.test_hardware import LENIENT, ROOM, SLACK, Running, drive, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
CONTROL = struct.Struct("<4f4f4B4f")  # written out independently of omni_env.protocol
STATE = struct.Struct("<ii6f4i8f4f")


@pytest.fixture(scope="module")
def room_path(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("worlds") / "room.xml"
    p.write_text(ROOM)
    return p


@pytest.fixture(scope="module")
def world(room_path):
    return load_world(room_path)


def udp_socket(timeout: float = 2.0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(timeout)
    return s


def control(wref=(0.0, 0.0, 0.0), num=0, flags=0, pose=(0.0, 0.0, 0.0), u=(0.0, 0.0, 0.0)):
    return CONTROL.pack(*u, 0, *wref, 0, num, 0, 0, flags, pose[0], pose[1], 0.0, pose[2])


HOSTILE = [
    control(wref=(math.nan, 0.0, 0.0)),
    control(wref=(math.inf, -math.inf, 0.0)),
    control(u=(math.nan, 0.0, 0.0)),
    control(num=1, pose=(math.nan, 0.5, 0.0)),
    control(num=1, pose=(1e30, 0.5, 0.0)),
    b"",
    b"\xff" * 51,
    b"\x00" * 53,
    b"\x00" * 96,
]


# -- sim-server ------------------------------------------------------------------------------


def test_sim_server_drops_hostile_packets_and_pins_its_client(world):
    from scripts.sim_server import SimServer

    srv = SimServer(SimPlant(world, np.random.default_rng(0)), port=0, client_port=0)
    th = threading.Thread(target=srv.serve_lockstep, kwargs={"max_steps": 3, "duration": 10.0})
    th.start()
    client, intruder = udp_socket(), udp_socket(0.2)
    try:
        for pkt in HOSTILE:
            client.sendto(pkt, srv.address)
        client.sendto(control(num=1, pose=(0.5, 0.5, 0.0)), srv.address)  # teleport: pins
        s = STATE.unpack(client.recvfrom(2048)[0])
        assert s[2:4] == pytest.approx((0.5, 0.5), abs=1e-6)
        intruder.sendto(control(wref=(20.0, 20.0, 20.0)), srv.address)  # foreign: ignored
        with pytest.raises(TimeoutError):
            intruder.recvfrom(2048)
        for _ in range(3):
            client.sendto(control(wref=(5.0, -5.0, 0.0)), srv.address)
            s = STATE.unpack(client.recvfrom(2048)[0])
    finally:
        th.join(5.0)
        client.close()
        intruder.close()
        srv.close()
    st = srv.stats
    assert not th.is_alive() and st.steps == 3 and st.resets == 1 and st.foreign == 1
    assert st.rejected == 5 and st.bad_packets == 4  # every hostile packet counted, none raised


def test_udp_plant_drops_hostile_states_and_foreign_senders():
    from omni_env.plants import UdpPlant

    server, intruder = udp_socket(5.0), udp_socket()
    udp = UdpPlant(server.getsockname(), listen_port=0, timeout=5.0)
    good = STATE.pack(0x5DB0, 3, 1.0, 2.0, 0.5, 0, 0, 0, 7, -7, 3, 0, *[0.3] * 6, 0, 0, *[0] * 4)
    bad = [STATE.pack(0x5DB0, 3, math.nan, 2.0, 0.5, 0, 0, 0, 7, -7, 3, 0, *[0.0] * 8, *[0] * 4),
           STATE.pack(0x5DB0, 3, 1.0, 2.0, 0.5, 0, 0, 0, 7, -7, 3, 0, -1.0, *[0.0] * 7, *[0] * 4),
           STATE.pack(0x5DB0, 3, 1.0, 2.0, 0.5, 0, 0, 0, 10**6, 0, 0, 0, *[0.0] * 8, *[0] * 4),
           STATE.pack(0x5DB0, 3, 1e9, 2.0, 0.5, 0, 0, 0, 0, 0, 0, 0, *[0.0] * 8, *[0] * 4)]

    def answer():
        _, addr = server.recvfrom(2048)
        intruder.sendto(good.replace(b"\x07", b"\x09", 1), addr)  # injected counts: foreign
        for b in bad:
            server.sendto(b, addr)
        server.sendto(good, addr)

    th = threading.Thread(target=answer)
    th.start()
    try:
        frame = udp.step(np.zeros(3))
    finally:
        th.join(5.0)
        udp.close()
        server.close()
        intruder.close()
    assert list(frame.encoders) == [7, -7, 3]
    assert udp.stats.rejected == 4 and udp.stats.foreign == 1


# -- the gate --------------------------------------------------------------------------------


class GateThread:
    def __init__(self, world, emu, **kw):
        from omni_env.plants import SerialPlant
        from scripts.gate import Gate

        self.gate = Gate(SerialPlant(emu.device, world.robot, timeout=SLACK), udp_port=0,
                         client_port=0, **kw)
        self.thread = threading.Thread(target=self.gate.run, args=(20.0,), daemon=True)
        self.thread.start()

    def close(self):
        self.gate.stop()
        self.thread.join(3.0)
        self.gate.close()


def wait_for(cond, timeout=2.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.005)
    return cond()


def test_gate_survives_hostile_packets_clips_references_and_latches_the_estop(world):
    with Running(world, seed=11) as emu:
        g = GateThread(world, emu)
        client, intruder = udp_socket(), udp_socket()
        addr = g.gate.address
        try:
            for pkt in HOSTILE:
                client.sendto(pkt, addr)
            # 40 m/s asked (1000 rad/s at r = 0.04 m): the robot gets at most 1 m/s
            for _ in range(10):
                client.sendto(control(wref=(1000.0, -1000.0, 0.0)), addr)
                time.sleep(0.04)
            assert wait_for(lambda: emu.fw.last_cmd is not None and
                            emu.fw.last_cmd.refs_mm_s[0] == 1000)
            cmd = emu.fw.last_cmd
            assert cmd.refs_mm_s == (1000, -1000, 0)
            intruder.sendto(control(wref=(-1000.0, 0.0, 0.0)), addr)  # foreign
            intruder.sendto(simtwo.pack_estop(True), addr)  # anyone may stop the robot
            assert wait_for(lambda: emu.fw.last_cmd.stop)
            client.sendto(control(wref=(5.0, 5.0, 5.0)), addr)  # ignored while latched
            client.sendto(simtwo.pack_estop(False), addr)  # not the one who engaged it
            time.sleep(0.15)
            assert emu.fw.last_cmd.stop and g.gate.estop is not None
            intruder.sendto(simtwo.pack_estop(False), addr)
            assert wait_for(lambda: g.gate.estop is None)
            client.sendto(control(wref=(5.0, 5.0, 5.0)), addr)
            assert wait_for(lambda: not emu.fw.last_cmd.stop)
        finally:
            client.close()
            intruder.close()
            g.close()
        assert wait_for(lambda: emu.fw.last_cmd.stop)  # closing the gate sent stop frames
    s = g.gate.stats
    assert g.gate.reason is None and g.thread.is_alive() is False
    assert s.rejected == 5 and s.bad_packets == 4 and s.foreign == 1
    assert s.estop_datagrams == 3 and s.ignored_estopped >= 1 and s.stop_frames >= 3
    assert g.gate.plant.stats.clipped >= 1


def test_gate_with_client_port_0_waits_for_its_client(world):
    """Nobody has spoken yet: nowhere to send states, and that is no link loss."""
    with Running(world, seed=12) as emu:
        g = GateThread(world, emu)
        try:
            time.sleep(0.8)
            assert g.thread.is_alive() and g.gate.reason is None
        finally:
            g.close()
    assert g.gate.plant.stats.frames > 10


def run_gate_cli(device, *extra, stdin=None):
    cmd = [sys.executable, "-m", "scripts.cli", "gate", "--port", device, "--udp-port", "0",
           *extra]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdin=stdin, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert "gate: robot on" in line, line + proc.stderr.read()
    port = int(line.rsplit(":", 1)[1])
    return proc, ("127.0.0.1", port)


def stop_arrivals(emu):
    """Record when command frames with the stop flag reach the robot (its receive path)."""
    times = []
    receive = emu.fw.receive

    def spy(data, now):
        receive(data, now)
        if emu.fw.last_cmd is not None and emu.fw.last_cmd.stop and not times:
            times.append(time.monotonic())

    emu.fw.receive = spy
    return times


def test_gate_sigterm_sends_stop_frames_within_a_period(world):
    with Running(world, seed=13) as emu:
        proc, addr = run_gate_cli(emu.device, "--duration", "20")
        client = udp_socket()
        try:
            for _ in range(10):
                client.sendto(control(wref=(5.0, -5.0, 0.0)), addr)
                time.sleep(0.04)
            assert wait_for(lambda: emu.fw.enabled)
            times = stop_arrivals(emu)
            t0 = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            out, _ = proc.communicate(timeout=10)
        finally:
            client.close()
            if proc.poll() is None:
                proc.kill()
    assert times and times[0] - t0 < 0.04, times  # one period
    assert "gate done" in out


def test_gate_terminal_key_latches_the_estop(world):
    master, slave = os.openpty()
    with Running(world, seed=14) as emu:
        proc, addr = run_gate_cli(emu.device, "--duration", "20", stdin=slave)
        client = udp_socket()
        try:
            client.sendto(control(wref=(5.0, -5.0, 0.0)), addr)
            assert wait_for(lambda: emu.fw.enabled)
            os.write(master, b" ")
            assert wait_for(lambda: emu.fw.last_cmd.stop)
            client.sendto(control(wref=(5.0, -5.0, 0.0)), addr)
            time.sleep(0.2)
            assert emu.fw.last_cmd.stop  # latched
            os.write(master, b"c")
            time.sleep(0.1)
            client.sendto(control(wref=(5.0, -5.0, 0.0)), addr)
            assert wait_for(lambda: not emu.fw.last_cmd.stop)
            os.write(master, b"q")
            out, _ = proc.communicate(timeout=10)
        finally:
            client.close()
            os.close(master)
            os.close(slave)
            if proc.poll() is None:
                proc.kill()
    assert "E-STOP engaged by terminal" in out and "E-STOP cleared by terminal" in out


# -- Hardware-v0 -----------------------------------------------------------------------------


def make_env(device, world, **kw):
    from omni_env.hardware_env import HardwareEnv

    kw.setdefault("timeout", SLACK)
    kw.setdefault("max_age", SLACK)  # a loaded test host may pause a process for 80 ms
    return HardwareEnv(device, None, world, preflight=False, verbose=False, **kw)


def test_stale_telemetry_truncates_with_a_reason(world):
    """A link throttled to 500 B/s: frames queue up; the first one older than 2 periods (by the
    robot's clock) ends the episode, within one frame's transfer of the bound."""
    with Running(world, seed=15) as emu:
        relay = PtyRelay(emu.device)
        env = make_env(relay.device, world, max_age=None)  # the default bound, 2 periods
        try:
            env.reset(options={"pose": world.start})
            for _ in range(10):
                env.step(np.zeros(3))
            relay.set_throttle(500.0)
            for _ in range(100):
                _obs, _, _terminated, truncated, info = env.step(np.zeros(3))
                if truncated:
                    break
            t_detect = time.monotonic()
        finally:
            env.close()
            relay.close()
    assert truncated and "telemetry stale" in info["reason"]
    assert t_detect - relay.throttle_start < 1.0


def test_cut_command_line_is_reported_as_the_robots_watchdog(world):
    with Running(world, seed=16) as emu:
        relay = PtyRelay(emu.device)
        env = make_env(relay.device, world)
        try:
            env.reset(options={"pose": world.start})
            for _ in range(5):
                env.step(np.array([0.3, -0.3, 0.0]))
            relay.cut_commands = True
            t_cut = time.monotonic()
            for _ in range(50):
                _obs, _, _terminated, truncated, info = env.step(np.array([0.3, -0.3, 0.0]))
                if truncated:
                    break
            t_detect = time.monotonic()
        finally:
            env.close()
            relay.close()
    assert truncated and "watchdog" in info["reason"]
    assert t_detect - t_cut < 0.35  # 60 ms watchdog + its period + two steps


def test_reset_after_link_loss_reopens_and_goes_on(world, tmp_path):
    """The robot goes away (its device vanishes) and comes back under the same path."""
    link = tmp_path / "robot"
    emu_a = Running(world, seed=17, faults=None)
    link.symlink_to(emu_a.emu.device)
    env = make_env(str(link), world)
    try:
        env.reset(options={"pose": world.start})
        env.step(np.zeros(3))
        emu_a.__exit__(None, None, None)  # unplugged
        truncated = False
        for _ in range(20):
            *_, truncated, info = env.step(np.zeros(3))
            if truncated:
                break
        assert truncated and info["reason"]
        with Running(world, seed=18) as emu_b:  # plugged in again
            link.unlink()
            link.symlink_to(emu_b.device)
            env._preflight_enabled = True  # the re-run pre-flight must pass
            env.preflight_limits = LENIENT
            env.reset(options={"pose": world.start})
            *_, truncated, info = env.step(np.zeros(3))
            assert not truncated and env.plant.stats.reopened == 1
            assert env.preflight_report is not None and env.preflight_report.ok
    finally:
        env.close()


def test_failed_preflight_after_link_loss_raises(world, tmp_path):
    from omni_env.hardware_env import PreflightError

    link = tmp_path / "robot"
    emu = Running(world, seed=19)
    link.symlink_to(emu.emu.device)
    env = make_env(str(link), world)
    try:
        env.reset(options={"pose": world.start})
        emu.__exit__(None, None, None)
        for _ in range(20):
            *_, truncated, _ = env.step(np.zeros(3))
            if truncated:
                break
        link.unlink()  # and it does not come back
        with pytest.raises(PreflightError, match="cannot open serial port"):
            env.reset(options={"pose": world.start})
    finally:
        env.close()


def test_hardware_env_stops_the_wheels_on_an_exception(world):
    with Running(world, seed=20) as emu:
        env = make_env(emu.device, world)
        try:
            env.reset(options={"pose": world.start})
            env.step(np.array([0.5, -0.5, 0.0]))
            times = stop_arrivals(emu)
            with pytest.raises(ValueError):
                env.step(np.array([math.nan, 0.0, 0.0]))
            assert wait_for(lambda: bool(times))
        finally:
            env.close()


def test_hardware_env_clips_references_to_the_robot_limits(world):
    with Running(world, seed=21) as emu:
        env = make_env(emu.device, world)
        try:
            env.reset(options={"pose": world.start})
            plant = env.plant
            seen = []
            for _ in range(8):
                plant.step(np.array([40.0, -40.0, 0.0]))  # the plant itself limits too
                wait_for(lambda: emu.fw.last_cmd is not None)
                seen.append(emu.fw.last_cmd.refs_mm_s[0])
        finally:
            env.close()
    dv = world.robot.wheels.max_accel * world.robot.period * 1000  # 160 mm/s per period
    assert max(seen) == 1000 and all(b - a <= dv + 1 for a, b in zip([0, *seen], seen))


# -- vision -----------------------------------------------------------------------------------


def test_vision_rejects_forged_and_foreign_datagrams_and_aligns_poses():
    from omni_env.vision import VisionLimits, VisionPose, VisionReceiver, pack_vision

    rx = VisionReceiver(0, limits=VisionLimits(arena=(0.0, 0.0, 2.0, 1.2)))
    tx, other = udp_socket(), udp_socket()
    dest = ("127.0.0.1", rx.port)
    try:
        now = time.monotonic()
        tx.sendto(pack_vision(VisionPose(0, now - 0.08, 0.5, 0.5, 3.0)), dest)
        tx.sendto(pack_vision(VisionPose(1, now - 0.04, 0.7, 0.7, -3.0)), dest)
        for v in (VisionPose(2, 1e300, 0.5, 0.5, 0.0),  # frozen-truth attack
                  VisionPose(3, now, math.nan, 0.5, 0.0),
                  VisionPose(4, now, 5.0, 0.5, 0.0),  # outside the arena
                  VisionPose(5, now - 10.0, 0.5, 0.5, 0.0)):  # 10 s old
            tx.sendto(pack_vision(v), dest)
        other.sendto(pack_vision(VisionPose(6, now, 1.0, 1.0, 0.0)), dest)  # foreign
        tx.sendto(b"OVIS" + b"\x00" * 10, dest)
        assert wait_for(lambda: rx.poll() is not None and rx.bad == 6)
        s = rx.stats
        assert (s.received, s.nonfinite, s.outside, s.implausible_time, s.foreign, s.bad) == (
            2, 1, 1, 2, 1, 1)
        assert rx.latest.seq == 1
        mid = rx.pose_at(now - 0.06)  # halfway, heading across +-pi along the shorter arc
        np.testing.assert_allclose(mid[:2], [0.6, 0.6], atol=1e-9)
        assert abs(abs(mid[2]) - math.pi) < 1e-9
        assert rx.pose_at(now + 5.0) is None
    finally:
        rx.close()
        tx.close()
        other.close()


def test_vision_auto_clock_recovers_from_a_forged_first_datagram():
    from omni_env.vision import VisionLimits, VisionPose, VisionReceiver, pack_vision

    rx = VisionReceiver(0, limits=VisionLimits(clock="auto", resync=5))
    tx = udp_socket()
    dest = ("127.0.0.1", rx.port)
    try:
        tx.sendto(pack_vision(VisionPose(0, -1e6, 0.5, 0.5, 0.0)), dest)  # forged first time
        assert wait_for(lambda: rx.poll() is not None)
        for k in range(8):  # a camera whose clock runs 1000 s ahead of ours
            tx.sendto(pack_vision(VisionPose(k + 1, time.monotonic() + 1000.0, 0.5, 0.5, 0.0)),
                      dest)
            time.sleep(0.01)
            rx.poll()  # as they arrive
        assert wait_for(lambda: rx.poll() is not None and rx.latest.seq == 8)
        assert abs(rx.age()) < 0.05
    finally:
        rx.close()
        tx.close()


# -- SimTwo's own semantics ---------------------------------------------------------------------


def test_simtwo_compat_server_semantics(world):
    from scripts.sim_server import SimServer

    srv = SimServer(SimPlant(world, np.random.default_rng(0)), port=0, client_port=0,
                    simtwo_compat=True)
    th = threading.Thread(target=srv.serve_realtime, kwargs={"duration": 3.0})
    th.start()
    client = udp_socket()
    try:
        client.sendto(control(num=2, pose=(0.5, 0.5, 0.0)), srv.address)  # robot index 1: none
        s0 = STATE.unpack(client.recvfrom(2048)[0])
        client.sendto(control(num=1, pose=(0.5, 0.5, 0.0), flags=1), srv.address)
        while True:  # the teleport shows in a later period's state
            s = STATE.unpack(client.recvfrom(2048)[0])
            if abs(s[2] - 0.5) < 1e-6 and abs(s[3] - 0.5) < 1e-6:
                break
        states = []
        for _ in range(12):  # drive forward for 12 periods, one control per state
            client.sendto(control(wref=(5.0, -5.0, 0.0), u=(9.0, 9.0, 9.0)), srv.address)
            states.append(STATE.unpack(client.recvfrom(2048)[0]))
        for _ in range(8):  # no more controls: zeroed every period, the robot stops
            states.append(STATE.unpack(client.recvfrom(2048)[0]))
    finally:
        th.join(5.0)
        client.close()
        srv.close()
    assert s0[2:4] != pytest.approx((0.5, 0.5), abs=1e-3)  # num = 2 did not teleport
    assert all(st[1] == 0 and st[5:8] == (0.0, 0.0, 0.0) for st in states)  # Number, vt, vn, w
    assert states[-1][2] > 0.5 + 0.02  # it drove (facing +x)
    assert abs(states[-1][2] - states[-3][2]) < 1e-4  # and stopped when controls stopped


def test_udp_plant_and_navigator_complete_the_route_against_simtwo_semantics(room_path):
    from omni_env.env import OmniNavEnv
    from omni_env.plants import UdpPlant

    world = load_world(room_path)
    cmd = [sys.executable, "-m", "scripts.cli", "sim-server", "--world", str(room_path),
           "--port", "0", "--client-port", "0", "--simtwo-compat", "--duration", "40"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert "SimTwo semantics" in line, line
    port = int(line.split("127.0.0.1:")[1].split()[0])
    udp = UdpPlant(("127.0.0.1", port), listen_port=0, robot=world.robot, timeout=1.0,
                   simtwo_compat=True)
    env = OmniNavEnv(world, plant=udp)
    try:
        terminated, truncated, info = drive(env, WaypointNavigator(world.robot), max_steps=600,
                                            options={"pose": world.start})
    finally:
        env.close()
        proc.terminate()
        proc.communicate(timeout=10)
    assert terminated and not truncated and info["waypoint_index"] == len(world.route)
    assert np.hypot(*(info["pose_estimate"][:2] - info["true_pose"][:2])) < 0.05
    assert udp.stats.rejected == 0 and udp.stats.received > 50


_HW_CHILD = """
import sys, numpy as np
from omni_env.hardware_env import HardwareEnv
env = HardwareEnv(sys.argv[1], None, sys.argv[2], preflight=False, verbose=False, timeout=0.5,
                  max_age=0.5)
env.reset(options={"pose": env.world.start})
print("driving", flush=True)
for _ in range(int(sys.argv[3])):
    env.step(np.array([0.3, -0.3, 0.0]))
"""


@pytest.mark.parametrize("ending", ["sigterm", "exit without close"])
def test_a_hardware_env_process_stops_the_wheels_when_it_ends(world, room_path, ending):
    with Running(world, seed=22) as emu:
        steps = "100000" if ending == "sigterm" else "15"
        proc = subprocess.Popen([sys.executable, "-c", _HW_CHILD, emu.device, str(room_path),
                                 steps], cwd=ROOT, stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "driving"
            assert wait_for(lambda: emu.fw.enabled)
            times = stop_arrivals(emu)
            t0 = time.monotonic()
            if ending == "sigterm":
                proc.send_signal(signal.SIGTERM)
            proc.wait(20)
            assert wait_for(lambda: bool(times))
        finally:
            if proc.poll() is None:
                proc.kill()
    if ending == "sigterm":
        assert times[0] - t0 < 0.04 and proc.returncode == 128 + signal.SIGTERM
    else:
        assert proc.returncode == 0


def test_vision_poses_are_aligned_to_the_frames_capture_times(world):
    """Vision 40 ms late (one period): each frame still gets the pose of its own capture time
    (extrapolated), not the newest pose, which is a period old."""
    from omni_env.plants import SerialPlant

    vp = free_udp_port()
    with Running(world, vision_port=vp, vision_latency=0.04, vision_noise=0.0,
                 vision_noise_theta=0.0, seed=23) as emu:  # a perfect camera, one period late
        truth = {}
        tick = emu.fw.tick

        def spy(now):
            out = tick(now)
            truth[round(now * 1000)] = emu.fw.pose.copy()
            return out

        emu.fw.tick = spy
        plant = SerialPlant(emu.device, world.robot, vp, timeout=SLACK, max_age=SLACK)
        try:
            plant.reset()
            err_aligned, err_newest = [], []
            for _ in range(40):
                frame = plant.step(np.array([0.5, -0.5, 0.0]))
                newest = plant.vision.latest
                want = truth.get(round(frame.t * 1000))
                if frame.true_pose is not None and want is not None and newest is not None:
                    err_aligned.append(np.hypot(*(frame.true_pose[:2] - want[:2])))
                    err_newest.append(np.hypot(*(newest.pose[:2] - want[:2])))
        finally:
            plant.close()
    assert len(err_aligned) > 20
    # at ~0.58 m/s the newest pose is ~23 mm behind; the aligned one within a few mm
    assert np.median(err_newest) > 0.015 and np.median(err_aligned) < 0.005, (
        np.median(err_aligned), np.median(err_newest))
    assert plant.stats.vision_extrapolated > 20


def test_a_peer_given_on_the_command_line_is_the_only_one_heard(world):
    from omni_env.protocol.peer import parse_address
    from scripts.sim_server import SimServer

    client, other = udp_socket(), udp_socket(0.2)
    srv = SimServer(SimPlant(world, np.random.default_rng(0)), port=0, client_port=0,
                    peer=parse_address(f"localhost:{client.getsockname()[1]}"))
    th = threading.Thread(target=srv.serve_lockstep, kwargs={"max_steps": 1, "duration": 5.0})
    th.start()
    try:
        other.sendto(control(wref=(1.0, 1.0, 1.0)), srv.address)  # valid, but not the peer
        with pytest.raises(TimeoutError):
            other.recvfrom(2048)
        client.sendto(control(wref=(1.0, 1.0, 1.0)), srv.address)
        assert len(client.recvfrom(2048)[0]) == 96
    finally:
        th.join(5.0)
        client.close()
        other.close()
        srv.close()
    assert srv.stats.foreign == 1 and srv.stats.steps == 1
    for bad in ("9800", "host:", "host:0", "host:70000", "a:b"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_address(bad)
