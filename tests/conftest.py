"""Shared test helpers: one wait-for-a-predicate, one reader of the port a listener printed
(`printed_port`: listeners bind port 0 and say what they got), one free-port helper for the
few that must know a port before any listener exists, and one way to end a started process.

Test modules import them directly (`from conftest import free_port, wait_for`): pytest puts
tests/ on sys.path, and the module is the same one pytest loaded as the conftest.
"""

from __future__ import annotations

import re
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from typing import Literal, TypeVar

import pytest

T = TypeVar("T")


def wait_for(predicate: Callable[[], T], timeout: float, what: str = "condition",
             step: float = 0.1) -> T:
    """Poll `predicate()` until it is truthy and return that value; after `timeout` seconds
    fail with an AssertionError that names `what` was awaited (and the last value seen)."""
    deadline = time.monotonic() + timeout
    value = predicate()
    while not value:
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}"
                                 f" (last value: {value!r})")
        time.sleep(step)
        value = predicate()
    return value


class Repeating:
    """Calls `step()` every `period_s` on a daemon thread until `close()`: a background
    talker on a link (a second ground station, a radio), started at once."""

    def __init__(self, period_s: float, step: Callable[[], None]) -> None:
        self.period_s, self.step = period_s, step
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.wait(self.period_s):
            self.step()

    def close(self) -> None:
        """Stop calling `step` (waits up to 2 s for the thread)."""
        self.stop.set()
        self.thread.join(2)


def free_port(kind: Literal["tcp", "udp"] = "tcp") -> int:
    """A port free on 127.0.0.1 right now (bind port 0, read it, release it).

    Racy by nature: another process may take it before the caller binds it. Prefer starting
    the listener on port 0 and reading the port it prints (as `fathom sitl` does); this is for
    the listeners that cannot, and for clients that must know a port before the server starts.
    """
    family = socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM
    with socket.socket(socket.AF_INET, family) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def printed_port(text: Callable[[], str], prefix: str, timeout: float = 60.0,
                 what: str = "the port it bound") -> int:
    """The port a started listener says it bound (`PREFIX…:PORT` in `text()`, e.g. `ready on
    tcpin:127.0.0.1:`, `listening on `): how a test learns a port 0's real number."""
    pattern = re.compile(re.escape(prefix) + r"\S*?:(\d+)(?![\d.])")
    m = wait_for(lambda: pattern.search(text()), timeout, what)
    return int(m.group(1))


def stop_process(proc: subprocess.Popen[bytes], timeout: float = 10.0) -> None:
    """End a process a test started: SIGTERM if it still runs, then SIGKILL if it has not
    exited within `timeout` s (and reap it)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)


def pytest_addoption(parser: pytest.Parser) -> None:
    """`--perf`: also run the real-time performance checks (off by default)."""
    parser.addoption("--perf", action="store_true", default=False,
                     help="run the real-time performance checks (wall-clock rates, gaps, "
                          "timing): the `perf` tests and the `realtime` checks inside tests")


def _perf_on(config: pytest.Config) -> bool:
    return bool(config.getoption("--perf")) or "perf" in (config.getoption("markexpr") or "")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip the `perf` tests unless `--perf` (or `-m perf`): wall time on a shared machine is
    not a behaviour, so the default run (`python3 -m pytest`) checks behaviour only."""
    if _perf_on(config):
        return
    skip = pytest.mark.skip(reason="real-time performance check; run with --perf")
    for item in items:
        if "perf" in item.keywords:
            item.add_marker(skip)


class RealTime:
    """Real-time assertions inside a behaviour test (a rate by the wall clock, a gap, a flush
    time): asserted with `--perf`, otherwise only recorded in the test's report, so the
    behaviour checks of the same run stay in the default suite."""

    def __init__(self, enabled: bool, item: pytest.Item) -> None:
        self.enabled, self._item = enabled, item

    def check(self, ok: bool, message: str) -> None:
        """Assert `ok` with `--perf`; without it, note it (test report: user_properties)."""
        if self.enabled:
            assert ok, message
        else:
            self._item.user_properties.append(("realtime", f"{'ok' if ok else 'MISS'}: "
                                                           f"{message}"))


@pytest.fixture
def realtime(request: pytest.FixtureRequest) -> RealTime:
    """The real-time checks of this test (see RealTime)."""
    return RealTime(_perf_on(request.config), request.node)


@pytest.fixture
def procs() -> Iterator[list[subprocess.Popen[bytes]]]:
    """Processes a test starts (append them); all killed afterwards whatever happens."""
    started: list[subprocess.Popen[bytes]] = []
    try:
        yield started
    finally:
        for p in started:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
