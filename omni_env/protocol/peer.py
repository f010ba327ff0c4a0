"""Pinning the peer of a UDP link: packets from anyone else are counted and ignored.

Every UDP receiver of the links (``sim-server``, the gate, ``UdpPlant``, the vision receiver)
accepts packets from one address only: the one given (``host:port`` on the command line) or else
the first sender of a *valid* packet. A second process on the machine can then neither inject
encoder counts nor take over the state stream. Pure logic, no sockets.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

__all__ = ["PeerPin", "parse_address", "resolve_address"]


def resolve_address(addr: tuple[str, int]) -> tuple[str, int]:
    """``(host, port)`` with the host resolved to its IPv4 address, as ``recvfrom`` reports it."""
    host, port = addr
    try:
        host = socket.gethostbyname(host)
    except OSError:
        pass
    return host, int(port)


def parse_address(text: str) -> tuple[str, int]:
    """``"host:port"`` (or ``":port"`` for 127.0.0.1) -> (host, port); ``ValueError`` otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected HOST:PORT with a port in 1..65535, got {text!r}")
    return host or "127.0.0.1", int(port)


@dataclass
class PeerPin:
    """The one address a receiver accepts packets from.

    ``peer`` given: only that address (host resolved). ``peer`` None: the first sender whose packet
    was valid (``accept`` after ``allowed``) is pinned for good. The receiver counts what is not
    allowed (its ``foreign`` counter).
    """

    peer: tuple[str, int] | None = None

    def __post_init__(self) -> None:
        if self.peer is not None:
            self.peer = resolve_address(self.peer)

    def allowed(self, addr: tuple[str, int]) -> bool:
        """Whether a packet from ``addr`` may be looked at."""
        return self.peer is None or (addr[0], addr[1]) == self.peer

    def accept(self, addr: tuple[str, int]) -> None:
        """A valid packet came from ``addr``: pin it if nobody is pinned yet."""
        if self.peer is None:
            self.peer = (addr[0], int(addr[1]))
