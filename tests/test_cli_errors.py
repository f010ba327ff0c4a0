"""User errors are one line on stderr, exit code 2, no traceback, before any work starts."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import ROOT

from scripts import cli

CASES = [
    (["paper", "--world", "worlds/nope.xml"], "world file 'worlds/nope.xml' not found"),
    (["evaluate", "--agents", "waypiont"], "unknown agent 'waypiont' (did you mean 'waypoint'?)"),
    (["gate", "--port", "/dev/ttyUSB0"], "cannot open serial port /dev/ttyUSB0"),
    (["show", "nope.xml"], "world file 'nope.xml' not found"),
    (["evaluate", "--suite", "nope"], "suite 'nope': no world files"),
    (["evaluate", "--agents", "ppo", "--model", "nope.zip"], "model 'nope.zip' not found"),
    (["evaluate", "--episodes", "0"], "--episodes must be >= 1"),
    (["train", "--env-id", "OmniEnv/Nope-v0"], "unknown env id 'OmniEnv/Nope-v0'"),
    (["train", "--action-mode", "velocity"], "unknown action mode 'velocity'"),
    (["record", "--env-kwargs", "rows=4"], "OmniEnv/Nav-v0 does not take {'rows': 4}"),
    (["record", "--env-kwargs", "noequals"], "expected KEY=VALUE"),
    (["localization-report", "--world", "nope.xml"], "world file 'nope.xml' not found"),
]


@pytest.mark.parametrize(("argv", "message"), CASES, ids=[" ".join(c[0][:2]) for c in CASES])
def test_user_errors_are_one_line(argv, message, capsys, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"omni-nav {argv[0]}: ") and message in err
    assert err.count("\n") == 1, err
    assert not list(tmp_path.iterdir())  # nothing written: no work started


def test_a_bad_maze_file_names_its_line(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("o---o\n| x |\no---o\n")
    assert cli.main(["show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:2:" in err and err.count("\n") == 1


def test_the_installed_entry_point_prints_no_traceback(tmp_path) -> None:
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy"}
    proc = subprocess.run([sys.executable, "-m", "scripts.cli", "paper", "--world",
                           "worlds/nope.xml"], cwd=tmp_path, env={**env, "PYTHONPATH": str(ROOT)},
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1


def test_a_bug_still_shows_its_traceback(monkeypatch) -> None:
    from scripts import show

    def boom(argv):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(show, "main", boom)
    with pytest.raises(ZeroDivisionError):
        cli.main(["show", "paper_maze.xml"])
