"""Message mapping (depth, altitude, attitude, heartbeat) and the two thruster sinks."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from config.settings import MavlinkSettings
from protocol.mavlink import messages as mm
from protocol.mavlink.frames import new_mavlink
from protocol.mavlink.sinks import (
    UINT16_MAX,
    ManualControlSink,
    RcOverrideSink,
    make_sink,
    rpm_from_manual_control,
    rpm_from_rc_override,
)

MAV = new_mavlink(1, 1)
S = MavlinkSettings()


def roundtrip(msg: Any) -> Any:
    """Pack and decode, so tests see what the wire carries."""
    return new_mavlink().decode(bytearray(msg.pack(MAV)))


def distance(cm: int, lo: int = 20, hi: int = 5000, orientation: int = 25,
             quality: int = 0) -> Any:
    return roundtrip(MAV.distance_sensor_encode(0, lo, hi, cm, 0, 0, orientation, 0,
                                                signal_quality=quality))


def test_pressure_depth_is_hydrostatic_with_configured_density_and_gravity() -> None:
    settings = replace(S, water_density=1000.0, gravity=10.0)
    msg = roundtrip(MAV.scaled_pressure2_encode(0, 1013.25 + 100.0, 0.0, 1500))
    assert mm.depth_from_scaled_pressure(msg, 1013.25, settings) == pytest.approx(1.0, rel=1e-6)
    assert mm.depth_from(msg, settings, 1013.25) == pytest.approx(1.0, rel=1e-6)
    p = mm.depth_to_pressure(3.7, 1000.0, 1025.0, 9.80665)
    assert mm.pressure_to_depth(p, 1000.0, 1025.0, 9.80665) == pytest.approx(3.7)


def test_pressure_nan_or_zero_is_not_a_depth() -> None:
    for press in (math.nan, 0.0, math.inf):
        msg = roundtrip(MAV.scaled_pressure2_encode(0, press, 0.0, 1500))
        assert mm.depth_from_scaled_pressure(msg, 1013.25, S) is None


def test_vfr_hud_and_global_position_are_negated_to_depth() -> None:
    hud = roundtrip(MAV.vfr_hud_encode(0, 0, 0, 0, -2.5, 0))
    gpi = roundtrip(MAV.global_position_int_encode(0, 0, 0, 0, -2500, 0, 0, 0, 0))
    assert mm.depth_from_vfr_hud(hud) == pytest.approx(2.5)
    assert mm.depth_from_global_position(gpi) == pytest.approx(2.5)
    assert mm.depth_from(hud, replace(S, depth_source="vfr_hud"), 0.0) == pytest.approx(2.5)
    assert mm.depth_from(gpi, replace(S, depth_source="global_position"),
                         0.0) == pytest.approx(2.5)
    assert mm.depth_from(hud, S, 1013.25) is None  # configured source is pressure


def test_distance_sensor_valid_reading_is_metres_and_tilt_compensated() -> None:
    assert mm.altitude_from_distance_sensor(distance(250)) == pytest.approx(2.5)
    h = mm.altitude_from_distance_sensor(distance(250), roll=0.2, pitch=-0.1)
    assert h == pytest.approx(2.5 * math.cos(0.2) * math.cos(0.1))


@pytest.mark.parametrize("msg", [
    distance(250, orientation=0),   # forward-looking
    distance(10),                   # below min_distance
    distance(6000),                 # beyond max_distance
    distance(250, quality=1),       # flagged invalid
])
def test_distance_sensor_invalid_readings_are_none(msg: Any) -> None:
    assert mm.altitude_from_distance_sensor(msg) is None


def test_distance_sensor_quality_unknown_or_good_is_valid() -> None:
    assert mm.altitude_from_distance_sensor(distance(250, quality=0)) is not None
    assert mm.altitude_from_distance_sensor(distance(250, quality=100)) is not None
    assert mm.altitude_from_distance_sensor(distance(250), roll=math.nan) is None


def test_heartbeat_armed_flag_and_autopilot_identity() -> None:
    armed = roundtrip(MAV.heartbeat_encode(12, 3, 128 | 1, 19, 4))
    assert mm.is_armed(armed) and mm.is_autopilot_heartbeat(armed, S)
    assert not mm.is_armed(roundtrip(MAV.heartbeat_encode(12, 3, 1, 19, 3)))
    gcs = new_mavlink(255, 190)
    other = new_mavlink().decode(bytearray(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)))
    assert not mm.is_autopilot_heartbeat(other, S)


def test_sensor_intervals_ask_the_configured_rate_for_the_source_attitude_and_range() -> None:
    iv = mm.sensor_intervals_us(replace(S, sensor_rate_hz=20.0, sink="manual_control"))
    assert iv == {mm.MSG_ID["SCALED_PRESSURE2"]: 50_000, mm.MSG_ID["ATTITUDE"]: 50_000,
                  mm.MSG_ID["DISTANCE_SENSOR"]: 50_000}


def test_the_rc_override_sink_asks_rc_channels_out_of_step_with_the_tick() -> None:
    """7 Hz against the 10 Hz tick: seven reports sample seven instants of its period, where
    ArduSub's 2 Hz (or 10 Hz) samples one, so an override interleaved with ours is seen."""
    iv = mm.sensor_intervals_us(S)
    assert iv[mm.MSG_ID["RC_CHANNELS"]] == 142_857 and S.tick_hz == 10.0
    assert mm.report_phases(7.0, 10.0) == 7
    assert mm.report_phases(2.0, 10.0) == mm.report_phases(10.0, 10.0) == 1
    for tick in [t / 10 for t in range(10, 1001)]:  # the whole tick_hz range, 0.1 Hz apart
        hz = mm.throttle_report_hz(tick)
        assert mm.report_phases(hz, tick) >= mm.THROTTLE_REPORT_PHASES, (tick, hz)
        assert hz <= 13.0  # a light stream on a serial link: at most 13 × 54 bytes/s


