"""Link failures of the plants that talk to a robot or a remote simulator."""

from __future__ import annotations

__all__ = ["LinkError", "LinkLost", "RobotStalled", "RobotWatchdog", "TelemetryStale"]


class LinkError(RuntimeError):
    """The plant cannot deliver frames; ``reason`` is a short human-readable cause."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class LinkLost(LinkError):
    """No valid frame within the timeout, or the port / socket failed (disconnect)."""


class RobotStalled(LinkError):
    """The wheels do not turn although references ask them to (blocked robot or dead motors)."""


class TelemetryStale(LinkError):
    """The newest telemetry is older than the bound (robot clock against the local clock): the
    link is too slow or queued up, and the robot must not be driven from old data."""


class RobotWatchdog(LinkError):
    """The robot reports its watchdog tripped although commands are being sent: they do not reach
    it (a cut command line, a wrong port direction, a dead transmitter)."""
