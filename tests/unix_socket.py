"""A datagram socket standing in for systemd's notify or journal socket in tests."""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Iterator


@contextlib.contextmanager
def bound_datagram_socket(path: str, timeout_s: float = 5.0) -> Iterator[socket.socket]:
    """AF_UNIX SOCK_DGRAM bound to `path` (receives what the code under test sends)."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(timeout_s)
    try:
        yield sock
    finally:
        sock.close()
