"""The ground-station plumbing the test rigs share: COMMAND_LONG until its ACK, arming until
the heartbeat says armed, and a thread-safe send/close over one pymavlink link (one logic,
one place, for tests/ardusub_rig.py, tests/conformance.py and tests/runtime_harness.py)."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from conftest import wait_for

from protocol.mavlink.dialect import MAV_CMD_COMPONENT_ARM_DISARM


def command_acked(send: Callable[[int, list[float]], None],
                  acks_since: Callable[[float], list[Any]], cmd: int, params: tuple[float, ...],
                  timeout: float, who: str, poll: float = 0.05) -> int:
    """Send COMMAND_LONG `cmd` (asked again each second) until a COMMAND_ACK of it comes;
    its result. `send(cmd, seven_params)` sends once, `acks_since(t)` lists the ACKs heard
    since monotonic t."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        t0 = time.monotonic()
        send(cmd, p)
        while time.monotonic() - t0 < 1.0:
            got = [m for m in acks_since(t0) if m.command == cmd]
            if got:
                return int(got[0].result)
            time.sleep(poll)
    raise AssertionError(f"{who}: no COMMAND_ACK for command {cmd}")


class PeerLink:
    """One pymavlink link shared by a reader thread, a sender thread and the test."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.send_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self, *loops: Callable[[], None]) -> None:
        """Run each loop in a daemon thread until `close()`."""
        self._threads = [threading.Thread(target=fn, daemon=True) for fn in loops]
        for th in self._threads:
            th.start()

    def received(self) -> Iterator[Any]:
        """Every message heard from the autopilot (system 1, component 1) until `close()`."""
        while not self._stop.is_set():
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):
                continue
            if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                yield m

    def send(self, name: str, *args: Any) -> None:
        """One message out (`name`_send); pymavlink's encoder is not thread-safe."""
        with self.send_lock:
            getattr(self.conn.mav, f"{name}_send")(*args)

    def arm_until(self, armed: Callable[[], bool], timeout: float, what: str) -> None:
        """Ask to arm once a second until `armed()` (the heartbeat) says so."""
        def done() -> bool:
            if armed():
                return True
            self.send("command_long", 1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0,
                      1, 0, 0, 0, 0, 0, 0)
            return False
        wait_for(done, timeout, what, step=1.0)

    def close(self) -> None:
        """Stop the threads and the socket."""
        self._stop.set()
        for th in self._threads:
            th.join(2)
        with contextlib.suppress(Exception):
            self.conn.close()
