"""One set of bounds per quantity wherever it enters (issue #12 items 8 and 9), end to end.

A real `fathom sitl` + `fathom run` on loopback (`tests/runtime_harness.py`) and a pymavlink
ground station: a profile whose altitude item no command may set (3.4e38 m) is refused with
MISSION_ACK INVALID_PARAM7 and a STATUSTEXT naming the item, the value and the bound; and a
stored surface calibration outside the plausible range is said at start, not dropped
without a word.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from runtime_harness import Gcs, start_service, start_sitl, wait_for

from protocol.mavlink.dialect import (
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_NAV_LOITER_TIME,
    MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    MAV_FRAME_LOCAL_NED,
    MAV_MISSION_INVALID_PARAM7,
    MAV_RESULT_DENIED,
)

pytestmark = pytest.mark.e2e



@pytest.fixture
def vehicle(tmp_path: Path) -> Iterator[tuple[Gcs, Path]]:
    """SITL + service, with a surface calibration of 300 hPa already in the state dir."""
    state = tmp_path / "state"
    state.mkdir()
    (state / "surface.json").write_text(json.dumps({"surface_hpa": 300.0,
                                                    "source": "command"}))
    sitl, port, _ = start_sitl(tmp_path, "--depth", "3", "--arm")
    gcs = Gcs()
    service = start_service(tmp_path, port, gcs.port, state, "recorder.enabled=false")
    try:
        wait_for(lambda: gcs.heartbeat_191(), 60, what=f"the service: {service.text()[-800:]}")
        yield gcs, state
    finally:
        service.stop()
        sitl.stop()
        gcs.close()


def _texts(gcs: Gcs) -> list[str]:
    """STATUSTEXTs from 191, multi-part ones (MAVLink 2 id/chunk_seq) joined."""
    parts: dict[int, list[tuple[int, str]]] = {}
    out: list[str] = []
    for m in gcs.got("STATUSTEXT"):
        if m.get_srcComponent() != 191:
            continue
        if getattr(m, "id", 0):
            parts.setdefault(m.id, []).append((m.chunk_seq, m.text))
        else:
            out.append(m.text)
    out += ["".join(t for _, t in sorted(chunks)) for chunks in parts.values()]
    return out


def _said(gcs: Gcs, *words: str) -> str | None:
    return next((t for t in _texts(gcs) if all(w in t for w in words)), None)


def _request(gcs: Gcs, seq: int, since: float) -> Any:
    return wait_for(lambda: [r for r in gcs.got("MISSION_REQUEST_INT", since) if r.seq == seq],
                    10, step=0.02, what=f"MISSION_REQUEST_INT {seq}")


def test_a_stored_surface_out_of_bounds_is_said_at_start(vehicle: tuple[Gcs, Path]) -> None:
    gcs, state = vehicle
    text = wait_for(lambda: _said(gcs, "300.0 hPa", "500..1200", "standard atmosphere"), 30,
                    what=f"the calibration problem said; got {_texts(gcs)}")
    assert str(state / "surface.json") in text


def test_an_altitude_item_no_command_may_set_is_refused_with_the_bound(
        vehicle: tuple[Gcs, Path]) -> None:
    gcs, _ = vehicle
    mav = gcs.conn.mav
    t0 = time.monotonic()
    mav.mission_count_send(1, 191, 2, 0)
    _request(gcs, 0, t0)
    mav.mission_item_int_send(1, 191, 0, MAV_FRAME_LOCAL_NED, MAV_CMD_NAV_LOITER_TIME, 0, 1,
                              1.0, 0, 0, 0, 0, 0, 2.0, 0)
    _request(gcs, 1, t0)
    mav.mission_item_int_send(1, 191, 1, MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
                              MAV_CMD_NAV_LOITER_TIME, 0, 1, 1.0, 0, 0, 0, 0, 0, 3.4e38, 0)
    [ack] = wait_for(lambda: gcs.got("MISSION_ACK", t0), 10, step=0.02, what="MISSION_ACK")
    assert ack.type == MAV_MISSION_INVALID_PARAM7
    text = wait_for(lambda: _said(gcs, "upload refused: item 1", "altitude 3.4e+38 m",
                                  "1000 m"), 10, what=f"the reason; got {_texts(gcs)}")
    assert text.startswith("upload refused")
    # the same value commanded is refused by the same bounds
    result = gcs.command(MAV_CMD_DO_CHANGE_ALTITUDE, 3.4e38, MAV_FRAME_GLOBAL_TERRAIN_ALT)
    assert result == MAV_RESULT_DENIED
