"""The SITL autopilot in-process (no sockets): ArduSub behaviour on the wire, failsafe, faults."""

from __future__ import annotations

import argparse
import math
from collections import Counter
from typing import Any

import pytest

from config.settings import Settings
from protocol.mavlink import messages as mm
from protocol.mavlink.frames import new_mavlink
from protocol.mavlink.sinks import ManualControlSink, RcOverrideSink
from sim import scenarios
from sim.autopilot import SitlAutopilot, SitlOptions, _default_world, build
from sim.faults import FaultSet, parse_spec
from sim.sitl_arguments import add_arguments

SETTINGS = Settings()
GCS = new_mavlink(255, 190)
OTHER = new_mavlink(7, 190)
DECODER = new_mavlink()


def wire(mav: Any, msg: Any) -> Any:
    """Pack as `mav` and decode: the message as the autopilot receives it."""
    return DECODER.decode(bytearray(msg.pack(mav)))


def make(*faults: str, **options: Any) -> SitlAutopilot:
    opts = SitlOptions(**options)
    return SitlAutopilot(SETTINGS, _default_world(), FaultSet(parse_spec(f) for f in faults),
                         opts)


def run_for(ap: SitlAutopilot, seconds: float, rc_u: float | None = None,
            sink: Any = None) -> list[Any]:
    """Advance `seconds` in 10 ms steps, optionally streaming a pilot command at 10 Hz."""
    out: list[Any] = []
    steps = round(seconds / 0.01)
    for k in range(steps):
        if rc_u is not None and k % 10 == 0:
            s = sink or RcOverrideSink(SETTINGS.mavlink)
            ap.handle(wire(GCS, s.encode(rc_u)))
        ap.advance(0.01)
        out.extend(wire(ap.mav, m) for m in ap.outgoing())
    return out


def command(ap: SitlAutopilot, cmd: int, *params: float, mav: Any = GCS) -> list[Any]:
    p = [*params, *([0.0] * (7 - len(params)))]
    ap.handle(wire(mav, mav.command_long_encode(1, 1, cmd, 0, *p)))
    return [wire(ap.mav, m) for m in ap.outgoing()]


def acks(msgs: list[Any]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]


def test_heartbeat_is_an_ardusub_in_manual_and_streams_run_at_ardusub_defaults() -> None:
    msgs = run_for(make(), 10.0)
    hb = next(m for m in msgs if m.get_type() == "HEARTBEAT")
    assert (hb.type, hb.autopilot, hb.custom_mode) == (12, 3, 19)
    assert not mm.is_armed(hb) and mm.is_autopilot_heartbeat(hb, SETTINGS.mavlink)
    n = Counter(m.get_type() for m in msgs)
    expected = {"HEARTBEAT": 10, "ATTITUDE": 100, "VFR_HUD": 100, "GLOBAL_POSITION_INT": 30,
                "DISTANCE_SENSOR": 30, "SCALED_PRESSURE2": 20}
    for name, count in expected.items():
        assert abs(n[name] - count) <= 1, (name, n[name])


def test_arm_and_disarm_by_command_are_acked_and_shown_in_the_heartbeat() -> None:
    ap = make()
    out = command(ap, 400, 1)
    assert acks(out) == [(400, 0)]
    assert [m.text for m in out if m.get_type() == "STATUSTEXT"] == ["Arming motors"]
    hb = next(m for m in run_for(ap, 1.0, rc_u=0.0) if m.get_type() == "HEARTBEAT")
    assert mm.is_armed(hb)
    assert acks(command(ap, 400, 0)) == [(400, 0)] and not ap.armed
    assert acks(command(ap, 400, 3)) == [(400, 2)]  # DENIED


def test_set_message_interval_is_honoured_acked_reset_and_disabled() -> None:
    ap = make()
    assert acks(command(ap, 511, 137, 20_000)) == [(511, 0)]  # SCALED_PRESSURE2 at 50 Hz
    n = Counter(m.get_type() for m in run_for(ap, 4.0))
    assert abs(n["SCALED_PRESSURE2"] - 200) <= 2
    out = command(ap, 510, 137)
    interval = next(m for m in out if m.get_type() == "MESSAGE_INTERVAL")
    assert interval.interval_us == 20_000
    command(ap, 511, 137, 0)   # back to the default 2 Hz
    command(ap, 511, 30, -1)   # ATTITUDE off
    n = Counter(m.get_type() for m in run_for(ap, 4.0))
    assert abs(n["SCALED_PRESSURE2"] - 8) <= 1 and n["ATTITUDE"] == 0
    assert acks(command(ap, 511, 9999, 1000)) == [(511, 4)]  # FAILED: not a stream
    assert acks(command(ap, 31337)) == [(31337, 3)]           # UNSUPPORTED


