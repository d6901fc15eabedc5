"""Streaming setpoints (SET_POSITION_TARGET_LOCAL_NED) and NAMED_VALUE_FLOAT telemetry."""

from __future__ import annotations

from gcs_fakes import FakeControl, Wire

from config.types import Estimate, ReferenceState, TelemetryRecord
from protocol.mavlink import setpoints as sp
from protocol.mavlink.gcs_telemetry import GcsTelemetry
from protocol.mavlink.setpoints import SetpointStream

ONLY_Z = 0b110111111011  # ignore everything but z


def _target(wire: Wire, z: float, mask: int = ONLY_Z, vz: float = 0.0, afz: float = 0.0,
            comp: int = 191, frame: int = 1) -> object:
    return wire.to_vehicle(wire.gcs.set_position_target_local_ned_encode(
        0, 1, comp, frame, mask, 0, 0, z, 0, 0, vz, 0, 0, afz, 0, 0))


def test_z_becomes_the_depth_target_with_feed_forward_per_type_mask() -> None:
    control, wire = FakeControl(), Wire()
    stream = SetpointStream(control)
    assert stream.handle(_target(wire, 3.0), 0.0)
    with_ff = ONLY_Z & ~sp.IGNORE_VZ & ~sp.IGNORE_AZ
    assert stream.handle(_target(wire, 3.5, with_ff, vz=0.2, afz=0.01), 0.1)
    force = with_ff | sp.FORCE_SET
    assert stream.handle(_target(wire, 3.6, force, vz=0.2, afz=5.0), 0.2)
    # set_target takes no acceleration (the fake would raise on a fourth argument): afz is
    # ignored at decode, as feed-forward and as a force alike
    assert control.targets[0] == ("depth", 3.0, None)
    frame, z, vz = control.targets[1]
    assert (frame, z, round(vz, 5)) == ("depth", 3.5, 0.2)
    assert len(control.targets) == 3 and round(control.targets[2][1], 5) == 3.6


def test_other_components_frames_and_z_less_setpoints_are_not_taken() -> None:
    control, wire = FakeControl(), Wire()
    stream = SetpointStream(control)
    assert not stream.handle(_target(wire, 3.0, comp=1), 0.0)
    assert stream.handle(_target(wire, 3.0, frame=7), 0.0)
    assert stream.handle(_target(wire, 3.0, mask=ONLY_Z | sp.IGNORE_Z), 0.0)
    assert control.targets == [] and stream.refused == 2
    assert "only LOCAL_NED" in control.texts[0][0]


def test_refusals_are_said_once_per_burst_not_at_stream_rate() -> None:
    control, wire = FakeControl(), Wire()
    stream = SetpointStream(control)
    for i in range(20):
        stream.handle(_target(wire, 99.0), i * 0.1)
    assert stream.refused == 20
    assert [t for t, _ in control.texts] == ["setpoint refused: depth 99 out of range"]


def test_a_stale_stream_holds_the_last_value_and_says_so_once() -> None:
    control, wire = FakeControl(), Wire()
    stream = SetpointStream(control)
    ff = ONLY_Z & ~sp.IGNORE_VZ
    stream.handle(_target(wire, 4.0, ff, vz=0.3), 0.0)
    stream.poll(0.5)
    assert not stream.stale
    for t in (1.5, 2.0, 5.0):
        stream.poll(t)
    assert stream.stale
    assert control.targets[-1] == ("depth", 4.0, None)
    assert [t for t, _ in control.texts] == ["setpoint stream stale: holding 4.00 m"]
    stream.handle(_target(wire, 4.2), 6.0)
    assert not stream.stale and control.texts[-1][0] == "setpoint stream resumed"


def _record(t: float) -> TelemetryRecord:
    est = Estimate(z=2.0, w=0.1, delta=-0.02, z_std=0.01, healthy=True, altitude=8.0)
    ref = ReferenceState("depth", 3.0, 2.5, 0.2, 0.0)
    return TelemetryRecord(t, 2, True, 2.01, None, est, ref, 4.5, 12.0, 0)


def test_named_values_go_out_at_the_configured_rate() -> None:
    wire = Wire()
    tele = GcsTelemetry(wire.vehicle, wire.send, rate_hz=2.0, extra=lambda: {"FTH_SIGDRP": 3})
    t = 0.0
    while t < 5.0:
        tele.poll(t, _record(t))
        t += 0.1
    values = wire.of_type("NAMED_VALUE_FLOAT")
    names = [v.name for v in values]
    assert names[:8] == ["FTH_Z", "FTH_H", "FTH_R", "FTH_W", "FTH_DLT", "FTH_U", "FTH_T",
                         "FTH_SIGDRP"]
    assert names.count("FTH_Z") == 10  # 5 s at 2 Hz
    first = {v.name: v.value for v in values[:8]}
    assert abs(first["FTH_Z"] - 2.01) < 1e-6 and first["FTH_H"] == 8.0
    assert first["FTH_R"] == 2.5 and first["FTH_U"] == 12.0 and first["FTH_T"] == 4.5
    assert abs(first["FTH_DLT"] + 0.02) < 1e-6
