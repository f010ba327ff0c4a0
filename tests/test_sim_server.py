"""The SimTwo UDP link on real loopback sockets: a client written from the byte layout drives
``omni-nav sim-server``; ``UdpPlant`` in lockstep reproduces an in-process ``SimPlant``."""

from __future__ import annotations

import itertools
import math
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from omni_env.env import OmniNavEnv
from omni_env.protocol.simtwo import wire_rim_speeds
from omni_env.sim_plant import SimPlant
from omni_env.world_xml import load_world

ROOT = Path(__file__).resolve().parents[1]
ROOM = """<scene name="room">
  <obstacles>
    <cuboid><size x="2.0" y="0.02" z="0.15"/><pos x="1.0" y="0.0" z="0.075"/></cuboid>
    <cuboid><size x="2.0" y="0.02" z="0.15"/><pos x="1.0" y="1.2" z="0.075"/></cuboid>
    <cuboid><size x="0.02" y="1.2" z="0.15"/><pos x="0.0" y="0.6" z="0.075"/></cuboid>
    <cuboid><size x="0.02" y="1.2" z="0.15"/><pos x="2.0" y="0.6" z="0.075"/></cuboid>
  </obstacles>
  <robot><pos x="0.4" y="0.4"/><rot_deg z="0"/></robot>
  <route><waypoint x="1.2" y="0.4"/><waypoint x="1.2" y="0.8"/></route>
</scene>
"""

# the byte layout, written out independently of omni_env.protocol
STATE = struct.Struct("<ii6f4i8f4f")  # id, Number, x y teta vt vn w, Odos[4], IR[8], ball[4]
CONTROL = struct.Struct("<4f4f4B4f")  # U[4], Wref[4], num kick1 kick2 flags, x y z teta


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("worlds") / "room.xml"
    p.write_text(ROOM)
    return p


class Server:
    """``omni-nav sim-server`` in a subprocess on an ephemeral loopback port."""

    def __init__(self, world: Path, *extra: str) -> None:
        cmd = [sys.executable, "-m", "scripts.cli", "sim-server", "--world", str(world),
               "--port", "0", "--client-port", "0", *extra]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert "listening on 127.0.0.1:" in line, line
        self.port = int(line.split("127.0.0.1:")[1].split()[0])
        self.address = ("127.0.0.1", self.port)

    def finish(self, timeout: float = 10.0) -> str:
        """Wait for the bounded run to end (killed after ``timeout``); its stdout."""
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        return out


def client_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(5.0)
    return s


def exchange(sock, address, wref=(0.0, 0.0, 0.0), num=0, flags=0, pose=(0.0, 0.0, 0.0)):
    sock.sendto(CONTROL.pack(0, 0, 0, 0, *wref, 0, num, 0, 0, flags, pose[0], pose[1], 0.0,
                             pose[2]), address)
    data, _ = sock.recvfrom(2048)
    assert len(data) == 96
    return STATE.unpack(data)