def test_pressure_depth_matches_the_truth_with_a_clean_sensor() -> None:
    ap = make(z0=4.0)
    msgs = run_for(ap, 1.0)
    sp2 = [m for m in msgs if m.get_type() == "SCALED_PRESSURE2"][-1]
    depth = mm.depth_from_scaled_pressure(sp2, 1013.25, SETTINGS.mavlink)
    assert depth == pytest.approx(ap.plant.z, abs=0.005)
    hud = [m for m in msgs if m.get_type() == "VFR_HUD"][-1]
    assert mm.depth_from_vfr_hud(hud) == pytest.approx(ap.plant.z, abs=0.005)
    rng = [m for m in msgs if m.get_type() == "DISTANCE_SENSOR"][-1]
    assert mm.altitude_from_distance_sensor(rng) == pytest.approx(16.0, abs=0.02)


def test_rc_override_from_the_gcs_drives_the_vehicle_down_and_others_are_ignored() -> None:
    ap = make(armed=True, z0=2.0)
    for _ in range(50):
        ap.handle(wire(OTHER, RcOverrideSink(SETTINGS.mavlink).encode(80.0)))
        ap.advance(0.01)
    assert ap.u == 0.0 and ap.inputs_refused == 50
    run_for(ap, 5.0, rc_u=60.0)
    assert ap.u == pytest.approx(60.0, abs=0.25)
    assert ap.plant.z > 2.5 and ap.plant.thrust > 0.0
    z = ap.plant.z
    run_for(ap, 5.0, rc_u=-60.0)
    assert ap.plant.z < z and ap.plant.thrust < 0.0


def test_manual_control_z_below_500_descends() -> None:
    ap = make(armed=True, z0=2.0)
    run_for(ap, 5.0, rc_u=50.0, sink=ManualControlSink(SETTINGS.mavlink))
    assert ap.u == pytest.approx(50.0) and ap.plant.z > 2.5
    half = make(armed=True, z0=2.0, joystick_gain=0.5)
    run_for(half, 1.0, rc_u=50.0, sink=ManualControlSink(SETTINGS.mavlink))
    assert half.u == pytest.approx(25.0)


def test_input_stop_goes_neutral_then_disarms_after_3s_with_statustext() -> None:
    ap = make(armed=True, z0=2.0)
    run_for(ap, 2.0, rc_u=40.0)
    assert ap.u == pytest.approx(40.0, abs=0.25)
    out = run_for(ap, 0.6)
    assert ap.u == 0.0 and ap.armed  # neutral after the input hold, still armed
    out += run_for(ap, 2.0)
    assert ap.armed  # 2.6 s of silence
    out += run_for(ap, 0.6)
    assert not ap.armed
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert "Lost manual control" in texts and "Disarming motors" in texts
    hb = [m for m in out if m.get_type() == "HEARTBEAT"][-1]
    assert not mm.is_armed(hb) and hb.system_status == 5  # CRITICAL


def test_the_failsafe_watches_while_input_drives_unless_strict() -> None:
    idle = make(armed=True)  # `fathom sitl --arm`: nothing drives it yet
    release = RcOverrideSink(SETTINGS.mavlink)
    for _ in range(8):  # Fathom's start: the release level, then silence
        for frame in release.release():
            idle.handle(wire(GCS, frame))
        run_for(idle, 1.0)
    out = run_for(idle, 10.0)
    assert idle.armed and not idle.failsafe
    assert "Lost manual control" not in [m.text for m in out if m.get_type() == "STATUSTEXT"]
    run_for(idle, 0.5, rc_u=30.0)  # engaged: the input drives, the failsafe watches
    run_for(idle, 3.2)  # the driver died
    assert not idle.armed and idle.failsafe
    args = argparse.ArgumentParser()
    add_arguments(args)
    strict = build(args.parse_args(["--arm", "--failsafe-strict"]))  # ArduSub's rule
    run_for(strict, 2.9)
    assert strict.armed
    run_for(strict, 0.2)
    assert not strict.armed and strict.failsafe


