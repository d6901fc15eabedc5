"""`fathom run` publishes over Zenoh: the console sees the real service (SITL behind it).

`fathom sitl`, `fathom run` (telemetry on, listening on a free loopback port, scouting off)
and `fathom console --once --json` as real processes; the ground station engages over MAVLink
and the console's snapshot must show it: live, engaged, the engage event, the status answer;
a watching console sees the liveliness token go when the service stops.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_port
from runtime_harness import (
    ROOT,
    Gcs,
    sitl_command,
    start_service,
    start_sitl,
    stop_rig,
    wait_for,
)


@pytest.mark.e2e
def test_console_sees_the_running_service_engage(tmp_path: Path) -> None:
    port = free_port()
    sitl, ap_port, _ = start_sitl(tmp_path)
    gcs = Gcs()
    service = None
    watcher: subprocess.Popen[bytes] | None = None
    rec = tmp_path / "watch.jsonl"
    try:
        service = start_service(tmp_path, ap_port, gcs.port, tmp_path / "state",
                                "telemetry.enabled=true",
                                f'telemetry.listen=["tcp/127.0.0.1:{port}"]')
        watcher = subprocess.Popen(
            [sys.executable, "-m", "service", "console", "--connect", f"tcp/127.0.0.1:{port}",
             "--headless", "--record", str(rec)], cwd=ROOT)
        wait_for(lambda: gcs.heartbeat_191(), 60, what="the service's heartbeat")
        assert sitl_command(ap_port, 400, 1) == 0  # arm the autopilot
        gcs.engage(timeout=30)

        def vehicles() -> dict[str, dict[str, object]]:
            once = subprocess.run(
                [sys.executable, "-m", "service", "console", "--connect",
                 f"tcp/127.0.0.1:{port}", "--once", "--json", "--wait", "3"],
                cwd=ROOT, capture_output=True, timeout=60)
            assert once.returncode == 0 or b"no vehicle seen" in once.stderr, once.stderr
            found: dict[str, dict[str, object]] = json.loads(once.stdout)["vehicles"]
            return found

        def snapshot() -> dict[str, object] | None:
            v = vehicles().get("medusa")
            return v if v and v.get("engaged") and v.get("status") else None

        v = wait_for(snapshot, 90, step=1.0, what="an engaged vehicle in the console")
        assert v["state"] == "live" and str(v["mode"]).startswith("depth")
        assert any(e["code"] == "engaged" for e in v["events"])
        status = v["status"]
        assert status["health"] == "ok" and int(status["ticks"]) > 0
        assert status["counters"]["published"] > 0 and status["counters"]["dropped"] == 0
        assert v["last"]["depth"] is not None and "autopilot" in v["last"]["links"]
        assert service.stop() == 0  # SIGTERM: the token goes with the service
        service = None
        wait_for(lambda: '"kind":"alive","vehicle":"medusa","data":false' in rec.read_text(),
                 30, what="the watching console to see the vehicle leave")
    finally:
        stop_rig(sitl, service, gcs, watcher)