def test_rc_override_touches_only_the_throttle_channel() -> None:
    sink = RcOverrideSink(S)
    msg = roundtrip(sink.encode(25.0))
    assert msg.chan3_raw == 1400  # ArduSub: 1500 − 4u, lower descends
    others = [getattr(msg, f"chan{i}_raw") for i in (1, 2, 4, 5, 6, 7, 8)]
    assert others == [UINT16_MAX] * 7
    assert all(getattr(msg, f"chan{i}_raw") == 0 for i in range(9, 19))
    assert (msg.target_system, msg.target_component) == (1, 1)
    assert roundtrip(sink.encode(-100.0)).chan3_raw == 1900
    assert roundtrip(sink.encode(500.0)).chan3_raw == 1100  # clamped to ±100 %
    assert roundtrip(sink.encode(math.nan)).chan3_raw == 1500
    assert [roundtrip(m).chan3_raw for m in sink.release()] == [0]


def test_rc_override_on_an_extension_channel_releases_with_65534() -> None:
    sink = RcOverrideSink(replace(S, throttle_channel=10, pwm_span=500))
    assert roundtrip(sink.encode(10.0)).chan10_raw == 1450
    assert roundtrip(sink.release()[0]).chan10_raw == 65534


def test_manual_control_moves_only_z_and_releases_neutral() -> None:
    sink = ManualControlSink(S)
    msg = roundtrip(sink.encode(40.0))
    assert (msg.x, msg.y, msg.z, msg.r) == (0, 0, 300, 0)
    assert roundtrip(sink.encode(-100.0)).z == 1000
    assert [roundtrip(m).z for m in sink.release()] == [500]


class Recorder:
    """A Sender that keeps what was sent and as whom."""

    def __init__(self) -> None:
        self.sent: list[tuple[Any, int, int]] = []

    def send_as(self, msg: Any, source_system: int, source_component: int) -> None:
        self.sent.append((msg, source_system, source_component))


def test_sinks_send_as_the_configured_gcs_system_id() -> None:
    for name in ("rc_override", "manual_control"):
        rec = Recorder()
        sink = make_sink(replace(S, sink=name, sink_system_id=42))
        assert sink.name == name
        sink.send(rec, 10.0)
        sink.send_release(rec)
        assert [(s, c) for _, s, c in rec.sent] == [(42, 190), (42, 190)]


@given(st.floats(-100.0, 100.0))
def test_sitl_inverse_mappings_recover_the_command(u: float) -> None:
    rc = roundtrip(RcOverrideSink(S).encode(u))
    back = rpm_from_rc_override(rc, 3, 1500, 400)
    assert back is not None and abs(back - u) <= 0.125 + 1e-9  # 1 µs = 0.25 %
    mc = roundtrip(ManualControlSink(S).encode(u))
    assert abs(rpm_from_manual_control(mc) - u) <= 0.1 + 1e-9  # 1 z unit = 0.2 %


def test_sitl_inverse_reads_untouched_and_released() -> None:
    rc = roundtrip(RcOverrideSink(S).release()[0])
    assert rpm_from_rc_override(rc, 3, 1500, 400) == 0.0
    assert rpm_from_rc_override(rc, 4, 1500, 400) is None
    assert rpm_from_rc_override(rc, 9, 1500, 400) is None
