"""The files that ship inside the package: worlds, robots and maze suites.

They live in ``omni_env/worlds/`` (package data of the wheel; a checkout keeps a top-level
``worlds`` symlink to it, so ``worlds/paper_maze.xml`` works from the repository root) and are
found through ``importlib.resources``, never relative to a source tree::

    worlds/            paper_maze.xml, corridor.xml, empty_room.xml, pillars.xml
    worlds/mazes/      micromouse maze texts (classic_6x6.txt, ...)
    worlds/robots/     robot files (omni3.xml)
    worlds/suites/     the evaluation suites, train/maze_000.xml ... and test/...

``find_file`` turns a user's name into a file: a path that exists wins; otherwise a shipped file
of that name (``paper_maze.xml``, ``paper_maze``, ``worlds/corridor.xml``, ``mazes/tiny_4x4.txt``,
``test/maze_003.xml``, ``omni3.xml``), so the same names work from any folder after a plain
``pip install``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["ROBOTS_DIR", "SUITES_DIR", "WORLDS_DIR", "find_file", "shipped_worlds"]


def _package_dir(*parts: str) -> Path:
    """A directory of package data as a real path (the package is installed as files, which
    setuptools wheels always are; a zipped install has no paths to give to the XML readers)."""
    root = resources.files(__package__).joinpath(*parts)
    if not isinstance(root, Path):  # pragma: no cover - zip imports
        raise TypeError(f"omni_env's data must be installed as files, got {root!r}")
    return root


WORLDS_DIR = _package_dir("worlds")
ROBOTS_DIR = WORLDS_DIR / "robots"
SUITES_DIR = WORLDS_DIR / "suites"

# where a bare name is looked up, in order
_SEARCH = (WORLDS_DIR, WORLDS_DIR / "mazes", ROBOTS_DIR, SUITES_DIR)
_SUFFIXES = ("", ".xml", ".txt")


def find_file(name: str | Path) -> Path:
    """The file a user means by ``name``: the path itself when it exists, else the shipped file of
    that name (see the module docstring); the path unchanged when neither exists, so that the
    reader reports it as missing."""
    path = Path(name)
    if path.exists() or path.is_absolute():
        return path
    parts = path.parts
    if parts and parts[0] == "worlds":  # the checkout's spelling, from any folder
        parts = parts[1:]
    if not parts:
        return path
    rel = Path(*parts)
    for folder in _SEARCH:
        for suffix in _SUFFIXES if not rel.suffix else ("",):
            candidate = folder / rel.with_name(rel.name + suffix)
            if candidate.is_file():
                return candidate
    return path


def shipped_worlds() -> list[str]:
    """Names of the shipped worlds and maze texts (suites and robots left out), sorted."""
    names = [p.name for p in WORLDS_DIR.glob("*.xml")]
    names += [f"mazes/{p.name}" for p in (WORLDS_DIR / "mazes").glob("*.txt")]
    return sorted(names)
