"""The online identifier's estimates on Zenoh `fathom/<vehicle>/identification` (issue #9).

The payload's round trip and refusals, the publisher's decimation and bounded queue, the
console's view and line; then real sessions on loopback: the publisher and the console's
subscriber in one process, and the real `fathom run` (SITL behind it) seen by
`fathom console`, with the identifier on (estimates arrive) and off (nothing on the key).
"""

from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import printed_port, wait_for
from runtime_harness import watched_service
from test_telemetry import _read_jsonl, _sample

from config.load import with_overrides
from config.settings import Settings
from protocol.mavlink.dialect import (
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_FRAME_LOCAL_NED,
)
from protocol.telemetry import IDENTIFICATION_QUEUE, TelemetryPublisher
from protocol.telemetry_schema import (
    IDENTIFICATION_VERSION,
    IdentificationMessage,
    SchemaError,
    decode_identification,
    encode_identification,
    identification_dict,
)
from service.console.model import FleetView
from service.console.render import plain, snapshot_lines
from service.console.subscriber import ConsoleSubscriber, Recording, console_config
from service.core.ident.online import OnlineEstimate
from service.runtime.telemetry_adapter import identification_from_estimate

VEHICLE = "medusa"
CHANGE_ALTITUDE = MAV_CMD_DO_CHANGE_ALTITUDE


def _estimate(t: float = 481.2, seq: int = 0, **kw: object) -> IdentificationMessage:
    """An estimate like the identifier's after a buoyancy change (δ drifted, α unsure)."""
    base: dict[str, object] = dict(
        seq=seq, t=t, theta=(-0.131234567, -2.4338, 0.02021, -0.0563),
        stderr=(0.0123, 0.05, 0.00031, 0.0011), confident=(False, True, True, True),
        drift=1.8123, drifting=True, rows=1560, data_s=312.0, run="3f9c01aa")
    base.update(kw)
    return IdentificationMessage(**base)  # type: ignore[arg-type]


def _settings(enabled: bool, **extra: object) -> Settings:
    return with_overrides(Settings(), {"identification.enabled": enabled,
                                       "telemetry.identification_hz": 1.0, **extra})


# ------------------------------------------------------------------ payload


def test_identification_round_trips_as_compact_versioned_json() -> None:
    m = _estimate()
    wire = encode_identification(m)
    assert len(wire) < 200 and b" " not in wire  # compact: short keys, no spaces
    d = json.loads(wire)
    assert d["v"] == IDENTIFICATION_VERSION and d["c"] == 0b1110 and d["f"] is True
    back = decode_identification(wire)
    assert back.theta[0] == pytest.approx(-0.131235)  # six significant digits
    assert back.theta[1:] == m.theta[1:] and back.stderr == m.stderr
    assert back.confident == m.confident and back.drifting and back.drift == m.drift
    assert (back.seq, back.t, back.rows, back.data_s, back.run) == (0, 481.2, 1560, 312.0,
                                                                    "3f9c01aa")


def test_a_non_finite_value_travels_as_null_and_comes_back_as_nan() -> None:
    wire = encode_identification(_estimate(stderr=(math.inf, 0.05, 0.00031, math.nan)))
    assert json.loads(wire)["e"][0] is None  # strict JSON: no NaN/Infinity tokens
    back = decode_identification(wire)
    assert math.isnan(back.stderr[0]) and math.isnan(back.stderr[3])
    assert identification_dict(back)["alpha"] == {"value": -0.131235, "stderr": None,
                                                  "confident": False}


def test_identification_decoder_refuses_unknown_versions_and_shapes() -> None:
    good = json.loads(encode_identification(_estimate()))
    with pytest.raises(SchemaError, match="version 2"):
        decode_identification(json.dumps(good | {"v": IDENTIFICATION_VERSION + 1}).encode())
    with pytest.raises(SchemaError, match="version None"):
        decode_identification(json.dumps({k: v for k, v in good.items() if k != "v"}).encode())
    with pytest.raises(SchemaError, match="'p' must list 4"):
        decode_identification(json.dumps(good | {"p": [1.0, 2.0, 3.0]}).encode())
    with pytest.raises(SchemaError, match="not a fathom identification"):
        decode_identification(json.dumps({k: v for k, v in good.items() if k != "k"}).encode())
    for junk in (b"[1, 2]", b"\x01\x00", b""):
        with pytest.raises(SchemaError):
            decode_identification(junk)


