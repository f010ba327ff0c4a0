"""Every file under worlds/ loads, the shipped routes are drivable, and docs/worlds.md's example
is a valid world."""

import re
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from omni_env.maze import parse_maze
from omni_env.robot import default_robot
from omni_env.robot_xml import load_robot
from omni_env.world_xml import load_world, parse_xml, read_text

ROOT = Path(__file__).resolve().parents[1]
WORLDS = ROOT / "worlds"
FILES = sorted(p for p in WORLDS.rglob("*") if p.is_file())


def test_there_are_shipped_worlds():
    names = {p.relative_to(WORLDS).as_posix() for p in FILES}
    for must in ("paper_maze.xml", "empty_room.xml", "corridor.xml", "pillars.xml",
                 "robots/omni3.xml"):
        assert must in names
    assert len([n for n in names if n.startswith("mazes/")]) >= 2
    assert len([n for n in names if n.startswith("suites/train/")]) >= 20
    assert len([n for n in names if n.startswith("suites/test/")]) >= 10


def route_clearance(world) -> float:
    pts = np.vstack([world.start[:2], world.route])
    t = np.linspace(0.0, 1.0, 101)[:, None]
    return min(float(world.clearance(a + (b - a) * t).min()) for a, b in pairwise(pts))


@pytest.mark.parametrize("path", FILES, ids=[p.relative_to(WORLDS).as_posix() for p in FILES])
def test_every_file_loads(path):
    if path.suffix == ".txt":
        w = load_world(path)
        parse_maze(path.read_text())
    else:
        assert path.suffix == ".xml", f"unexpected file {path}"
        root = parse_xml(read_text(path), path).tag
        if root == "robot":
            assert load_robot(path).n_sensors == 6
            return
        assert root == "scene"
        w = load_world(path)
    assert len(w.blocks) > 0 and len(w.walls) >= 4
    assert w.robot == default_robot()
    assert len(w.route) > 0 or w.goal is not None
    if len(w.route):
        assert route_clearance(w) >= w.robot.body_radius


def test_paper_maze():
    w = load_world(WORLDS / "paper_maze.xml")
    x0, y0, x1, y1 = w.bounds
    assert 1.9 <= x1 - x0 <= 2.2 and 1.5 <= y1 - y0 <= 1.8
    assert len(w.blocks) > 4  # inner blocks besides the outer walls
    np.testing.assert_allclose(w.route[-1], w.start[:2])  # a closed loop back to the start
    assert route_clearance(w) >= 0.17
    assert w.robot == default_robot()


def test_corridor_has_a_goal_but_no_route():
    w = load_world(WORLDS / "corridor.xml")
    assert len(w.route) == 0 and w.goal is not None


def test_docs_example_loads(tmp_path):
    text = (ROOT / "docs" / "worlds.md").read_text()
    blocks = re.findall(r"```xml\n(.*?)```", text, flags=re.DOTALL)
    examples = [b for b in blocks if b.lstrip().startswith("<?xml") and "<scene" in b]
    assert examples, "docs/worlds.md needs a complete ```xml scene example"
    path = tmp_path / "example.xml"
    path.write_text(examples[0])
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "omni3.xml").write_bytes((WORLDS / "robots" / "omni3.xml").read_bytes())
    w = load_world(path)
    assert len(w.blocks) >= 4 and len(w.route) >= 1
    robot_examples = [b for b in blocks if "<robot" in b and "<wheels>" in b]
    for k, b in enumerate(robot_examples):
        (tmp_path / f"r{k}.xml").write_text(b)
        load_robot(tmp_path / f"r{k}.xml")


def test_show_and_demo_commands_write_pictures(tmp_path, capsys):
    from scripts import demo, show

    assert show.main([str(WORLDS / "mazes" / "classic_6x6.txt"), "-o", str(tmp_path / "m.png")]) == 0
    assert demo.main(["--out", str(tmp_path / "out"), "--episodes", "1"]) == 0
    assert (tmp_path / "out" / "report.md").is_file()
    out = capsys.readouterr().out
    assert "merged wall lines: 28" in out and "route: 4 waypoints, 4.800 m" in out
    for png in (tmp_path / "m.png", tmp_path / "out" / "paper_maze.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from scripts import cli

    capsys.readouterr()
    assert cli.main(["show", str(tmp_path / "missing.xml")]) == 2  # one line, no traceback
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing.xml' not found" in err
