"""What `fathom run` and `fathom sitl` say to the user who meets an error (issue #15): Ctrl-C
in the first second is one line and exit 130, never a traceback from inside the imports; a
`fathom run` whose autopilot is not listening says so, and says when it connects."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from conftest import free_port, wait_for
from runtime_harness import start_service, start_sitl

ROOT = Path(__file__).resolve().parent.parent


def _importtime_line(line: str) -> bool:
    return line.startswith("import time:")


@pytest.mark.parametrize("command", ["run", "sitl"])
@pytest.mark.parametrize("trigger", ["service.cli", "pymavlink"])
def test_ctrl_c_during_the_imports_is_one_line_and_130(command: str, trigger: str) -> None:
    """SIGINT the moment `trigger` has been imported — the command line itself, or a module
    deep in the subcommand's imports (`-X importtime` says when, on stderr) — ends the
    process with exit 130 and the one line `fathom COMMAND: interrupted`."""
    proc = subprocess.Popen([sys.executable, "-X", "importtime", "-m", "service", command],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    lines: list[str] = []

    def read() -> None:
        assert proc.stderr is not None
        sent = False
        for line in proc.stderr:
            lines.append(line.rstrip("\n"))
            if not sent and _importtime_line(line) and line.split("|")[-1].strip() == trigger:
                proc.send_signal(signal.SIGINT)  # as soon as the predicate holds: no sleep
                sent = True

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    reader.join(timeout=10)
    said = [line for line in lines if not _importtime_line(line)]
    assert not any("Traceback" in line for line in lines), "\n".join(said)
    assert said == [f"fathom {command}: interrupted"], said
    assert code == 130


def test_run_says_the_autopilot_is_not_connected_then_connected(tmp_path: Path) -> None:
    """`fathom run` against a closed loopback port says `autopilot tcp:…: not connected,
    retrying` (not silence after the rate request); once a SITL listens on that port it
    says `autopilot tcp:…: connected`."""
    port = free_port("tcp")  # nothing listens there
    url = f"tcp:127.0.0.1:{port}"
    service = start_service(tmp_path, port, free_port("udp"), tmp_path / "state")
    sitl = None
    try:
        wait_for(lambda: f"autopilot {url}: not connected, retrying" in service.text(), 30,
                 what="the service to say the autopilot is not connected")
        assert "Traceback" not in service.text()
        sitl, _, _ = start_sitl(tmp_path, port=port)
        wait_for(lambda: f"autopilot {url}: connected" in service.text(), 30,
                 what="the service to say the autopilot is connected")
    finally:
        if sitl is not None:
            sitl.stop()
        assert service.stop() == 0
    assert "Traceback" not in service.text()
