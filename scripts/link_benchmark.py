"""Timing of the serial link against the robot emulator on a real pty (a figure, not a test).

Runs the emulator (firmware + simulator at 25 Hz, in its own process, as the robot is its own
device) and the hardware env with the
WaypointNavigator on the gate side for ``seconds`` (after a 1 s warm-up), and reports:

- the 25 Hz loop's period jitter, ``|interval - 40 ms|``, p50 / p99 / max, at the robot (when
  telemetry frames are written) and at the gate (when they are decoded; intervals across an episode
  reset, when the route is done and the env restarts, are left out);
- the frame-to-command latency at the gate: from a telemetry frame's arrival to the command sent
  in answer (localizer + observation + agent + encoding);
- the round trip seen by the robot: from writing a telemetry frame to receiving the command.

``run_link_benchmark(...)`` returns the figures as a dict (``scripts/benchmark.py`` can call it);
``python scripts/link_benchmark.py [--seconds 10]`` prints them. Target: p99 jitter < 2 ms.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

__all__ = ["Args", "format_figures", "main", "run_link_benchmark"]


@dataclass
class Args:
    """Options of the link benchmark."""

    world: Path | None = None
    """world file (default: worlds/empty_room.xml)"""
    seconds: float = 10.0
    """how long to run [s]"""
    seed: int = 0
    """emulator seed"""
    rt_priority: int = 10
    """SCHED_FIFO priority of the emulator's loop (the robot's MCU is never preempted); 0 = off"""
    gate_rt_priority: int = 0
    """SCHED_FIFO priority of the gate side's loop; 0 = normal scheduling"""


def _stats_ms(x: np.ndarray) -> dict[str, float]:
    x = np.asarray(x, dtype=np.float64) * 1000.0
    if len(x) == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max()), "n": len(x)}


def _emulator_process(conn, world, seed: int, vision_port: int, duration: float,
                      rt_priority: int) -> None:
    """Child process: run the emulator; send its device path, then its timing log."""
    from scripts.robot_emulator import make_emulator

    emu = make_emulator(world, seed=seed, vision_port=vision_port, rt_priority=rt_priority)
    th = threading.Thread(target=emu.run, args=(duration,), daemon=True)
    th.start()
    conn.send(emu.device)
    conn.poll(duration)  # until the parent says stop
    emu.stop()
    th.join(2.0)
    conn.send({"ticks": emu.log.ticks, "commands": emu.log.commands})
    emu.close()


def run_link_benchmark(world: str | Path | None = None, seconds: float = 10.0,
                       seed: int = 0, rt_priority: int = 10,
                       gate_rt_priority: int = 0) -> dict[str, dict[str, float]]:
    """Drive the emulated robot for ``seconds`` and measure the link timing (module docstring).

    Returns ``{"robot_jitter", "gate_jitter", "frame_to_command", "robot_round_trip"}``, each
    ``{"p50", "p99", "max"}`` in milliseconds and ``"n"`` samples.
    """
    from baselines.waypoint import WaypointNavigator
    from omni_env import WORLDS_DIR
    from omni_env.hardware_env import HardwareEnv
    from omni_env.world_xml import load_world

    w = load_world(world if world is not None else WORLDS_DIR / "empty_room.xml")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    vp = s.getsockname()[1]
    s.close()
    # the robot is another device: run its emulator in its own process (no shared GIL)
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_emulator_process,
                       args=(child, w, seed, vp, seconds + 5.0, rt_priority), daemon=True)
    proc.start()
    device = parent.recv()
    env = HardwareEnv(device, vp, w, preflight=False, verbose=False)
    nav = WaypointNavigator(w.robot)
    plant = env.plant
    latency: list[float] = []
    old_policy = None
    if gate_rt_priority > 0:
        try:
            old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(gate_rt_priority))
        except (OSError, AttributeError):
            old_policy = None
    try:
        obs, _ = env.reset(seed=seed)
        nav.reset()
        for _ in range(25):  # warm-up (first-call compilation in the pipeline), not measured
            obs, *_ = env.step(nav.predict(obs)[0])
        t_start = time.monotonic()
        segments = [len(plant.arrivals)]  # episode boundaries: intervals across a reset excluded
        gate_iv: list[np.ndarray] = []
        resets: list[tuple[float, float]] = []
        while time.monotonic() - t_start < seconds:
            frame_time = plant.last_arrival
            action, _ = nav.predict(obs)
            obs, _, terminated, truncated, _ = env.step(action)
            latency.append(plant.last_command_time - frame_time)
            if terminated or truncated:
                gate_iv.append(np.diff(np.unique(plant.arrivals[segments[-1]:])))
                t_reset = time.monotonic()
                obs, _ = env.reset(seed=seed)
                resets.append((t_reset, time.monotonic()))
                nav.reset()
                segments.append(len(plant.arrivals))
        gate_iv.append(np.diff(np.unique(plant.arrivals[segments[-1]:])))
    finally:
        if old_policy is not None:
            os.sched_setscheduler(0, *old_policy)
        env.close()
        parent.send("stop")
        log = parent.recv() if parent.poll(5.0) else {"ticks": [], "commands": []}
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()
    T = w.robot.period
    ticks = np.array(log["ticks"])
    ticks = ticks[ticks >= t_start]
    robot_iv = np.diff(ticks)
    cmds = np.array(log["commands"])
    cmds = cmds[cmds >= t_start]
    idx = np.searchsorted(ticks, cmds) - 1
    ok = idx >= 0
    round_trip = cmds[ok] - ticks[idx[ok]]
    gate = np.concatenate(gate_iv) if gate_iv else np.zeros(0)
    return {
        "robot_jitter": _stats_ms(np.abs(robot_iv - T)),
        "gate_jitter": _stats_ms(np.abs(gate - T)),
        "frame_to_command": _stats_ms(np.array(latency)),
        "robot_round_trip": _stats_ms(round_trip),
    }


def format_figures(fig: dict[str, dict[str, float]]) -> str:
    names = {
        "robot_jitter": "period jitter at the robot",
        "gate_jitter": "period jitter at the gate",
        "frame_to_command": "frame-to-command latency (gate)",
        "robot_round_trip": "telemetry-to-command round trip (robot)",
    }
    rows = [f"{'':42s} {'p50':>8s} {'p99':>8s} {'max':>8s}   [ms]"]
    for k, label in names.items():
        v = fig[k]
        rows.append(f"{label:42s} {v['p50']:8.3f} {v['p99']:8.3f} {v['max']:8.3f}   n={v['n']}")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, prog="link_benchmark")
    fig = run_link_benchmark(args.world, args.seconds, args.seed, args.rt_priority,
                             args.gate_rt_priority)
    print(f"serial link timing, {args.seconds:.0f} s against the robot emulator (25 Hz, pty; "
          f"SCHED_FIFO emulator {args.rt_priority or 'off'}, gate {args.gate_rt_priority or 'off'}):")
    print(format_figures(fig))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
