"""An acknowledged PARAM_SET survives a crash right after its echo (issue #12 item 7).

A real `fathom sitl` + `fathom run` on loopback (`tests/fault_rig.py` starts them); a pymavlink
ground station sets a parameter and, the moment the PARAM_VALUE echo arrives, SIGKILLs the
service. The service restarted on the same state directory must come back with the value:
what was acknowledged was on disk before the acknowledgement went out.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fault_rig import Rig, Row

pytestmark = pytest.mark.e2e

START_DEADLINE_S = 90.0  # wall seconds for the processes to come up on a loaded machine
PARAM = "FTH_P_KP"
VALUE = 0.4321  # not the shipped 0.3015


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    """The service and the SITL, up; the reader threads of the fault rig are not started,
    so this test alone reads the ground-station link."""
    r = Rig(Row("params_durable"), tmp_path)
    try:
        r.start()
        deadline = time.monotonic() + START_DEADLINE_S
        while not (r.start_sitl() and "ready on" in r.log("sitl")):
            assert time.monotonic() < deadline, r.log("service")[-2000:]
            time.sleep(0.1)
        yield r
    finally:
        r.close()


def _wait(r: Rig, pred: Any, what: str, timeout: float = START_DEADLINE_S) -> Any:
    """Receive from the service (heartbeating as a GCS) until `pred(msg)` holds."""
    deadline, next_hb = time.monotonic() + timeout, 0.0
    while time.monotonic() < deadline:
        if time.monotonic() >= next_hb:
            r.gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
            next_hb = time.monotonic() + 0.5
        m = r.gcs.recv_match(blocking=True, timeout=0.1)
        if m is not None and m.get_srcComponent() == 191 and pred(m):
            return m
    raise AssertionError(f"no {what}; service log: {r.log('service')[-2000:]}")


def _value_of(r: Rig, name: str) -> float:
    r.gcs.mav.param_request_read_send(1, 191, name.encode(), -1)
    m = _wait(r, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
              f"PARAM_VALUE {name}", timeout=10.0)
    return float(m.param_value)


def test_a_set_acknowledged_just_before_a_crash_is_there_after_the_restart(rig: Rig) -> None:
    _wait(rig, lambda m: m.get_type() == "HEARTBEAT", "service heartbeat")
    assert abs(_value_of(rig, PARAM) - VALUE) > 1e-3
    rig.gcs.mav.param_set_send(1, 191, PARAM.encode(), VALUE, 9)
    echo = _wait(rig, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == PARAM
                 and abs(m.param_value - VALUE) < 1e-6, "echo of the set", timeout=10.0)
    assert rig.service is not None
    rig.service.send_signal(signal.SIGKILL)  # at once: no flush, no atexit
    rig.service.wait(10)
    assert abs(echo.param_value - VALUE) < 1e-6

    stored = json.loads((rig.tmp / "state" / "params.json").read_text())
    assert stored["values"] == {"controllers.precise.kp": VALUE}

    rig.start()  # the same settings and state directory
    _wait(rig, lambda m: m.get_type() == "HEARTBEAT", "heartbeat after the restart")
    assert abs(_value_of(rig, PARAM) - VALUE) < 1e-6
