"""A small MAVLink router for tests, as mavlink-router routes on a companion computer: one
UDP port that several endpoints share (the autopilot's telemetry, Fathom's ground-station
link, a ground station). Each (system, component) is learned from the peer it came from; a
frame with a target goes only to the peer(s) that announced that target (component 0: every
component of the system), a frame without one to every other peer. So a ground station on
the hub sees the autopilot and Fathom on one link — the shared link of
docs/ground-station.md — and Fathom's requests and the autopilot's never cross."""

from __future__ import annotations

import select
import socket
import threading
from typing import Any

from protocol.mavlink.dialect import mavlink2

Addr = tuple[str, int]


class Hub:
    """Route datagrams among the peers heard on one UDP port (plus `static` ones)."""

    def __init__(self, static: list[Addr] | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port: int = self.sock.getsockname()[1]
        self.peers: list[Addr] = list(static or [])
        self.where: dict[tuple[int, int], Addr] = {}  # (sys, comp) → the peer it came from
        self._parsers: dict[Addr, Any] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Hub:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self.sock.close()

    def _targets(self, src: Addr, msg: Any) -> list[Addr]:
        system = getattr(msg, "target_system", None)
        if not isinstance(system, int) or system == 0:
            return [p for p in self.peers if p != src]
        component = getattr(msg, "target_component", 0)
        hits = {addr for (s, c), addr in self.where.items()
                if s == system and (component == 0 or c == component)}
        return [p for p in self.peers if p in hits and p != src]

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.sock], [], [], 0.1)
            if not ready:
                continue
            data, src = self.sock.recvfrom(65535)
            if src not in self.peers:
                self.peers.append(src)
            parser = self._parsers.setdefault(src, mavlink2.MAVLink(None))
            parser.robust_parsing = True
            for msg in parser.parse_buffer(data) or []:
                self.where[(msg.get_srcSystem(), msg.get_srcComponent())] = src
                for dst in self._targets(src, msg):
                    self.sock.sendto(bytes(msg.get_msgbuf()), dst)
