"""An uploaded profile survives a restart of the service, as the parameters do (issue #15):
`fathom gcs profile upload` to a real `fathom run`, the service killed with SIGKILL right after
the ACK (durable before acknowledged), started again on the same state: the profile is there,
READY, home item and all."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_port, stop_process, wait_for

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.e2e


def _service(state: Path, gcs_port: int) -> subprocess.Popen[bytes]:
    """`fathom run` with no autopilot there (the ground-station services run regardless)."""
    return subprocess.Popen(
        [sys.executable, "-m", "service", "run",
         "--set", f"mavlink.autopilot_url=tcp:127.0.0.1:{free_port('tcp')}",
         "--set", f"mavlink.gcs_url=udpout:127.0.0.1:{gcs_port}",
         "--set", f"service.state_dir={state}",
         "--set", "telemetry.enabled=false", "--set", "recorder.enabled=false"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=dict(os.environ))


def _gcs(port: int, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "service", "gcs", "--url",
                           f"udpin:127.0.0.1:{port}", "--timeout", "20", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_a_profile_uploaded_then_killed_is_there_after_the_restart(tmp_path: Path) -> None:
    state, port = tmp_path / "state", free_port("udp")
    profile = tmp_path / "p.csv"
    profile.write_text("time,value\n0,1\n5,2.5\n10,1.5\n")
    first = _service(state, port)
    try:
        r = _gcs(port, "profile", "upload", str(profile))
        assert (r.returncode, r.stdout.strip()) == (0, "profile upload: ACCEPTED (3 items)"), \
            r.stderr
        first.send_signal(signal.SIGKILL)  # no goodbye: only what was on disk at the ACK
        first.wait(10)
    finally:
        stop_process(first)
    assert (state / "profile.json").is_file()
    second = _service(state, port)
    try:
        shown = wait_for(lambda: (r := _gcs(port, "profile", "show")).returncode == 0 and r,
                         90, "the profile after the restart")
        rows = shown.stdout.strip().splitlines()
        assert len(rows) == 4, shown.stdout  # the home item and the three rows
        assert [float(row.split()[-1]) for row in rows[1:]] == [1.0, 2.5, 1.5], shown.stdout
    finally:
        stop_process(second)
