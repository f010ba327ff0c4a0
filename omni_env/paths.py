"""Where the shipped data lives: ``WORLDS_DIR``, the worlds and robot files of the checkout."""

from __future__ import annotations

from pathlib import Path

__all__ = ["WORLDS_DIR"]

WORLDS_DIR = Path(__file__).resolve().parent.parent / "worlds"
