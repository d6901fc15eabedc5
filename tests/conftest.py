"""Shared test helpers: one wait-for-a-predicate and one free-port helper, so no test sleeps a
guessed time and then asserts, and no test carries its own copy of the bind-and-release trick.

Test modules import them directly (`from conftest import free_port, wait_for`): pytest puts
tests/ on sys.path, and the module is the same one pytest loaded as the conftest.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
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


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip the real-time performance checks (`perf`) unless asked for with `-m perf`: wall
    time on a shared machine is not a behaviour, so the default run stays deterministic."""
    markexpr = config.getoption("markexpr", "") or ""
    if "perf" in markexpr:
        return
    skip = pytest.mark.skip(reason="real-time performance check; run with `-m perf`")
    for item in items:
        if "perf" in item.keywords:
            item.add_marker(skip)
