"""Throttle sharing against `fathom sitl` (issue #16): the SITL routes another ground
station's pilot input to Fathom and reports RC_CHANNELS as ArduSub does, so the throttle
watch is tested here too, not only against the real ArduSub (tests/test_ardusub_e2e.py).

`fathom sitl --arm` and `fathom run` holding 3 m; a second pymavlink "GCS" (system 255) on
the SITL's own port sends a stick. A neutral MANUAL_CONTROL (what QGroundControl or Cockpit
sends with a joystick attached) reaches Fathom by the SITL's routing; an RC override of
channel 3 to the autopilot's component 1 is not routed, so only RC_CHANNELS shows it. Either
way Fathom yields — disengages — and says who took the channel.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import Repeating, wait_for
from pymavlink import mavutil
from runtime_harness import Gcs, start_service, start_sitl

from protocol.mavlink.dialect import (
    MAV_AUTOPILOT_INVALID,
    MAV_FRAME_LOCAL_NED,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
)

pytestmark = pytest.mark.e2e


class Stick:
    """A second ground station on the SITL's port sending `send(mav)` at 10 Hz, with its
    heartbeat, until closed."""

    def __init__(self, port: int, send: Callable[[Any], None]) -> None:
        self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255,
                                               source_component=190)
        self.send, self.sent = send, 0
        self.loop = Repeating(0.1, self._push)

    def _push(self) -> None:
        if self.sent % 10 == 0:
            self.conn.mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0,
                                         MAV_STATE_ACTIVE)
        self.send(self.conn.mav)
        self.sent += 1
        for _ in range(100):  # drain what the SITL sent us (bounded: it keeps sending)
            if self.conn.recv_match(blocking=False) is None:
                break

    def close(self) -> None:
        """Stop sending and disconnect."""
        self.loop.close()
        self.conn.close()


def neutral_manual_control(mav: Any) -> None:
    mav.manual_control_send(1, 0, 0, 500, 0, 0)


def override_1700_to_the_autopilot(mav: Any) -> None:
    mav.rc_channels_override_send(1, 1, 0, 0, 1700, 0, 0, 0, 0, 0)


@pytest.mark.parametrize(("send", "said"), [
    (neutral_manual_control, "RC3 held neutral by another GCS: yielding"),
    (override_1700_to_the_autopilot, "pilot throttle RC3 1700 us: yielding"),
], ids=["neutral-joystick-routed", "pilot-override-seen-in-rc-channels"])
def test_another_ground_stations_stick_makes_fathom_yield_and_say_who(
        tmp_path: Path, send: Callable[[Any], None], said: str) -> None:
    sitl, port, _ = start_sitl(tmp_path, "--depth", "3", "--arm")
    gcs = Gcs()
    svc = start_service(tmp_path, port, gcs.port, tmp_path / "state", "recorder.enabled=false")
    stick: Stick | None = None
    try:
        wait_for(lambda: gcs.heartbeat_191() is not None, 60, what="the service")
        gcs.engage()
        assert gcs.command(186, 3.0, MAV_FRAME_LOCAL_NED) == 0
        t0 = time.monotonic()
        wait_for(lambda: len([m for m in gcs.got("HEARTBEAT", t0)
                              if m.get_srcComponent() == 191]) >= 4, 30,
                 what="four seconds engaged with nobody else on the channel")
        assert not any("yielding" in t for t in gcs.texts()), gcs.texts()
        assert gcs.heartbeat_191().system_status == MAV_STATE_ACTIVE
        since = time.monotonic()
        stick = Stick(port, send)
        # the stick at Fathom's own 10 Hz, the hard case: a report shows whichever override
        # came last, and Fathom asks RC_CHANNELS at 7 Hz so that successive reports sample
        # seven instants of its period (at ArduSub's 2 Hz they sampled one, and this waited
        # for the two streams to drift: over 90 s in a CI run)
        wait_for(lambda: any(said in t for t in gcs.texts(since)), 30,
                 what=f"'{said}'")
        print(f"yielded {time.monotonic() - since:.1f} s after the stick started")
        wait_for(lambda: any("disengaged: throttle overridden" in t
                             for t in gcs.texts(since)), 10, what="the disengage")
        wait_for(lambda: (hb := gcs.heartbeat_191(time.monotonic() - 0.5)) is not None
                 and hb.system_status != MAV_STATE_ACTIVE, 10, what="Fathom released")
        assert not any("failsafe" in t for t in gcs.texts(since)), gcs.texts(since)
    finally:
        if stick is not None:
            stick.close()
        gcs.close()
        svc.stop()
        sitl.stop()
