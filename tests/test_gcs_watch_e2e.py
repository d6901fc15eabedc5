"""`fathom gcs watch` keeps the ground station heard (issue #16), end to end.

A real `fathom sitl` and `fathom run`, signing on, `safety.gcs_timeout_s` 3 s, and the watch
as the only ground station. While it runs, the service never says "ground station lost"
(judged after three times the timeout's worth of its heartbeats) and the watch prints what
the service says; SIGTERM ends it with one line and exit 0, and then — nobody watching — the
service does report the ground station lost, so it was the watch that kept it heard.
"""

from __future__ import annotations

import re
import signal
import socket
from pathlib import Path

import pytest
from runtime_harness import Proc, start_service, start_sitl, wait_for

pytestmark = pytest.mark.e2e

KEY = bytes(range(90, 122))
TIMEOUT_S = 3.0


def free_udp_port() -> int:
    """A UDP port the OS says is free now (the watch listens where the service sends)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def heartbeats_heard(text: str) -> int:
    """The latest count on the watch's status lines."""
    counts = re.findall(r"(\d+) heartbeats heard", text)
    return int(counts[-1]) if counts else 0


def test_a_watch_keeps_the_ground_station_heard_and_prints_what_the_vehicle_says(
        tmp_path: Path) -> None:
    key = tmp_path / "fathom.key"
    key.write_text(KEY.hex() + "\n")
    key.chmod(0o600)
    port = free_udp_port()
    sitl, ap_port, _ = start_sitl(tmp_path, "--depth", "3", "--arm", "--failsafe-timeout", "0")
    watch = Proc(["gcs", "--url", f"udpin:127.0.0.1:{port}", "--signing-key-file", str(key),
                  "watch", "--every", "1"], tmp_path / "watch.log")
    svc = start_service(tmp_path, ap_port, port, tmp_path / "state",
                        f"mavlink.signing_key_file={key}", "recorder.enabled=false",
                        f"safety.gcs_timeout_s={TIMEOUT_S}",
                        "safety.gcs_lost_action=continue")
    try:
        wait_for(lambda: heartbeats_heard(watch.text()) >= 1, 60,
                 what="the watch hearing the service")
        first = heartbeats_heard(watch.text())
        wait_for(lambda: heartbeats_heard(watch.text()) >= first + 3 * TIMEOUT_S + 2, 60,
                 what="three timeouts' worth of the service's heartbeats")
        said = watch.text()
        assert "says: " in said, said  # the service's STATUSTEXTs, one line each
        assert "status: mode " in said and "signed" in said
        assert "ground station lost" not in said
        assert "ground station lost" not in svc.text()
        assert watch.stop(signal.SIGTERM) == 0
        ended = [line for line in watch.text().splitlines() if line.startswith("watch ended")]
        assert len(ended) == 1 and "SIGTERM" in ended[0], watch.text()
        wait_for(lambda: "ground station lost" in svc.text(), TIMEOUT_S + 20,
                 what="ground station lost once nobody watches")
    finally:
        watch.stop()
        svc.stop()
        sitl.stop()


def test_a_watch_without_a_positive_period_is_a_usage_error() -> None:
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "service", "gcs", "watch", "--every", "0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "fathom gcs watch: --every 0: need a positive number of seconds"]
