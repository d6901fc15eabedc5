"""Ground station lost fires while others keep talking (issue #12, item 3), end to end.

A real `fathom sitl` and `fathom run`, signing on, `safety.gcs_timeout_s` 3 s. On the
ground-station link a signed pymavlink ground station heartbeats at 1 Hz, and from the same
socket (one radio link) a telemetry radio sends its unsigned RADIO_STATUS and another vehicle
of the fleet its signed HEARTBEAT, twice a second, all along. When the ground station stops
heartbeating, `gcs_lost` must fire once `gcs_timeout_s` has passed: the radio and the other
vehicle do not count as the ground station. Its heartbeats back, the link is back.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest
from conftest import Repeating, wait_for
from runtime_harness import Gcs, start_service, start_sitl

from protocol.mavlink.dialect import MAV_FRAME_LOCAL_NED
from protocol.mavlink.dialect import mavlink2 as mavlink
from protocol.mavlink.signing import enable_signing

pytestmark = pytest.mark.e2e

KEY = bytes(range(40, 72))
TIMEOUT_S = 3.0


class Talkers:
    """The radio's RADIO_STATUS (unsigned) and another vehicle's HEARTBEAT (signed with the
    fleet's key) through the ground station's socket, every 0.5 s until closed."""

    def __init__(self, gcs: Gcs) -> None:
        self.radio = mavlink.MAVLink(None, srcSystem=51, srcComponent=68)
        self.vehicle = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
        enable_signing(self.vehicle, KEY, link_id=5)
        self.gcs, self.sent = gcs, 0
        self.loop = Repeating(0.5, self._talk)

    def _talk(self) -> None:
        for mav, msg in ((self.radio, self.radio.radio_status_encode(
                200, 190, 50, 40, 30, 0, 0)), (self.vehicle, self.vehicle.heartbeat_encode(
                12, 3, 81 | 128, 19, 4))):
            self.gcs.conn.write(msg.pack(mav))
            self.sent += 1


class Heartbeats:
    """Switches the harness GCS's 1 Hz heartbeat off and on, noting the last one sent."""

    def __init__(self, gcs: Gcs) -> None:
        self.send = gcs.conn.mav.heartbeat_send
        self.on, self.last = True, 0.0
        gcs.conn.mav.heartbeat_send = self._heartbeat  # the harness thread calls this

    def _heartbeat(self, *args: Any, **kwargs: Any) -> None:
        if self.on:
            self.last = time.monotonic()
            self.send(*args, **kwargs)


def test_gcs_lost_fires_although_a_radio_and_another_vehicle_keep_talking(tmp_path: Path
                                                                           ) -> None:
    key = tmp_path / "fathom.key"
    key.write_text(KEY.hex() + "\n")
    key.chmod(0o600)
    sitl, port, _ = start_sitl(tmp_path, "--depth", "4", "--arm", "--failsafe-timeout", "0")
    gcs = Gcs()
    gcs.conn.setup_signing(KEY, sign_outgoing=True, link_id=3)
    beats = Heartbeats(gcs)
    svc = start_service(tmp_path, port, gcs.port, tmp_path / "state",
                        f"mavlink.signing_key_file={key}", "recorder.enabled=false",
                        f"safety.gcs_timeout_s={TIMEOUT_S}",
                        "safety.gcs_lost_action=continue")
    talkers = Talkers(gcs)
    try:
        wait_for(lambda: gcs.heartbeat_191() is not None and beats.last, 60,
                 what="the service and our heartbeat")
        gcs.engage()
        assert gcs.command(186, 4.0, MAV_FRAME_LOCAL_NED) == 0
        t0 = time.monotonic()
        wait_for(lambda: len([m for m in gcs.got("HEARTBEAT", t0)
                              if m.get_srcComponent() == 191]) >= 4, 20,
                 what="four more seconds of both sides talking")
        assert "ground station lost: continuing" not in gcs.texts()
        beats.on = False
        silent_from, sent_before = beats.last, talkers.sent
        lost = wait_for(lambda: next((m for m in gcs.got("STATUSTEXT", silent_from)
                                      if "ground station lost" in m.text), None),
                        TIMEOUT_S + 15, what="ground station lost")
        t_lost = next(t for t, m in gcs.msgs["STATUSTEXT"] if m is lost)
        assert t_lost - silent_from >= TIMEOUT_S - 0.2  # not before gcs_timeout_s
        assert lost.severity == 4 and talkers.sent > sent_before  # they talked meanwhile
        # nothing was dropped by signing: the radio and the vehicle were heard, not counted
        assert all(m.value == 0 for m in gcs.got("NAMED_VALUE_FLOAT")
                   if m.name == "FTH_SIGDRP")
        beats.on = True
        wait_for(lambda: any("ground station back" in t for t in gcs.texts(t_lost)), 15,
                 what="ground station back")
    finally:
        talkers.loop.close()
        gcs.close()
        svc.stop()
        sitl.stop()
