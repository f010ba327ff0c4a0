"""Subprocess runs of ``omni-nav evaluate`` (tiny) and ``omni-nav paper`` (short)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

from conftest import ROOT


def omni_nav(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg", SDL_VIDEODRIVER="dummy")
    return subprocess.run([sys.executable, "-m", "scripts.cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300, check=False)


def test_evaluate_tiny(tmp_path):
    out = tmp_path / "eval"
    p = omni_nav("evaluate", "--agents", "waypoint,ppo", "--suite", "test", "--max-worlds", "2",
                 "--episodes", "1", "--max-steps", "75", "--out", str(out))
    assert p.returncode == 0, p.stderr
    for name in ("episodes.csv", "summary.json", "summary.md", "trajectories.png", "errors.png"):
        assert (out / name).is_file(), name
    with open(out / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["agent"], r["world"]) for r in rows] == [
        ("waypoint", "test/maze_000"), ("waypoint", "test/maze_001"),
        ("ppo", "test/maze_000"), ("ppo", "test/maze_001"),
    ]
    assert all(int(r["steps"]) <= 75 for r in rows)
    summary = json.loads((out / "summary.json").read_text())["summary"]
    assert set(summary) == {"waypoint", "ppo"} and summary["waypoint"]["episodes"] == 2
    assert "| waypoint |" in p.stdout and "EKF pos RMSE [m]" in p.stdout


def test_evaluate_rejects_unknown_agent(tmp_path):
    p = omni_nav("evaluate", "--agents", "telepathy", "--suite", "paper", "--episodes", "1",
                 "--out", str(tmp_path))
    assert p.returncode != 0 and "unknown agent 'telepathy'" in p.stderr


def test_paper_short(tmp_path):
    p = omni_nav("paper", "--max-steps", "100", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    for name in ("fig3_trajectory.png", "fig4_error.png", "paper.json"):
        assert (tmp_path / name).is_file(), name
    report = json.loads((tmp_path / "paper.json").read_text())
    assert report["duration_s"] == 100 * 0.04
    assert not report["success"]  # 4 s is not enough for the 4.8 m route
    assert 0 < report["rmse_ekf"]["position_m"] < 0.05
    assert "RMSE" in p.stdout and "odometry" in p.stdout
