"""Link failures of the plants that talk to a robot or a remote simulator."""

from __future__ import annotations

__all__ = ["LinkError", "LinkLost", "RobotStalled"]


class LinkError(RuntimeError):
    """The plant cannot deliver frames; ``reason`` is a short human-readable cause."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class LinkLost(LinkError):
    """No valid frame within the timeout, or the port / socket failed (disconnect)."""


class RobotStalled(LinkError):
    """The wheels do not turn although references ask them to (blocked robot or dead motors)."""
