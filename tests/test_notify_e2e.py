"""`fathom run` against `fathom sitl`, with a test socket as systemd's NOTIFY_SOCKET.

The service must say READY=1 once its links are up and depth arrived, ping WATCHDOG=1 from
the tick, go quiet while the tick is stalled (SIGUSR1 with tests/rehearsal.py --stall — the loop is
blocked, as a hung tick would block it), resume afterwards, answer SIGHUP with RELOADING=1 …
READY=1 applying only safe changes, and say STOPPING=1 on SIGTERM. Its state and logs go
where systemd's StateDirectory=/LogsDirectory= say.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from conftest import stop_process

ROOT = Path(__file__).resolve().parent.parent
DEADLINE_S = 60.0
STALL_S = 8.0  # how long SIGUSR1 blocks the service's loop
QUIET_S = 4.0  # the part of the stall we check for silence (margin for signal latency)
WATCHDOG_USEC = 2_000_000  # the service pings every 0.5 s (a quarter of the period)

pytestmark = pytest.mark.e2e


class Notifications:
    """Every datagram on a NOTIFY_SOCKET-like socket, with its arrival time."""

    def __init__(self, path: str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.sock.settimeout(0.2)
        self.items: list[tuple[float, dict[str, str]]] = []
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._done.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            fields = dict(line.split("=", 1) for line in data.decode().splitlines() if "=" in line)
            with self._lock:
                self.items.append((time.monotonic(), fields))

    def having(self, key: str, since: float = 0.0) -> list[tuple[float, dict[str, str]]]:
        with self._lock:
            return [(t, f) for t, f in self.items if t >= since and key in f]

    def close(self) -> None:
        self._done.set()
        self._thread.join()
        self.sock.close()


def _until(cond: Callable[[], bool], what: str, proc: subprocess.Popen[bytes],
           log: Path) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not cond():
        if proc.poll() is not None:
            raise AssertionError(f"service exited ({proc.returncode}) waiting for {what}:\n"
                                 f"{log.read_text()[-3000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}:\n{log.read_text()[-3000:]}")
        time.sleep(0.05)


@pytest.fixture
def sitl_port(tmp_path: Path) -> Iterator[int]:
    """A SITL autopilot at 2 m on a free TCP port."""
    log = tmp_path / "sitl.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service", "sitl", "--endpoint", "tcpin:127.0.0.1:0",
             "--depth", "2"], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + DEADLINE_S
        while True:
            m = re.search(r"ready on tcpin:127\.0\.0\.1:(\d+)", log.read_text())
            if m:
                yield int(m.group(1))
                return
            if proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"sitl did not start: {log.read_text()}")
            time.sleep(0.05)
    finally:
        stop_process(proc, 15.0)


def test_ready_watchdog_stall_reload_and_stop_over_the_notify_socket(
        tmp_path: Path, sitl_port: int) -> None:
    state, logs = tmp_path / "state", tmp_path / "logs"
    config = tmp_path / "fathom.toml"
    base = (f'[mavlink]\nautopilot_url = "tcp:127.0.0.1:{sitl_port}"\n'
            'gcs_url = "udpin:127.0.0.1:0"\n'  # nobody talks to it: any port
            '[telemetry]\nenabled = false\n'
            '[service]\nstate_dir = ""\n')
    safety = "[safety]\nmax_depth_m = {}\n"
    base_file = base + safety.format(15.0)
    config.write_text(base_file)
    notes = Notifications(str(tmp_path / "notify.sock"))
    env = {k: v for k, v in os.environ.items()
           if k not in ("WATCHDOG_PID", "INVOCATION_ID", "JOURNAL_STREAM")}
    env.update(NOTIFY_SOCKET=str(tmp_path / "notify.sock"), WATCHDOG_USEC=str(WATCHDOG_USEC),
               STATE_DIRECTORY=str(state),
               LOGS_DIRECTORY=str(logs))
    log = tmp_path / "service.log"
    with log.open("w") as out:
        proc = subprocess.Popen([sys.executable, str(ROOT / "tests" / "rehearsal.py"), "--stall",
                                 str(STALL_S), "run", "--config", str(config)],
                                cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        _until(lambda: bool(notes.having("READY")), "READY=1", proc, log)
        t_ready = notes.having("READY")[0][0]
        _until(lambda: len(notes.having("WATCHDOG", t_ready)) >= 3, "3 WATCHDOG=1", proc, log)
        assert all(f["WATCHDOG"] == "1" for _, f in notes.having("WATCHDOG"))

        # Reload: one safe change (applied), one refused (the autopilot link's identity).
        config.write_text(base.replace("[mavlink]\n", "[mavlink]\nsystem_id = 7\n")
                          + safety.format(12.5))
        t_hup = time.monotonic()
        proc.send_signal(signal.SIGHUP)
        _until(lambda: bool(notes.having("RELOADING", t_hup)), "RELOADING=1", proc, log)
        reloading = notes.having("RELOADING", t_hup)[0]
        assert int(reloading[1]["MONOTONIC_USEC"]) > 0
        _until(lambda: bool(notes.having("READY", reloading[0])), "READY=1 after reload",
               proc, log)
        _until(lambda: "mavlink.system_id: 1 -> 7 refused" in log.read_text(),
               "the refused change in the log", proc, log)
        assert "reloaded: 1 applied, 1 refused" in log.read_text()
        assert any(f["STATUS"] == "reloaded: 1 applied, 1 refused"
                   for _, f in notes.having("STATUS", t_hup))  # what `systemctl status` shows
        assert "event=reload_applied msg=\"reload: applied safety.max_depth_m: 15.0 -> 12.5\"" \
            in log.read_text()

        # Stall the tick: the pings stop, then resume when the loop is free again. Pings
        # before the stall and after the quiet window prove the watchdog ran on both sides.
        _until(lambda: len(notes.having("WATCHDOG", time.monotonic() - 1.0)) > 0,
               "pings flowing before the stall", proc, log)
        t_stall = time.monotonic()
        proc.send_signal(signal.SIGUSR1)
        _until(lambda: bool(notes.having("WATCHDOG", t_stall + 0.5 + QUIET_S)),
               "WATCHDOG=1 after the quiet window", proc, log)
        quiet = [t for t, _ in notes.having("WATCHDOG", t_stall + 0.5)
                 if t <= t_stall + 0.5 + QUIET_S]
        assert quiet == [], "WATCHDOG=1 kept coming while the tick was stalled"

        t_term = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
        assert notes.having("STOPPING", t_term)
    finally:
        stop_process(proc, 15.0)
        notes.close()
    recordings = list((state / "recordings").glob("fathom-*.tlog"))
    assert recordings, "the recorder did not write under $STATE_DIRECTORY"
    events = (logs / "events.log").read_text()
    assert "event=ready" in events and "event=stopped" in events
