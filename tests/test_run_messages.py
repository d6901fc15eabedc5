"""What `fathom run` and `fathom sitl` say to the user who meets an error (issue #15): Ctrl-C
in the first second is one line and exit 130, never a traceback from inside the imports."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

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
