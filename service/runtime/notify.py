"""sd_notify client (stdlib only): tells systemd we are ready, alive, reloading or stopping.

Implements the datagram protocol of `sd_notify(3)`: newline-separated `KEY=VALUE` assignments
sent to the AF_UNIX SOCK_DGRAM socket named by `$NOTIFY_SOCKET` (a filesystem path, or an
abstract socket when it starts with `@`). Without that variable — a terminal, a test, a
container without systemd — every call is a silent no-op. A notification must never take the
control loop down, so no method raises into the caller: failures are counted in `errors`.

A stalled loop for tests is brought in by the test (tests/rehearsal.py `--stall`), not here.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
from collections.abc import Mapping


def _socket_address(value: str) -> str | bytes | None:
    """The sendto() address for a `$NOTIFY_SOCKET` value; None when unusable here."""
    if not value:
        return None
    if value.startswith("@"):
        return b"\0" + value[1:].encode()  # Linux abstract namespace
    if value.startswith("/"):
        return value
    return None  # vsock:… and relative paths are not supported; stay silent


def _single_line(text: str) -> str:
    """A value safe inside one `KEY=VALUE` line (the protocol separates fields by newline)."""
    return " ".join(text.splitlines()).strip()


class SystemdNotifier:
    """One process's channel to its service manager; cheap to call from the tick."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self._env = dict(env)
        self.address = _socket_address(env.get("NOTIFY_SOCKET", ""))
        self._sock: socket.socket | None = None
        self.errors = 0
        self.sent = 0
        self._last_ping: float | None = None
        interval = self.watchdog_interval_s()
        # Ping at a quarter of the watchdog period: two missed pings still leave margin.
        self.ping_period_s = interval / 4 if interval is not None else None

    @property
    def enabled(self) -> bool:
        """True when a notification socket was given (we run under systemd or a test)."""
        return self.address is not None

    def _socket(self) -> socket.socket:
        if self._sock is None:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            sock.setblocking(False)  # a full receive queue must not stall the tick
            self._sock = sock
        return self._sock

    def notify(self, *assignments: str) -> bool:
        """Send one datagram of `KEY=VALUE` lines; True when it left, False otherwise."""
        if self.address is None or not assignments:
            return False
        payload = "\n".join(assignments).encode("utf-8", "replace")
        try:
            self._socket().sendto(payload, self.address)
        except OSError:
            self.errors += 1
            self.close()  # a fresh socket next time (the manager may have re-created its own)
            return False
        self.sent += 1
        return True

    def _state(self, field: str, status: str | None) -> bool:
        """A state change (`READY=1`, `STOPPING=1`), with `STATUS=` when one is given."""
        if status:
            return self.notify(field, f"STATUS={_single_line(status)}")
        return self.notify(field)

    def ready(self, status: str | None = None) -> bool:
        """Start-up finished (or a reload finished): `READY=1`, optionally with a status."""
        return self._state("READY=1", status)

    def watchdog(self) -> bool:
        """Keep-alive ping `WATCHDOG=1`; send it from the work loop, not from a timer thread."""
        return self.notify("WATCHDOG=1")

    def watchdog_tick(self, now: float) -> bool:
        """Ping from the control tick, at most every `ping_period_s` (monotonic `now`, s).

        Sends nothing when systemd watches no watchdog for us (no `$WATCHDOG_USEC`).
        """
        if self.ping_period_s is None or self.address is None:
            return False
        if self._last_ping is not None and now - self._last_ping < self.ping_period_s:
            return False
        self._last_ping = now
        return self.watchdog()

    def watchdog_trigger(self) -> bool:
        """Ask the manager to act as if the watchdog expired (`WATCHDOG=trigger`)."""
        return self.notify("WATCHDOG=trigger")

    def stopping(self, status: str | None = None) -> bool:
        """Orderly shutdown has begun: `STOPPING=1`."""
        return self._state("STOPPING=1", status)

    def reloading(self) -> bool:
        """A reload has begun: `RELOADING=1` with `MONOTONIC_USEC` (systemd ≥ 253 protocol).

        The caller sends `ready()` once the new configuration is in effect (or refused).
        """
        usec = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        return self.notify("RELOADING=1", f"MONOTONIC_USEC={usec}")

    def status(self, text: str) -> bool:
        """Free-form one-line status shown by `systemctl status`."""
        return self.notify(f"STATUS={_single_line(text)}")

    def extend_timeout(self, seconds: float) -> bool:
        """Ask for more start-up/shutdown time (`EXTEND_TIMEOUT_USEC`), e.g. waiting for links."""
        return self.notify(f"EXTEND_TIMEOUT_USEC={max(0, round(seconds * 1e6))}")

    def watchdog_interval_s(self) -> float | None:
        """The watchdog period systemd expects pings within, or None when not watched.

        From `$WATCHDOG_USEC`; ignored when `$WATCHDOG_PID` names another process (the
        variables were inherited by a child). Ping at about half this interval.
        """
        pid = self._env.get("WATCHDOG_PID", "")
        if pid:
            try:
                if int(pid) != os.getpid():
                    return None
            except ValueError:
                return None
        try:
            usec = int(self._env.get("WATCHDOG_USEC", ""))
        except ValueError:
            return None
        return usec / 1e6 if usec > 0 else None

    def close(self) -> None:
        """Release the socket (idempotent; later calls open a new one)."""
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None
