"""`fathom run` publishes over Zenoh: the console sees the real service (SITL behind it).

`fathom sitl`, `fathom run` (telemetry on, listening on loopback port 0, scouting off)
and `fathom console --once --json` as real processes; the ground station engages over MAVLink
and the console's snapshot must show it: live, engaged, the engage event, the status answer;
a watching console sees the liveliness token go when the service stops.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import wait_for
from runtime_harness import watched_service


@pytest.mark.e2e
def test_console_sees_the_running_service_engage(tmp_path: Path) -> None:
    with watched_service(tmp_path) as rig:

        def snapshot() -> dict[str, object] | None:
            v = rig.console_once().get("medusa")
            return v if v and v.get("engaged") and v.get("status") else None

        v = wait_for(snapshot, 90, step=1.0, what="an engaged vehicle in the console")
        assert v["state"] == "live" and str(v["mode"]).startswith("depth")
        assert any(e["code"] == "engaged" for e in v["events"])
        status = v["status"]
        assert status["health"] == "ok" and int(status["ticks"]) > 0
        assert status["counters"]["published"] > 0 and status["counters"]["dropped"] == 0
        assert v["last"]["depth"] is not None and "autopilot" in v["last"]["links"]
        assert rig.service.stop() == 0  # SIGTERM: the token goes with the service
        wait_for(lambda: '"kind":"alive","vehicle":"medusa","data":false' in rig.rec.read_text(),
                 30, what="the watching console to see the vehicle leave")