def test_independent_client_drives_the_server(room):
    server = Server(room, "--max-steps", "25", "--seed", "3", "--no-slip")  # exact eq. 13
    sock = client_socket()
    try:
        sock.sendto(b"\x00" * 10, server.address)  # wrong size: ignored
        sock.sendto(b"\x00" * 96, server.address)  # a state-sized packet: ignored
        s = exchange(sock, server.address, num=1, pose=(0.5, 0.6, math.pi / 2))  # teleport
        assert s[0] == 0x5DB0 and s[1] == 0
        assert s[2:5] == pytest.approx((0.5, 0.6, math.pi / 2), abs=1e-6)
        assert s[8:12] == (0, 0, 0, 0)
        ir = s[12:20]
        assert ir[6] == ir[7] == 0.0 and all(0.07 <= d <= 1.0 or d == 0.0 for d in ir)
        assert s[20:24] == (0.0, 0.0, 0.0, 0.0)
        # SimTwo's Omni3 wheels at (-60, 60, 180) deg: rim speeds (+v, -v, 0) drive forward
        # (the robot faces +y here); Wref is rad/s: v / r with r = 0.04 m
        v = 0.2
        odo = np.zeros(3)
        for k in range(25):
            s = exchange(sock, server.address, wref=(v / 0.04, -v / 0.04, 0.0))
            assert s[1] == k + 1
            odo += s[8:11]
        assert s[11] == 0  # Odos[3] unused
        # eq. 13 inverted: forward speed = wheel 1 rim speed / cos(30 deg) (--no-slip)
        travel = odo[0] * (2 * math.pi * 0.04 / 1000) / math.cos(math.radians(30))
        assert s[3] - 0.6 == pytest.approx(travel, abs=0.002)
        vmax = v / math.cos(math.radians(30))  # forward speed once the motors caught up
        assert 0.9 * vmax * 25 * 0.04 < s[3] - 0.6 < vmax * 25 * 0.04
        assert s[2] == pytest.approx(0.5, abs=1e-3)
        assert s[5] == pytest.approx(vmax, rel=0.02)  # vt, forward speed
        assert odo[2] == 0 and abs(odo[0] + odo[1]) <= 1
    finally:
        sock.close()
        out = server.finish()
    assert "25 steps" in out and "2 bad packets ignored" in out


class WireRefs:
    """An in-process plant whose references are rounded as the UDP link rounds them (float32
    rad/s): what is comparable between the link and the in-process simulator."""

    def __init__(self, plant: SimPlant) -> None:
        self.plant = plant
        self.radius = plant.robot.wheels.radius

    def reset(self, pose=None):
        return self.plant.reset(pose)

    def step(self, refs):
        return self.plant.step(wire_rim_speeds(refs, self.radius))

    @property
    def ir_true(self):
        return self.plant.ir_true


def test_udp_plant_lockstep_matches_in_process(room):
    """Same seed, same navigator, same rounded references: frames, estimates and observations
    bit-identical (the 1e-9 asked for, and more), the true pose equal to float32 resolution."""
    from baselines.waypoint import WaypointNavigator
    from omni_env.plants import UdpPlant

    world = load_world(room)
    steps = 150
    server = Server(room, "--max-steps", str(steps), "--seed", "11")
    udp = UdpPlant(server.address, listen_port=0, robot=world.robot, timeout=5.0)
    env_udp = OmniNavEnv(world, plant=udp)
    env_mem = OmniNavEnv(world, plant=WireRefs(SimPlant(world, np.random.default_rng(11))))
    nav = WaypointNavigator(world.robot)
    try:
        obs_u, _ = env_udp.reset(seed=0)
        obs_m, _ = env_mem.reset(seed=0)
        np.testing.assert_array_equal(obs_u, obs_m)
        nav.reset()
        for k in range(steps):
            a, _ = nav.predict(obs_m)
            obs_m, _, term_m, _, info_m = env_mem.step(a)
            obs_u, _, term_u, _, info_u = env_udp.step(a)
            f_u, f_m = env_udp.last_frame, env_mem.last_frame
            assert np.array_equal(f_u.encoders, f_m.encoders)
            assert np.array_equal(f_u.ir, f_m.ir, equal_nan=True)
            np.testing.assert_array_equal(obs_u, obs_m)  # bit for bit (so also to 1e-9)
            np.testing.assert_array_equal(info_u["pose_estimate"], info_m["pose_estimate"])
            np.testing.assert_array_equal(info_u["pose_cov"], info_m["pose_cov"])
            np.testing.assert_allclose(info_u["true_pose"], info_m["true_pose"], rtol=0,
                                       atol=1e-6)
            assert info_u["waypoint_index"] == info_m["waypoint_index"]
            if term_m:
                break
        assert term_m and term_u and info_m["waypoint_index"] == 2  # the route was driven
        assert udp.stats.exact_ir > 0 and udp.stats.inexact_ir == 0
    finally:
        env_udp.close()
        server.proc.kill()
        server.finish()