def test_adapter_carries_the_online_estimate_onto_the_wire() -> None:
    est = OnlineEstimate(t=12.5, theta=(-0.13, -2.4, 0.02, -0.03),
                         stderr=(0.05, 0.1, 0.001, 0.002), confident=(False, True, True, True),
                         drift=0.4, drifting=False, data_s=64.2)
    back = decode_identification(encode_identification(identification_from_estimate(est, 321)))
    assert back.t == 12.5 and back.theta == est.theta and back.stderr == est.stderr
    assert back.confident == est.confident and back.drift == 0.4 and not back.drifting
    assert back.rows == 321 and back.data_s == 64.2


# ------------------------------------------------------------------ publisher queueing


def test_offer_identification_decimates_numbers_and_drops_oldest() -> None:
    pub = TelemetryPublisher(_settings(True), dict)  # not started: nothing drains the queue
    taken: list[float] = []
    for k in range(200):  # 20 s of a 10 Hz tick with a little jitter
        t = k * 0.1 + (0.003 if k % 3 else -0.003)
        if pub.identification_due(t):
            taken.append(t)
        pub.offer_identification(_estimate(t=t, run=""))
    st = pub.stats
    assert len(taken) == st.identification_queued == 21  # t = -0.003 … 19.903: one a second
    assert all(abs(b - a - 1.0) < 0.1 + 1e-9 for a, b in itertools.pairwise(taken))  # slack
    assert st.identification_dropped == 21 - IDENTIFICATION_QUEUE
    queued = list(pub._ident)
    assert [m.seq for m in queued] == list(range(21 - IDENTIFICATION_QUEUE, 21))
    assert [m.t for m in queued] == taken[-IDENTIFICATION_QUEUE:]
    assert {m.run for m in queued} == {pub._run}  # stamped with the publisher's run
    counters = pub.status_payload()["counters"]
    assert isinstance(counters, dict) and counters["identification_queue"] == len(queued)


def test_offer_identification_is_ignored_while_the_identifier_is_off() -> None:
    pub = TelemetryPublisher(_settings(False), dict)
    assert not pub.identification_due(0.0)
    pub.offer_identification(_estimate(t=0.0))
    assert pub.stats.identification_queued == 0 and not pub._ident


# ------------------------------------------------------------------ console view


def test_console_shows_the_latest_estimate_per_vehicle() -> None:
    view = FleetView()
    view.on_alive(VEHICLE, True, 0.0)
    view.on_telemetry(VEHICLE, _sample(), 0.0)
    assert view.snapshot(0.0)["vehicles"][VEHICLE]["identification"] is None  # type: ignore[index]
    view.on_identification(VEHICLE, _estimate(seq=5), 10.0)
    view.on_identification(VEHICLE, _estimate(seq=4, drifting=False), 10.1)  # late: ignored
    snap = view.snapshot(10.5)["vehicles"][VEHICLE]  # type: ignore[index]
    ident = snap["identification"]
    assert ident["seq"] == 5 and ident["drifting"] is True and ident["age_s"] == 0.5
    assert ident["delta"] == {"value": -0.0563, "stderr": 0.0011, "confident": True}
    assert ident["received"] == 1
    text = plain(snapshot_lines(view.snapshot(10.5), {}, 160, 4, 60.0))
    line = next(x for x in text.splitlines() if x.startswith("  model"))
    assert "α -0.131±0.01? β -2.43±0.05 " in line  # ±1σ; ? = not confident
    assert "δ -0.0563±0.001 " in line and "DRIFT 1.8×" in line
    assert "312 s data, 0.5 s ago" in line
    narrow = plain(snapshot_lines(view.snapshot(10.5), {}, 90, 4, 60.0))  # cut: age goes first
    assert "DRIFT 1.8×" in narrow and max(len(x) for x in narrow.splitlines()) <= 90
    view.on_identification(VEHICLE, _estimate(seq=0, run="b", drift=0.2, drifting=False), 11.0)
    text = plain(snapshot_lines(view.snapshot(11.0), {}, 160, 4, 60.0))
    assert "drift 0.2×" in text and "DRIFT" not in text  # a new run numbers from 0 again


# ------------------------------------------------------------------ real sessions


def _listen(port: int, enabled: bool) -> Settings:
    return _settings(enabled, **{"telemetry.listen": [f"tcp/127.0.0.1:{port}"],
                                 "telemetry.connect": [], "telemetry.scouting": False})


