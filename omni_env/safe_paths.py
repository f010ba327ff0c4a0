"""Paths built from untrusted text: file names from world or scene names, references in files.

- ``safe_filename(name)``: a name usable as one path component (no separators, no ``..``, no
  control characters, not empty, at most 100 characters).
- ``inside(path, roots)``: whether ``path`` (symlinks resolved) lies in one of the ``roots``.
- ``output_path(out, name, suffix)``: ``out / safe_filename(name) + suffix``, checked to stay in
  ``out``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

__all__ = ["MAX_NAME", "inside", "output_path", "safe_filename"]

MAX_NAME = 100  # [chars] longest file name made from a name
_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")


def safe_filename(name: str, default: str = "world") -> str:
    """``name`` as a single, harmless path component: every run of characters other than letters,
    digits and ``. _ + -`` becomes ``_``, so does every run of dots (no ``..``), leading and
    trailing dots and underscores are dropped (no hidden files), and the result is cut to ``MAX_NAME`` characters; ``default`` when nothing is left."""
    s = re.sub(r"\.{2,}", "_", _UNSAFE.sub("_", str(name)))
    s = re.sub(r"_{2,}", "_", s).strip("._")[:MAX_NAME].rstrip("._")
    return s or default


def inside(path: str | Path, roots: Iterable[str | Path]) -> bool:
    """Whether ``path``, with symlinks and ``..`` resolved, lies inside one of ``roots``."""
    p = Path(path).resolve()
    return any(p.is_relative_to(Path(r).resolve()) for r in roots)


def output_path(out: str | Path, name: str, suffix: str = "") -> Path:
    """The file ``out/<safe name><suffix>``; ``ValueError`` if it would leave ``out`` (it cannot,
    by construction: a second guard)."""
    p = Path(out) / (safe_filename(name) + suffix)
    if not inside(p, [out]):
        raise ValueError(f"output {p} would leave the output folder {out}")
    return p