def test_ftp_to_the_autopilot_is_nakked_at_once() -> None:
    ap = make()
    head = bytes([5, 0, 0, 4, 1, 0, 0, 0]) + bytes(4)  # seq 5, OpenFileRO, one byte of name
    ap.handle(wire(GCS, GCS.file_transfer_protocol_encode(0, 1, 1, list((head + b"x").ljust(
        251, b"\0")))))
    [nak] = [wire(ap.mav, m) for m in ap.outgoing()]
    raw = bytes(nak.payload)
    assert (nak.target_system, nak.target_component) == (255, 190)
    assert (raw[0], raw[3], raw[5]) == (6, 129, 4)  # seq + 1, NAK, for OpenFileRO


def test_reboot_command_stops_everything_then_returns_with_default_rates() -> None:
    ap = make(armed=True)
    command(ap, 511, 137, 20_000)
    out = command(ap, 246, 1)
    assert acks(out) == [(246, 0)]
    silent = run_for(ap, 1.5)
    assert silent == [] and not ap.armed
    back = run_for(ap, 5.0)
    assert any(m.get_type() == "HEARTBEAT" for m in back)
    assert any(m.get_type() == "STATUSTEXT" and "ArduSub" in m.text for m in back)
    n = Counter(m.get_type() for m in back[-200:] if m.get_type() == "SCALED_PRESSURE2")
    assert ap.reboots == 1 and n["SCALED_PRESSURE2"] <= 8  # 2 Hz again, not 50 Hz


def test_fault_reboot_window_silences_the_autopilot() -> None:
    ap = make("reboot@2+3", armed=True)
    before = run_for(ap, 2.0, rc_u=0.0)
    down = run_for(ap, 2.9)
    after = run_for(ap, 2.0)
    assert any(m.get_type() == "HEARTBEAT" for m in before)
    assert down == []
    hb = [m for m in after if m.get_type() == "HEARTBEAT"]
    assert hb and not mm.is_armed(hb[0])


def test_fault_depth_nan_spike_freeze_and_dropout_reach_the_wire() -> None:
    ap = make("depth-nan@1+1", "depth-spike:50@3+0.5", "depth-freeze@5+2",
              "depth-dropout@8+1", z0=3.0, armed=True)

    def depths(seconds: float, u: float = 0.0) -> list[float]:
        msgs = run_for(ap, seconds, rc_u=u)
        return [m.alt for m in msgs if m.get_type() == "VFR_HUD"]

    assert all(-d == pytest.approx(3.0, abs=0.01) for d in depths(0.95))
    assert all(math.isnan(d) for d in depths(1.0)[1:])
    depths(1.0)
    assert any(-d > 50.0 for d in depths(0.5))
    depths(1.5)
    frozen = depths(2.0, u=80.0)  # moving, but the reading does not change
    assert len(set(frozen[1:])) == 1 and ap.plant.z > 3.5
    depths(1.05)
    assert depths(0.8) == []


def test_fault_stuck_thruster_and_buoyancy_move_the_disarmed_vehicle() -> None:
    ap = make("thruster-stuck:50@0+5", z0=2.0)
    run_for(ap, 5.0)
    assert not ap.armed and ap.plant.z > 2.5
    heavy = make("buoyancy:20@0", z0=2.0)
    light = make(z0=2.0)
    run_for(heavy, 10.0)
    run_for(light, 10.0)
    assert heavy.plant.z > light.plant.z + 0.5


def test_fault_link_cut_drops_both_ways() -> None:
    ap = make("link-cut@1+2")
    run_for(ap, 1.2)
    assert command(ap, 400, 1) == [] and not ap.armed
    assert run_for(ap, 1.0) == []
    run_for(ap, 1.0)
    assert acks(command(ap, 400, 1)) == [(400, 0)]


def test_scenario_world_supplies_floor_and_sensors() -> None:
    ap = SitlAutopilot(SETTINGS, scenarios.get("terrain-steps"), FaultSet(),
                       SitlOptions(seed=3))
    msgs = run_for(ap, 3.0)
    ranges = [mm.altitude_from_distance_sensor(m) for m in msgs
              if m.get_type() == "DISTANCE_SENSOR"]
    assert ranges and all(r is not None and 2.0 < r < 4.0 for r in ranges)