@pytest.mark.parametrize("enabled", [True, False])
def test_estimates_reach_the_console_over_zenoh_only_when_enabled(
        tmp_path: Path, enabled: bool) -> None:
    settings = _listen(0, enabled)  # the OS picks the port; the publisher says which
    pub = TelemetryPublisher(settings, dict)
    pub.start()
    port = printed_port(lambda: " ".join(pub.listening), "tcp/", what="the publisher's port")
    rec = tmp_path / "rec.jsonl"
    recording = Recording(str(rec))
    view = FleetView()
    sub = ConsoleSubscriber(view, console_config(
        settings.telemetry, "peer", [], [f"tcp/127.0.0.1:{port}"]), "*", recording)
    try:
        sub.open()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 20.0:  # a 10 Hz "tick": records and estimates offered
            t = time.monotonic() - t0
            pub.offer(_sample(t=t))
            pub.offer_identification(_estimate(t=t, data_s=round(t, 1)))
            records = [r for r in _read_jsonl(rec) if r["kind"] == "telemetry"]
            if len(records) >= 25:  # 5 s of records at 5 Hz: the link is up and carrying
                break
            time.sleep(0.1)
        lines = _read_jsonl(rec)
        kinds = [r["kind"] for r in lines]
        assert kinds.count("telemetry") >= 25
        ident = view.snapshot(time.monotonic())["vehicles"][VEHICLE]["identification"]  # type: ignore[index]
        if enabled:
            ts = [float(r["data"]["t"]) for r in lines if r["kind"] == "identification"]  # type: ignore[index]
            assert len(ts) >= 3 and pub.stats.identification_published >= len(ts)
            steps = sorted(b - a for a, b in itertools.pairwise(ts))
            assert steps[0] > 0.85 and steps[len(steps) // 2] == pytest.approx(1.0, abs=0.15)
            assert ident["gamma"]["value"] == 0.02021 and ident["drifting"] is True
            assert ident["run"] == pub._run and sub.decode_errors == 0
        else:
            assert "identification" not in kinds and ident is None
            assert pub.stats.identification_published == 0 and pub._ident_pub is None
    finally:
        sub.close()
        recording.close()
        pub.close(linger_s=0.0)


@pytest.mark.e2e
@pytest.mark.parametrize("enabled", [True, False])
def test_the_running_service_sends_estimates_only_with_the_identifier_on(
        tmp_path: Path, enabled: bool) -> None:
    """`fathom run` engaged and diving to 2 m: the estimates reach a recording console and the
    one-shot snapshot at `identification_hz`; with the identifier off, only records come."""
    with watched_service(tmp_path, "telemetry.identification_hz=2.0",
                         f"identification.enabled={str(enabled).lower()}") as rig:
        gcs, rec = rig.gcs, rig.rec

        def console_once() -> dict[str, Any]:
            found: dict[str, Any] = rig.console_once().get(VEHICLE, {})
            return found

        def recorded(kind: str) -> list[dict[str, object]]:
            return [r for r in _read_jsonl(rec) if r["kind"] == kind]

        assert gcs.command(CHANGE_ALTITUDE, 2.0, MAV_FRAME_LOCAL_NED) == 0
        dive = time.monotonic()

        if enabled:  # rows need the vehicle below min_depth_m under our thrust
            wait_for(lambda: len(recorded("identification")) >= 6, 90, step=0.5,
                     what="six estimates in the recording")
            print(f"first estimate {float(recorded('identification')[0]['mono']) - dive:.1f} s "  # type: ignore[arg-type]
                  "after the dive command")
            ts = [float(r["data"]["t"]) for r in recorded("identification")]  # type: ignore[index]
            steps = sorted(b - a for a, b in itertools.pairwise(ts))
            assert steps[len(steps) // 2] == pytest.approx(0.5, abs=0.05)  # 2 Hz
            v = wait_for(lambda: (s := console_once()).get("identification") and s, 60,
                         step=1.0, what="the estimate in the console's snapshot")
            ident = v["identification"]
            assert ident["rows"] > 0 and ident["data_s"] > 0.0
            for name in ("alpha", "beta", "gamma", "delta"):
                p = ident[name]
                assert math.isfinite(p["value"]) and p["stderr"] > 0.0, (name, p)
            status = v["status"]
            assert status["counters"]["identification_published"] > 0
            assert "identification" in status
        else:  # records for longer after the dive than estimates took to come when on
            wait_for(lambda: len([r for r in recorded("telemetry")
                                  if float(r["mono"]) > dive]) >= 100, 90,  # type: ignore[arg-type]
                     step=0.5, what="20 s of records after the dive began")
            v = console_once()
            assert v["state"] == "live" and v["identification"] is None
            status = v["status"]
            assert "identification" not in status
            assert status["counters"]["identification_published"] == 0
            assert recorded("identification") == []
        assert rig.service.stop() == 0
