"""sd_notify client: datagrams on a path or abstract socket, no-op without one, never raises."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from unix_socket import bound_datagram_socket

from service.runtime.notify import SystemdNotifier


@pytest.fixture
def listener(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A notification socket like systemd's, bound to a path in the test's directory."""
    path = str(tmp_path / "notify.sock")
    with bound_datagram_socket(path) as sock:
        yield sock, path


def _fields(datagram: bytes) -> dict[str, str]:
    return dict(line.split("=", 1) for line in datagram.decode().splitlines())


def test_ready_status_watchdog_stopping_reach_a_path_socket(
        listener: tuple[socket.socket, str]) -> None:
    sock, path = listener
    n = SystemdNotifier({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("links up")
    assert _fields(sock.recv(4096)) == {"READY": "1", "STATUS": "links up"}
    assert n.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert n.status("holding\n10.0 m")
    assert sock.recv(4096) == b"STATUS=holding 10.0 m"  # one line: newlines would split fields
    assert n.stopping()
    assert sock.recv(4096) == b"STOPPING=1"
    assert n.sent == 4 and n.errors == 0


def test_reloading_carries_the_monotonic_clock_in_microseconds(
        listener: tuple[socket.socket, str]) -> None:
    sock, path = listener
    n = SystemdNotifier({"NOTIFY_SOCKET": path})
    before = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    assert n.reloading()
    after = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    fields = _fields(sock.recv(4096))
    assert fields["RELOADING"] == "1"
    assert before <= int(fields["MONOTONIC_USEC"]) <= after


def test_abstract_socket_names_start_with_at() -> None:
    name = f"fathom-test-{os.getpid()}-{time.monotonic_ns()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(5.0)
    try:
        assert SystemdNotifier({"NOTIFY_SOCKET": "@" + name}).watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
    finally:
        sock.close()


def test_without_socket_every_call_is_a_silent_no_op() -> None:
    n = SystemdNotifier({})
    assert not n.enabled
    assert not n.ready() and not n.watchdog() and not n.reloading() and not n.stopping()
    assert n.watchdog_interval_s() is None
    assert n.sent == 0 and n.errors == 0


def test_a_vanished_socket_is_counted_not_raised(tmp_path: Path) -> None:
    n = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens.sock")})
    assert not n.watchdog()
    assert not n.ready()
    assert n.errors == 2


def test_unsupported_socket_forms_are_ignored() -> None:
    assert not SystemdNotifier({"NOTIFY_SOCKET": "vsock:2:1234"}).enabled
    assert not SystemdNotifier({"NOTIFY_SOCKET": "relative/path"}).enabled


def test_watchdog_interval_from_usec_and_only_for_our_pid() -> None:
    assert SystemdNotifier({"WATCHDOG_USEC": "5000000"}).watchdog_interval_s() == 5.0
    mine = {"WATCHDOG_USEC": "2500000", "WATCHDOG_PID": str(os.getpid())}
    assert SystemdNotifier(mine).watchdog_interval_s() == 2.5
    other = {"WATCHDOG_USEC": "2500000", "WATCHDOG_PID": str(os.getpid() + 1)}
    assert SystemdNotifier(other).watchdog_interval_s() is None
    assert SystemdNotifier({"WATCHDOG_USEC": "0"}).watchdog_interval_s() is None
    assert SystemdNotifier({"WATCHDOG_USEC": "soon"}).watchdog_interval_s() is None
    assert SystemdNotifier({"WATCHDOG_USEC": "1", "WATCHDOG_PID": "x"}).watchdog_interval_s() \
        is None


def test_watchdog_tick_pings_at_a_quarter_of_the_period(
        listener: tuple[socket.socket, str]) -> None:
    sock, path = listener
    n = SystemdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000"})
    assert n.ping_period_s == 1.0
    sent = [n.watchdog_tick(t / 10) for t in range(0, 35)]  # 10 Hz ticks over 3.4 s
    assert sent.count(True) == 4  # t = 0, 1, 2, 3 s
    assert [sock.recv(4096) for _ in range(4)] == [b"WATCHDOG=1"] * 4
    assert not SystemdNotifier({"NOTIFY_SOCKET": path}).watchdog_tick(0.0)  # not watched


def test_stall_hook_is_absent_without_a_stall_and_blocks_the_loop_with_one() -> None:
    from rehearsal import install_stall_hook  # tests/rehearsal.py: test-only, not flight code

    async def scenario() -> float:
        loop = asyncio.get_running_loop()
        assert install_stall_hook(loop, 0.0) is None
        assert not loop.remove_signal_handler(signal.SIGUSR1)
        assert install_stall_hook(loop, 0.3) == 0.3
        try:
            t0 = time.monotonic()
            os.kill(os.getpid(), signal.SIGUSR1)
            await asyncio.sleep(0.05)  # the handler runs on the loop and holds it
            return time.monotonic() - t0
        finally:
            loop.remove_signal_handler(signal.SIGUSR1)

    assert asyncio.run(scenario()) >= 0.3
