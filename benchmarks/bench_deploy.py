"""Deployment figures: the unit's security exposure, and what the loop pays to notify and log.

The watchdog ping is sent from the control tick and events are logged from the loop, so their
cost per call is measured against real sockets (a datagram socket standing in for systemd's
notify socket and for the journal's), with the receiving side drained so nothing blocks.
"""

from __future__ import annotations

import functools
import io
import re
import shutil
import socket
import statistics
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from service.runtime import journal
from service.runtime.notify import SystemdNotifier

REPO = Path(__file__).resolve().parents[1]
CALLS = 20_000


def exposure() -> str:
    """`systemd-analyze security --offline=true` of deploy/fathom.service, or why not."""
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        return "n/a (systemd-analyze not installed)"
    unit = str(REPO / "deploy/fathom.service")
    out = subprocess.run([analyze, "security", "--offline=true", unit],
                         capture_output=True, text=True, check=False).stdout
    m = re.search(r"Overall exposure level for fathom\.service: ([0-9.]+ \w+)", out)
    return m.group(1) if m else "n/a (no score in the output)"


def _drain(sock: socket.socket, stop: threading.Event) -> None:
    sock.settimeout(0.1)
    while not stop.is_set():
        try:
            sock.recv(65536)
        except TimeoutError:
            continue
        except OSError:
            return


def _time_calls(fn: Callable[[], object]) -> tuple[float, float]:
    samples = []
    for _ in range(CALLS):
        t0 = time.perf_counter_ns()
        fn()
        samples.append((time.perf_counter_ns() - t0) / 1000)
    samples.sort()
    return statistics.median(samples), samples[int(len(samples) * 0.99)]


def main() -> str:
    """Measure and return the Markdown section."""
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for name in ("notify", "journal"):
            path = str(Path(tmp) / f"{name}.sock")
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            sock.bind(path)
            stop = threading.Event()
            reader = threading.Thread(target=_drain, args=(sock, stop), daemon=True)
            reader.start()
            try:
                if name == "notify":
                    n = SystemdNotifier({"NOTIFY_SOCKET": path})
                    rows.append(("`SystemdNotifier.watchdog()`", *_time_calls(n.watchdog)))
                    off = SystemdNotifier({})
                    rows.append(("`watchdog()` without systemd (no-op)",
                                 *_time_calls(off.watchdog)))
                else:
                    log = journal.setup("info", environ={"INVOCATION_ID": "bench"},
                                        journal_socket=path, logs_dir="", stream=io.StringIO())
                    event = functools.partial(journal.log_event, log, "bench", "benchmark event",
                                              depth_m=3.2, mode="precise", engaged=True, reason=0)
                    rows.append(("`log_event` → native journal (4 fields)", *_time_calls(event)))
                    journal.shutdown()
            finally:
                stop.set()
                reader.join()
                sock.close()
    lines = [
        "## Deployment",
        "",
        f"`systemd-analyze security --offline=true deploy/fathom.service`: **{exposure()}** "
        "(target ≤ 2.5; `deploy/verify-unit.sh` gates it in CI).",
        "",
        f"Cost on the loop's path, {CALLS} calls each (`benchmarks/bench_deploy.py`):",
        "",
        "| call | median µs | p99 µs |",
        "|---|---|---|",
        *[f"| {name} | {med:.1f} | {p99:.1f} |" for name, med, p99 in rows],
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    print(main())
