"""A pseudo-terminal relay between the gate and a robot device, for link faults (tests, figures).

``PtyRelay(device)`` opens the robot's device (e.g. ``robot-emulator``'s pty) and offers a new pty
(``relay.device``) that forwards both ways. While running it can

- throttle the robot -> gate direction to ``throttle`` bytes per second (``None``: unthrottled), as
  a slow or congested link does: telemetry queues up and arrives late;
- cut the gate -> robot direction (``cut_commands = True``): the robot gets no more commands, as
  with a broken TX line.
"""

from __future__ import annotations

import os
import select
import termios
import threading
import time
import tty

__all__ = ["PtyRelay"]


class PtyRelay:
    """Forward bytes between ``device`` and a new pty (see the module docstring)."""

    def __init__(self, device: str) -> None:
        self.robot = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.robot, termios.TCSANOW)
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave, termios.TCSANOW)
        os.set_blocking(self.master, False)
        self.device = os.ttyname(self.slave)
        self.throttle: float | None = None  # [B/s] robot -> gate
        self.cut_commands = False
        self.throttle_start: float | None = None  # time.monotonic() the throttle began
        self._queue = bytearray()
        self._credit = 0.0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def set_throttle(self, rate: float | None) -> None:
        self.throttle_start = time.monotonic()
        self.throttle = rate

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            try:
                r, _, _ = select.select([self.robot, self.master], [], [], 0.002)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            if self.robot in r:
                try:
                    self._queue += os.read(self.robot, 4096)
                except (BlockingIOError, OSError):
                    pass
            if self.master in r:
                try:
                    data = os.read(self.master, 4096)
                except (BlockingIOError, OSError):
                    data = b""
                if data and not self.cut_commands:
                    try:
                        os.write(self.robot, data)
                    except OSError:
                        pass
            if self.throttle is None:
                n = len(self._queue)
            else:
                self._credit = min(self._credit + self.throttle * (now - last), 64.0)
                n = min(int(self._credit), len(self._queue))
                self._credit -= n
            last = now
            if n:
                try:
                    k = os.write(self.master, bytes(self._queue[:n]))
                except OSError:
                    k = 0
                del self._queue[:k]

    def close(self) -> None:
        self._stop.set()
        self.thread.join(1.0)
        for fd in (self.robot, self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