def test_realtime_mode_streams_at_25hz(room):
    from omni_env.plants import UdpPlant

    server = Server(room, "--realtime", "--duration", "1.2", "--no-slip")  # no lateral drift
    udp = UdpPlant(server.address, listen_port=0, timeout=2.0)
    try:
        f0 = udp.reset()
        frames = [udp.step(np.array([0.2, -0.2, 0.0])) for _ in range(15)]
        seqs = [f.seq for f in frames]
        assert all(b > a for a, b in itertools.pairwise(seqs))  # fresh states, in order
        assert frames[-1].true_pose[1] > f0.true_pose[1] - 1e-6  # it moved (forward = +x)
        assert frames[-1].true_pose[0] > f0.true_pose[0] + 0.02
    finally:
        udp.close()
        server.finish()


def test_udp_plant_times_out_without_server():
    from omni_env.plants import LinkLost, UdpPlant

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # a port that never answers
    udp = UdpPlant(s.getsockname(), listen_port=0, timeout=0.2)
    try:
        with pytest.raises(LinkLost, match="no state packet"):
            udp.step(np.zeros(3))
    finally:
        udp.close()
        s.close()


def test_in_thread_server_counts_bad_packets(room):
    from scripts.sim_server import SimServer

    world = load_world(room)
    srv = SimServer(SimPlant(world, np.random.default_rng(0)), port=0, client_port=0)
    th = threading.Thread(target=srv.serve_lockstep, kwargs={"max_steps": 1, "duration": 5.0})
    th.start()
    sock = client_socket()
    try:
        sock.sendto(b"\x01" * 51, srv.address)
        s = exchange(sock, srv.address, wref=(1.0, 1.0, 1.0))
        assert s[1] == 1 and srv.stats.bad_packets == 1 and srv.stats.steps == 1
    finally:
        th.join(5.0)
        sock.close()
        srv.close()


def test_udp_plant_ignores_bad_state_packets_and_reads_simtwo_values():
    """A SimTwo-like peer: answers with a wrong-id packet, junk, then a state whose IR values
    are not ADC-quantized (SimTwo's own) and one 'no reading'."""
    from omni_env.plants import UdpPlant

    peer = client_socket()
    udp = UdpPlant(peer.getsockname(), listen_port=0, timeout=5.0)

    def answer():
        data, addr = peer.recvfrom(2048)
        assert len(data) == 52 and CONTROL.unpack(data)[4:7] == pytest.approx((5.0, -5.0, 0.0))
        peer.sendto(STATE.pack(0x1234, *[0] * 23), addr)  # wrong id
        peer.sendto(b"\x00" * 12, addr)  # wrong size
        ir = (0.3, 0.0, 0.55, 0.123456, 0.9, 0.2, 0.0, 0.0)
        peer.sendto(STATE.pack(0x5DB0, 42, 1.0, 2.0, 0.5, 0, 0, 0, 7, -7, 3, 0, *ir, 0, 0, 0, 0),
                    addr)

    th = threading.Thread(target=answer)
    th.start()
    try:
        frame = udp.step(np.array([0.2, -0.2, 0.0]))  # 0.2 m/s / 0.04 m = 5 rad/s
    finally:
        th.join(5.0)
        udp.close()
        peer.close()
    assert udp.stats.bad_packets == 2
    assert frame.seq == 42 and frame.t == pytest.approx(42 * 0.04)
    assert list(frame.encoders) == [7, -7, 3]
    np.testing.assert_allclose(frame.true_pose, [1.0, 2.0, 0.5], atol=1e-7)
    assert np.isnan(frame.ir[1]) and frame.ir_adc[1] == 0
    np.testing.assert_allclose(frame.ir[[0, 2, 3, 4, 5]], [0.3, 0.55, 0.123456, 0.9, 0.2],
                               rtol=1e-6)
    assert udp.stats.inexact_ir >= 4  # unquantized values are taken as they come
