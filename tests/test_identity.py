"""Fathom's own HEARTBEAT and STATUSTEXT encoders (protocol/mavlink/identity.py)."""

from __future__ import annotations

from typing import Any

from config.types import Mode, Severity
from protocol.mavlink import identity
from protocol.mavlink.dialect import (
    MAV_AUTOPILOT_INVALID,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    MAV_TYPE_ONBOARD_CONTROLLER,
)
from protocol.mavlink.frames import new_mavlink


def test_heartbeat_says_mode_and_health() -> None:
    mav = new_mavlink(1, 191)
    hb = identity.heartbeat(mav, Mode.ALTITUDE, engaged=True, critical=False)
    assert (hb.type, hb.autopilot, hb.custom_mode) == (MAV_TYPE_ONBOARD_CONTROLLER,
                                                       MAV_AUTOPILOT_INVALID, 3)
    assert hb.system_status == MAV_STATE_ACTIVE
    assert identity.heartbeat(mav, Mode.OFF, False, False).system_status == MAV_STATE_STANDBY
    assert identity.heartbeat(mav, Mode.OFF, True, True).system_status == MAV_STATE_CRITICAL


def test_fit_and_text_ids() -> None:
    assert identity.fit("x" * 80) == "x" * identity.STATUSTEXT_LEN
    assert identity.fit("short") == "short"
    assert 1 <= identity.text_id(0.0) <= identity.TEXT_ID_MAX
    assert 1 <= identity.text_id(65.535) <= identity.TEXT_ID_MAX
    assert identity.text_id(1.0) != identity.text_id(1.002)


class _Wire:
    def __init__(self) -> None:
        self.mav = new_mavlink(1, 191)
        self.sent: list[Any] = []

    def send(self, msg: Any) -> None:
        self.sent.append(msg)


def test_send_statustext_chunks_a_long_text_under_one_id() -> None:
    wire = _Wire()
    identity.send_statustext(wire, "y" * 120, Severity.WARNING, 12.0)
    assert [len(m.text) for m in wire.sent] == [50, 50, 20]
    assert {m.id for m in wire.sent} == {identity.text_id(12.0)}
    assert all(m.severity == Severity.WARNING for m in wire.sent)
