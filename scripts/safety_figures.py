"""Timing of the safety paths against the robot emulator on real ptys (figures, not tests).

- SIGTERM to the stop frame: ``omni-nav gate`` (and a process running ``Hardware-v0``) is driving
  the emulated robot; the time from ``kill -TERM`` to the first command frame with the stop flag
  arriving at the robot (measured on the emulator's receive path).
- Stale telemetry: the robot -> gate direction throttled to 500 B/s (``scripts/pty_relay.py``);
  the time from the throttle to the truncation, and how far past the bound (2 periods) the
  detected frame was when it arrived.
- The robot's watchdog: the command direction cut; the time to the "robot watchdog" truncation.

``python scripts/safety_figures.py [--repeats 10]`` prints p50 / max of each in milliseconds.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

ROOT = Path(__file__).resolve().parents[1]
WORLD = ROOT / "worlds" / "empty_room.xml"

__all__ = ["Args", "main", "sigterm_to_stop", "stale_detection", "watchdog_detection"]


class _Robot:
    """The emulator in a thread, with the arrival time of the first stop frame recorded."""

    def __init__(self, seed: int) -> None:
        from omni_env.world_xml import load_world
        from scripts.robot_emulator import make_emulator

        self.world = load_world(WORLD)
        self.emu = make_emulator(self.world, seed=seed)
        self.stop_times: list[float] = []
        self.armed = False
        receive = self.emu.fw.receive

        def spy(data, now):
            receive(data, now)
            cmd = self.emu.fw.last_cmd
            if self.armed and cmd is not None and cmd.stop and not self.stop_times:
                self.stop_times.append(time.monotonic())

        self.emu.fw.receive = spy
        self.thread = threading.Thread(target=self.emu.run, args=(120.0,), daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.emu.stop()
        self.thread.join(2.0)
        self.emu.close()


_HW_CHILD = textwrap.dedent("""
    import sys, numpy as np
    from omni_env.hardware_env import HardwareEnv
    env = HardwareEnv(sys.argv[1], None, sys.argv[2], preflight=False, verbose=False)
    env.reset(options={"pose": env.world.start})
    print("driving", flush=True)
    while True:
        env.step(np.array([0.3, -0.3, 0.0]))
""")


def sigterm_to_stop(which: str = "gate", seed: int = 0) -> float:
    """[s] from SIGTERM to the first stop frame at the robot, for ``which`` in {gate, hardware}."""
    import socket
    import struct

    robot = _Robot(seed)
    try:
        if which == "gate":
            cmd = [sys.executable, "-m", "scripts.cli", "gate", "--port", robot.emu.device,
                   "--udp-port", "0", "--client-port", "0", "--no-keys"]
        else:
            cmd = [sys.executable, "-c", _HW_CHILD, robot.emu.device, str(WORLD)]
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                text=True)
        line = proc.stdout.readline()
        if which == "gate":  # a client drives the robot through the gate
            port = int(line.rsplit(":", 1)[1])
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            for _ in range(15):
                s.sendto(struct.pack("<4f4f4B4f", 0, 0, 0, 0, 7.5, -7.5, 0, 0, 0, 0, 0, 0, 0, 0,
                                     0, 0), ("127.0.0.1", port))
                time.sleep(0.04)
            s.close()
        else:
            time.sleep(0.5)
        if not robot.emu.fw.enabled:
            raise RuntimeError(f"{which}: the robot is not being driven")
        robot.armed = True
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        end = t0 + 2.0
        while not robot.stop_times and time.monotonic() < end:
            time.sleep(0.0005)
        proc.wait(10)
        return robot.stop_times[0] - t0 if robot.stop_times else float("inf")
    finally:
        if proc.poll() is None:
            proc.kill()
        robot.close()


def _drive_until_truncated(env, refs, fault) -> tuple[float, str, float]:
    env.reset(options={"pose": env.world.start})
    for _ in range(10):
        env.step(refs)
    t0 = time.monotonic()
    fault()
    for _ in range(200):
        *_, truncated, info = env.step(refs)
        if truncated:
            return time.monotonic() - t0, info["reason"], info["link"]["max_age_ms"]
    return float("inf"), "", 0.0


def stale_detection(seed: int = 0, rate: float = 500.0) -> tuple[float, float]:
    """([s] from throttling the telemetry to ``rate`` B/s to the truncation, [s] by which the
    detected frame's age exceeded the bound when it arrived)."""
    from omni_env.hardware_env import HardwareEnv
    from scripts.pty_relay import PtyRelay

    robot = _Robot(seed)
    relay = PtyRelay(robot.emu.device)
    env = HardwareEnv(relay.device, None, robot.world, preflight=False, verbose=False,
                      timeout=1.0)
    try:
        dt, reason, max_age_ms = _drive_until_truncated(env, np.zeros(3),
                                                        lambda: relay.set_throttle(rate))
        if "stale" not in reason:
            raise RuntimeError(f"expected a stale-telemetry truncation, got {reason!r}")
        return dt, max_age_ms / 1000.0 - env.plant.max_age
    finally:
        env.close()
        relay.close()
        robot.close()


def watchdog_detection(seed: int = 0) -> float:
    """[s] from cutting the command line to the robot-watchdog truncation."""
    from omni_env.hardware_env import HardwareEnv
    from scripts.pty_relay import PtyRelay

    robot = _Robot(seed)
    relay = PtyRelay(robot.emu.device)
    env = HardwareEnv(relay.device, None, robot.world, preflight=False, verbose=False,
                      timeout=1.0)
    try:
        dt, reason, _ = _drive_until_truncated(env, np.array([0.3, -0.3, 0.0]),
                                               lambda: setattr(relay, "cut_commands", True))
        if "watchdog" not in reason:
            raise RuntimeError(f"expected a watchdog truncation, got {reason!r}")
        return dt
    finally:
        env.close()
        relay.close()
        robot.close()


@dataclass
class Args:
    """Options of the safety timing figures."""

    repeats: int = 10


def _row(name: str, x: list[float]) -> str:
    a = np.array(x) * 1000.0
    return f"{name:52s} p50 {np.median(a):7.1f}  max {a.max():7.1f} ms  (n={len(a)})"


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="safety_figures")
    n = args.repeats
    print(_row("SIGTERM -> stop frame at the robot (gate)",
               [sigterm_to_stop("gate", k) for k in range(n)]), flush=True)
    print(_row("SIGTERM -> stop frame at the robot (Hardware-v0)",
               [sigterm_to_stop("hardware", k) for k in range(n)]), flush=True)
    stale = [stale_detection(k) for k in range(n)]
    print(_row("throttle to 500 B/s -> stale-telemetry truncation", [s[0] for s in stale]))
    print(_row("stale frame's age beyond the 80 ms bound at arrival", [s[1] for s in stale]))
    print(_row("command line cut -> robot-watchdog truncation",
               [watchdog_detection(k) for k in range(n)]), flush=True)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
