"""omni-nav sweep: a small sweep on a local Ray equals omni-nav evaluate, and resumes."""

from __future__ import annotations

import csv
import json

import pytest

from scripts import cli

pytestmark = pytest.mark.slow

WORLD = "mazes/tiny_4x4.txt"


def _rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_sweep_on_local_ray_matches_evaluate_and_resumes(tmp_path, capsys) -> None:
    pytest.importorskip("ray", reason="the ray extra is not installed")
    common = ["--agents", "waypoint,waypoint-body", "--suite", f"{WORLD},corridor.xml",
              "--max-steps", "600", "--plot-worlds", "1"]
    assert cli.main(["evaluate", *common, "--episodes", "3", "--out",
                     str(tmp_path / "eval")]) == 0
    assert cli.main(["sweep", *common, "--episodes", "2", "--chunk", "1", "--workers", "2",
                     "--out", str(tmp_path / "sweep")]) == 0
    out = capsys.readouterr().out
    assert "running on ray (local, 2 CPUs)" in out and "8 episodes run in 8 tasks" in out
    # resume with one more seed: only the 4 new cells run (in this process: same results)
    assert cli.main(["sweep", *common, "--episodes", "3", "--no-ray",
                     "--out", str(tmp_path / "sweep")]) == 0
    assert "4 episodes run in 4 tasks (8 resumed)" in capsys.readouterr().out
    ev, sw = _rows(tmp_path / "eval" / "episodes.csv"), _rows(tmp_path / "sweep" / "episodes.csv")
    assert sw == ev  # the same episodes, metrics and order as evaluate's
    for name in ("summary.md", "trajectories.png", "errors.png"):
        assert (tmp_path / "sweep" / name).is_file()
    meta = json.loads((tmp_path / "sweep" / "summary.json").read_text())["meta"]
    assert meta["episodes_resumed"] == 8
    # resuming with an option that changes the episodes is refused
    assert cli.main(["sweep", *common[:-4], "--max-steps", "100", "--no-ray",
                     "--out", str(tmp_path / "sweep")]) == 2
    assert "other settings (max_steps 600 -> 100)" in capsys.readouterr().err


def test_sweep_checks_its_input_before_any_work(tmp_path, capsys) -> None:
    for argv, what in ((["--agents", "waypiont"], "did you mean 'waypoint'"),
                       (["--train-seeds", "0,x"], "comma list of integers"),
                       (["--suite", "nope"], "suite 'nope'")):
        assert cli.main(["sweep", *argv, "--no-ray", "--out", str(tmp_path / "s")]) == 2
        err = capsys.readouterr().err
        assert what in err and err.count("\n") == 1
    assert not (tmp_path / "s").exists()
