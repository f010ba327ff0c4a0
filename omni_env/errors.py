"""Errors raised while reading world, robot, maze and log files."""

from __future__ import annotations

from pathlib import Path

__all__ = ["LogFormatError", "WorldFormatError"]


class WorldFormatError(ValueError):
    """A world, obstacles, robot or maze file that cannot be used.

    The message reads ``FILE:LINE: what was expected``, so editors and terminals can jump to it.

    Attributes:
        path: the offending file (None for text that came from no file).
        line: 1-based line number in that file (None when the problem has no single line).
        what: the message without the ``FILE:LINE:`` prefix.
    """

    def __init__(self, path: str | Path | None, line: int | None, what: str) -> None:
        self.path = None if path is None else Path(path)
        self.line = line
        self.what = what
        where = "<string>" if path is None else str(path)
        super().__init__(f"{where}:{'?' if line is None else line}: {what}")


class LogFormatError(ValueError):
    """A run log (``.omnilog``) that cannot be read: ``FILE: what is wrong``."""

    def __init__(self, path: str | Path | None, what: str) -> None:
        self.path = None if path is None else Path(path)
        self.what = what
        super().__init__(f"{'<log>' if path is None else path}: {what}")
