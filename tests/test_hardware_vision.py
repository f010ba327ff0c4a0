"""The hardware path's camera: the robot file's <vision> block in the emulator and Hardware-v0,
late poses fitted and extrapolated to each frame's capture time (real pty, real UDP loopback)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from baselines.waypoint import WaypointNavigator
from omni_env.model.kinematics import wrap_angle
from omni_env.vision import VisionReceiver, _line_fit, unpack_vision
from omni_env.world_xml import load_world, parse_world
from scripts.robot_emulator import Args, make_emulator
from tests.test_hardware import LENIENT, ROOM, ROOT, SLACK, Running, free_udp_port

CAMERA = '<vision latency="0.08" noise_xy="0.004" noise_theta="0.02"/>'


def test_line_fit_is_the_least_squares_line_and_its_variance_factor():
    """Against numpy's polyfit and a Monte-Carlo of the fit's prediction noise."""
    rng = np.random.default_rng(0)
    times = 100.0 + 0.04 * np.arange(5) + rng.uniform(-0.004, 0.004, 5)  # jittered 25 Hz
    poses = rng.normal(size=(5, 3))
    poses[:, 2] = wrap_angle(3.1 + 0.05 * np.arange(5))  # crosses +-pi
    t = times[-1] + 0.07  # a frame 70 ms after the newest capture
    p, factor = _line_fit(times, poses, t)
    for k in range(2):
        assert p[k] == pytest.approx(np.polyval(np.polyfit(times, poses[:, k], 1), t), abs=1e-9)
    assert p[2] == pytest.approx(wrap_angle(3.1 + 0.05 * 4 + 0.05 * 0.07 / 0.04), abs=0.01)
    noise = rng.normal(size=(20000, 5))  # one coordinate, unit-variance noise on every pose
    preds = np.array([np.polyval(np.polyfit(times, n, 1), t) for n in noise[:4000]])
    assert preds.var() == pytest.approx(factor, rel=0.08)
    two = 1.0 + 2 * (0.07 / (times[-1] - times[-2])) * (1 + 0.07 / (times[-1] - times[-2]))
    assert factor < two / 3  # the newest two poses alone: (1 + a)^2 + a^2, 3x the variance


def test_emulator_and_hardware_env_take_the_robot_files_camera(tmp_path):
    path = tmp_path / "room.xml"
    path.write_text(ROOM.replace('<rot_deg z="0"/></robot>', f'<rot_deg z="0"/>{CAMERA}</robot>'))
    world = load_world(path)
    cam = world.robot.vision
    assert (cam.latency, cam.noise_xy, cam.noise_theta) == (0.08, 0.004, 0.02)
    args = Args(world=path)  # the CLI's defaults defer to the file
    assert args.vision_latency is args.vision_noise is args.vision_noise_theta is None
    emu = make_emulator(world, vision_port=free_udp_port(), vision_noise=0.001)
    try:
        assert (emu.vision.latency, emu.vision.noise_xy, emu.vision.noise_theta) == (
            0.08, 0.001, 0.02)  # a flag overrides its value only
    finally:
        emu.close()
    rx = VisionReceiver(0)
    try:
        with Running(world, duration=5.0, vision_port=rx.port, seed=3):
            delays = []
            end = time.monotonic() + 4.0
            while len(delays) < 25 and time.monotonic() < end:
                try:
                    delays.append(time.monotonic() - unpack_vision(rx.sock.recv(64)).t)
                except BlockingIOError:
                    time.sleep(0.002)
    finally:
        rx.close()
    assert len(delays) == 25
    assert min(delays) >= 0.08 - 1e-3 and np.median(delays) < 0.08 + 0.02  # the file's 80 ms


def test_hardware_env_with_a_late_noisy_camera_keeps_its_ground_truth_honest():
    """The shipped camera (60 ms late, 3 mm, 0.01 rad): every frame gets a pose of its own
    capture time; the EKF stays within a centimetre of the emulator's truth, and its error
    against the vision pose is consistent with pose_cov + true_pose_cov."""
    from omni_env.hardware_env import HardwareEnv

    world = parse_world(ROOM, "room.xml")
    vp = free_udp_port()
    with Running(world, vision_port=vp, seed=1) as emu:
        assert (emu.vision.latency, emu.vision.noise_xy, emu.vision.noise_theta) == (
            0.06, 0.003, 0.01)
        truth, tick = {}, emu.fw.tick

        def spy(now):  # the emulator's true pose at each telemetry frame (robot time, ms)
            out = tick(now)
            truth[round(now * 1000)] = emu.fw.pose.copy()
            return out

        emu.fw.tick = spy
        env = HardwareEnv(emu.device, vp, world, preflight_limits=LENIENT, timeout=SLACK,
                          max_age=SLACK, verbose=False)
        nav = WaypointNavigator(world.robot)
        try:
            obs, info = env.reset(seed=0)
            nav.reset()
            rows, done = [], False
            while not done and len(rows) < 400:
                obs, _, terminated, truncated, info = env.step(nav.predict(obs)[0])
                done = terminated or truncated
                rows.append((truth.get(round(env.plant.frame.t * 1000)),
                             env.plant.vision.latest.pose, info))
        finally:
            env.close()
    assert terminated and info["is_success"], info.get("reason")
    aligned, newest, ekf, nees = [], [], [], []
    for true, latest, inf in rows:
        assert np.all(np.isfinite(inf["true_pose_cov"]))  # every step had a vision pose
        assert true is not None
        aligned.append(np.hypot(*(inf["true_pose"][:2] - true[:2])))
        newest.append(np.hypot(*(latest[:2] - true[:2])))
        ekf.append(np.hypot(*(inf["pose_estimate"][:2] - true[:2])))
        e = inf["pose_estimate"] - inf["true_pose"]
        e[2] = wrap_angle(e[2])
        nees.append(e @ np.linalg.solve(inf["pose_cov"] + inf["true_pose_cov"], e))
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))
    print(f"\nvision 60 ms late, 3 mm: truth aligned {1000 * rms(aligned):.1f} mm rms, newest "
          f"pose {1000 * rms(newest):.1f} mm, EKF {1000 * rms(ekf):.1f} mm (max "
          f"{1000 * max(ekf):.1f}), mean NEES against vision {np.mean(nees):.2f}")
    assert len(rows) > 40
    assert rms(aligned) < 0.6 * rms(newest)  # capture-time alignment, not the newest pose
    assert max(ekf) < 0.01
    # 3 dof; steps are correlated, so the bounds are chi2(3)'s 2.5 and 97.5 % points
    assert 0.22 < np.mean(nees) < 9.35


def test_emulator_cli_refuses_a_negative_vision_latency(capsys):
    from scripts.robot_emulator import main

    room = str(ROOT / "worlds" / "empty_room.xml")
    assert main(["--world", room, "--vision-port", "9", "--vision-latency", "-0.1"]) == 2
    err = capsys.readouterr().err
    assert err == ("robot-emulator: vision noise_xy, noise_theta and latency must be >= 0 "
                   "[m, rad, s], got 0.003, 0.01, -0.1\n")  # the file's noise, the flag's latency
