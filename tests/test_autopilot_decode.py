"""protocol/mavlink/autopilot.py on its own: decoding without a buffer, the rate requests."""

from __future__ import annotations

import math
from typing import Any

from config.settings import MavlinkSettings
from config.types import Measurement, Severity
from protocol.mavlink.autopilot import (
    AutopilotDecoder,
    is_rate_ack,
    pilot_failsafe_problem,
    rate_requests,
)
from protocol.mavlink.dialect import MAV_CMD_SET_MESSAGE_INTERVAL
from protocol.mavlink.frames import new_mavlink
from protocol.mavlink.messages import sensor_intervals_us

S = MavlinkSettings()
AP = new_mavlink(S.system_id, S.autopilot_component_id)


def _m(msg: Any) -> Any:
    msg.pack(AP)
    return msg


def _decoder() -> tuple[AutopilotDecoder, list[str], list[int]]:
    notices: list[str] = []
    backs: list[int] = []
    d = AutopilotDecoder(S, lambda: 1013.25, lambda text, sev: notices.append(text),
                         lambda: backs.append(1))
    return d, notices, backs


def test_a_depth_message_becomes_a_measurement_and_others_do_not() -> None:
    d, _, _ = _decoder()
    hud = _m(AP.vfr_hud_encode(0, 0, 0, 0, -4.25, 0))
    m = d.decode(hud, 1.0)
    assert d.depth_message == "VFR_HUD" or m is None
    if d.depth_message == "VFR_HUD":
        assert m == Measurement(1.0, "depth", 4.25)
    att = _m(AP.attitude_encode(1000, 0.0, 0.0, 0.0, 0, 0, 0))
    assert d.decode(att, 1.0) is None and d.stats.attitude == 1


def test_a_tilted_downward_sounder_is_tilt_compensated() -> None:
    d, _, _ = _decoder()
    d.decode(_m(AP.attitude_encode(1000, 0.3, 0.0, 0.0, 0, 0, 0)), 1.0)
    ds = _m(AP.distance_sensor_encode(1000, 30, 3000, 500, 1, 0, 25, 0, signal_quality=100))
    m = d.decode(ds, 1.1)
    assert m is not None and m.kind == "altitude" and m.valid
    assert math.isclose(m.value, 5.0 * math.cos(0.3))
    bad = _m(AP.distance_sensor_encode(1000, 30, 3000, 2999, 1, 0, 25, 0, signal_quality=100))
    m = d.decode(bad, 1.2)
    assert m is not None and not m.valid


def test_heartbeat_view_and_a_gap_reboot() -> None:
    d, notices, backs = _decoder()
    hb = _m(AP.heartbeat_encode(12, 3, 209, 19, 4))
    d.decode(hb, 0.0)
    assert (d.last_heartbeat_t, d.armed, d.mode, len(backs)) == (0.0, True, 19, 1)
    d.decode(hb, 1.0)
    assert d.stats.reboots == 0 and len(backs) == 1
    d.decode(hb, 5.0)
    assert d.stats.reboots == 1 and len(backs) == 2 and "back after" in notices[-1]


def test_rate_requests_ask_every_sensor_stream() -> None:
    mav = new_mavlink(S.system_id, S.component_id)
    msgs = rate_requests(mav, S)
    assert {(m.command, int(m.param1), int(m.param2)) for m in msgs} == {
        (MAV_CMD_SET_MESSAGE_INTERVAL, i, us) for i, us in sensor_intervals_us(S).items()}
    ack = _m(AP.command_ack_encode(MAV_CMD_SET_MESSAGE_INTERVAL, 0))
    assert is_rate_ack(ack, S)


def test_pilot_failsafe_problem_severities() -> None:
    disabled = pilot_failsafe_problem({"FS_PILOT_INPUT": 0.0})
    slow = pilot_failsafe_problem({"FS_PILOT_TIMEOUT": 5.0})
    assert disabled is not None and disabled[1] == Severity.CRITICAL
    assert slow is not None and slow[1] == Severity.WARNING
    assert pilot_failsafe_problem({"FS_PILOT_INPUT": 2.0, "FS_PILOT_TIMEOUT": 1.0}) is None
