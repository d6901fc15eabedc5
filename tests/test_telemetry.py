"""Telemetry over Zenoh: wire schema, the publisher's queueing, the console, and real sessions.

The end-to-end test runs the real publisher (in tests/zenoh_vehicle.py, the control core on a
simulated plant at 10 Hz) and `fathom console` as separate processes over loopback TCP with
explicit endpoints on free ports and scouting off.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import RealTime, printed_port, wait_for

from config.load import digest, load, with_overrides
from config.schema import ConfigError
from config.settings import Settings
from config.types import Measurement, Mode
from protocol.telemetry import TelemetryPublisher
from protocol.telemetry_schema import (
    RECORD_BUDGET_BYTES,
    RECORD_BYTES,
    SCHEMA_VERSION,
    EventMessage,
    LinkHealth,
    SchemaError,
    TelemetrySample,
    decode_event,
    decode_record,
    encode_event,
    encode_record,
)
from protocol.zenoh_session import session_config
from service.console.model import FleetView
from service.console.render import braille_plot, plain, snapshot_lines
from service.core.tick import ControlCore, TickInputs
from service.runtime.telemetry_adapter import sample_from_record

ROOT = Path(__file__).resolve().parent.parent
VEHICLE = ROOT / "tests" / "zenoh_vehicle.py"


def _sample(t: float = 1.0, **kw: object) -> TelemetrySample:
    base: dict[str, object] = dict(
        t=t, mode=2, engaged=True, frame_altitude=False, depth=1.0, altitude=None,
        depth_est=1.01, altitude_est=None, velocity=0.1, delta=-0.01, depth_std=0.02, r=1.0,
        r_dot=0.1, r_ddot=0.0, target=1.5, thrust_n=3.0, rpm_pct=12.0, reasons=8)
    base.update(kw)
    return TelemetrySample(**base)  # type: ignore[arg-type]


# ------------------------------------------------------------------ schema


def test_record_round_trips_within_the_radio_budget() -> None:
    s = _sample(link=LinkHealth(0b101, 0.25, math.nan))
    wire = encode_record(s, 41)
    assert len(wire) == RECORD_BYTES <= RECORD_BUDGET_BYTES
    back = decode_record(wire)
    assert back.seq == 41 and back.engaged and back.mode == 2 and back.reasons == 8
    assert back.altitude is None and back.altitude_est is None  # None travels as NaN
    assert back.depth_est == pytest.approx(1.01, abs=1e-6)
    assert back.link.bits == 0b101 and math.isnan(back.link.gcs_age_s)


def test_decoder_refuses_other_schema_versions_and_sizes() -> None:
    wire = bytearray(encode_record(_sample(), 0))
    wire[0] = SCHEMA_VERSION + 1
    with pytest.raises(SchemaError, match="version"):
        decode_record(bytes(wire))
    with pytest.raises(SchemaError, match="bytes"):
        decode_record(encode_record(_sample(), 0)[:-1])
    with pytest.raises(SchemaError):
        decode_event(b'{"v": 99, "n": 0}')


def test_event_round_trips_as_compact_json() -> None:
    e = EventMessage(7, 12.5, 1.7e9, "failsafe", "depth stale: thrusters released", 2)
    wire = encode_event(e)
    assert b" " not in wire.split(b'"x"')[0]  # compact separators
    assert decode_event(wire) == e


def test_adapter_carries_the_core_record_onto_the_wire() -> None:
    core = ControlCore(Settings())
    core.set_mode(0.0, Mode.DEPTH_PRECISE)
    out = core.tick(TickInputs(0.0, (Measurement(0.0, "depth", 2.0),)))
    out = core.tick(TickInputs(0.1, (Measurement(0.1, "depth", 2.0),)))
    s = sample_from_record(out.record, LinkHealth(1, 0.1, 2.0))
    back = decode_record(encode_record(s, 3))
    assert back.mode == int(Mode.DEPTH_PRECISE) and not back.engaged
    assert back.depth == pytest.approx(2.0)
    assert out.record.estimate is not None
    assert back.depth_est == pytest.approx(out.record.estimate.z, abs=1e-5)
    assert back.reasons == out.record.reasons


# ------------------------------------------------------------------ publisher queueing


def test_offer_decimates_to_rate_and_drops_oldest_when_the_queue_is_full() -> None:
    settings = with_overrides(Settings(), {"telemetry.rate_hz": 5.0, "telemetry.queue": 4})
    pub = TelemetryPublisher(settings, dict)  # not started: nothing drains the queue
    for k in range(40):  # 4 s of a 10 Hz tick with a little jitter
        pub.offer(_sample(t=k * 0.1 + (0.003 if k % 3 else -0.003)))
    st = pub.stats
    assert st.offered == 40
    assert st.queued == 20 and st.decimated == 20  # exactly every other tick at 5 Hz
    assert st.dropped == 16  # queue of 4: the 16 oldest went
    assert [seq for seq, _ in pub._records] == [16, 17, 18, 19]


def test_status_payload_names_version_digest_and_counters() -> None:
    settings = Settings()
    pub = TelemetryPublisher(settings, lambda: {"health": "degraded", "mode": "precise"})
    pub.event(0.0, "engaged", "engaged", 6)
    st = pub.status_payload()
    assert st["config_digest"] == digest(settings)
    assert st["health"] == "degraded" and st["mode"] == "precise"
    counters = st["counters"]
    assert isinstance(counters, dict) and counters["events"] == 1
    broken = TelemetryPublisher(settings, lambda: 1 / 0)  # type: ignore[arg-type, return-value]
    assert broken.status_payload()["health"] == "unknown"


# ------------------------------------------------------------------ console view


def test_console_marks_stale_data_and_lost_vehicles() -> None:
    view = FleetView(window_s=60.0, stale_s=2.0)
    view.on_alive("medusa", True, 0.0)
    for k in range(10):
        view.on_telemetry("medusa", _sample(t=k * 0.2, seq=k), k * 0.2)
    snap = view.snapshot(2.0)["vehicles"]["medusa"]  # type: ignore[index]
    assert snap["state"] == "live" and snap["loss_pct"] == 0.0 and snap["mode"] == "depth-precise"
    assert view.snapshot(10.0)["vehicles"]["medusa"]["state"] == "stale"  # type: ignore[index]
    view.on_alive("medusa", False, 11.0)
    snap = view.snapshot(11.0)["vehicles"]["medusa"]  # type: ignore[index]
    assert snap["state"] == "lost"
    text = plain(snapshot_lines(view.snapshot(11.0), {"medusa": view.history("medusa")},
                                100, 4, 60.0))
    assert "LOST" in text and "ENGAGED" in text and "thrust +3.0 N" in text


def test_loss_counts_sequence_gaps() -> None:
    view = FleetView()
    for k in (0, 1, 2, 5, 6, 9):
        view.on_telemetry("v", _sample(seq=k), 0.0)
    assert view.snapshot(0.0)["vehicles"]["v"]["loss_pct"] == 40.0  # type: ignore[index]


def test_braille_plot_puts_deeper_lower_and_marks_reference_cells() -> None:
    pts = [(t * 1.0, 1.0 + t / 10, 2.0) for t in range(11)]
    rows, ref_only, lo, hi = braille_plot(pts, 20, 3, 10.0, invert=True)
    assert (lo, hi) == (1.0, 2.0) and len(rows) == 3 and all(len(r) == 20 for r in rows)
    assert rows[0][0] != " " and rows[-1][-1] != " "  # shallow start top-left, deep end
    assert any(any(m) for m in ref_only)  # reference (2.0) cells where the depth is not


# ------------------------------------------------------------------ real sessions


def _read_jsonl(path: Path) -> list[dict[str, object]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError):  # a line being written
            out.append(json.loads(line))
    return out


def _vehicle(port: int, stats: Path, rate_hz: float = 5.0) -> list[str]:
    return [sys.executable, str(VEHICLE), "--stats", str(stats), "--event-period", "0.5",
            "--set", f'telemetry.listen=["tcp/127.0.0.1:{port}"]',
            "--set", f"telemetry.rate_hz={rate_hz}"]


def _stop(p: subprocess.Popen[bytes]) -> None:
    p.send_signal(signal.SIGTERM)
    p.wait(timeout=20)


@pytest.mark.e2e
def test_console_receives_rate_events_status_and_follows_liveliness(
        tmp_path: Path, procs: list[subprocess.Popen[bytes]], realtime: RealTime) -> None:
    rec = tmp_path / "rec.jsonl"
    stats1, stats2 = tmp_path / "v1.json", tmp_path / "v2.json"
    out1 = tmp_path / "v1.out"
    with out1.open("wb") as fh:  # port 0: the vehicle prints the port it got
        v1 = subprocess.Popen(_vehicle(0, stats1), cwd=ROOT, stdout=fh)
    procs.append(v1)
    port = printed_port(out1.read_text, "listening on ", what="the vehicle's Zenoh port")
    time.sleep(2.0)  # the console joins late: history must give it the first events
    console = subprocess.Popen(
        [sys.executable, "-m", "service", "console", "--connect", f"tcp/127.0.0.1:{port}",
         "--headless", "--record", str(rec)], cwd=ROOT)
    procs.append(console)
    wait_for(lambda: sum(r["kind"] == "telemetry" for r in _read_jsonl(rec)) >= 30, 60,
          "30 telemetry records")
    # the status queryable answers a second console's one-shot query
    once = subprocess.run(
        [sys.executable, "-m", "service", "console", "--connect", f"tcp/127.0.0.1:{port}",
         "--once", "--json", "--wait", "2"], cwd=ROOT, capture_output=True, timeout=60)
    assert once.returncode == 0, once.stderr
    snap = json.loads(once.stdout)["vehicles"]["medusa"]
    status = snap["status"]
    assert status["config_digest"] == digest(with_overrides(load(None), {
        "telemetry.listen": ["tcp/127.0.0.1:0"], "telemetry.rate_hz": 5.0}))
    assert status["health"] == "ok" and status["counters"]["published"] > 0
    assert snap["state"] == "live" and snap["engaged"] is True
    _stop(v1)
    wait_for(lambda: any(r["kind"] == "alive" and r["data"] is False for r in _read_jsonl(rec)),
          60, "the liveliness token to go")
    v2 = subprocess.Popen(_vehicle(port, stats2), cwd=ROOT)  # restarted on the port it had
    procs.append(v2)
    wait_for(lambda: [r["data"] for r in _read_jsonl(rec) if r["kind"] == "alive"][-1] is True,
          60, "the liveliness token to come back")
    n_before = sum(r["kind"] == "telemetry" for r in _read_jsonl(rec))
    wait_for(lambda: sum(r["kind"] == "telemetry" for r in _read_jsonl(rec)) > n_before + 5, 60,
          "telemetry after the restart")
    _stop(v2)
    wait_for(lambda: [r["data"] for r in _read_jsonl(rec) if r["kind"] == "alive"].count(False)
             == 2, 60, "the second liveliness token to go")
    console.send_signal(signal.SIGINT)
    console.wait(timeout=20)

    records = _read_jsonl(rec)
    alive = [r["data"] for r in records if r["kind"] == "alive"]
    assert alive == [True, False, True, False]
    first_run = records[:next(i for i, r in enumerate(records)
                              if r["kind"] == "alive" and r["data"] is False)]
    # every event of the first run, in order, from the first one (late joiner)
    published = json.loads(stats1.read_text())["stats"]["events"]
    seqs = [r["data"]["seq"] for r in first_run if r["kind"] == "event"]  # type: ignore[index]
    assert published >= 10 and seqs == list(range(published))
    # telemetry at the configured 5 Hz: vehicle-time spacing of consecutive records
    ts = [r["data"]["t"] for r in first_run if r["kind"] == "telemetry"]  # type: ignore[index]
    gaps = sorted(b - a for a, b in itertools.pairwise(ts))
    assert gaps[len(gaps) // 2] == pytest.approx(0.2, abs=0.02)
    rx = [r["mono"] for r in first_run if r["kind"] == "telemetry"]
    rate = (len(rx) - 1) / (rx[-1] - rx[0])  # type: ignore[operator]
    realtime.check(4.0 < rate < 6.0, f"telemetry arrived at {rate:.1f} Hz by the wall clock")


def test_console_delivers_events_in_order_across_gaps_and_runs() -> None:
    view = FleetView()

    def ev(seq: int, run: str = "a") -> EventMessage:
        return EventMessage(seq, float(seq), 0.0, "c", f"e{seq}", 6, run)

    assert view.on_event("v", ev(2)) == []  # a late joiner saw 2 first: 0 and 1 come later
    assert view.on_event("v", ev(3)) == []
    assert view.gaps() == [("v", "a", 0)]
    assert [e.seq for e in view.on_event("v", ev(0))] == [0]
    assert [e.seq for e in view.on_event("v", ev(1))] == [1, 2, 3]
    assert view.on_event("v", ev(2)) == []  # recovered twice: delivered once
    assert view.on_event("v", ev(6)) == []
    assert [e.seq for e in view.history_answered("v", "a")] == [6]  # 4, 5 lost for good
    assert [e.seq for e in view.on_event("v", ev(0, "b"))] == [0]  # the publisher restarted
    snap = view.snapshot(0.0)["vehicles"]["v"]  # type: ignore[index]
    assert snap["events_total"] == 6 and snap["events_skipped"] == 2
    assert snap["events_duplicate"] == 1


def test_session_config_maps_lease_retry_tls_and_auth(tmp_path: Path) -> None:
    pw = tmp_path / "pw"
    pw.write_text("s3cret\n")
    t = with_overrides(Settings(), {
        "telemetry.mode": "client", "telemetry.connect": ["tls/shore:7447"],
        "telemetry.lease_s": 4.0, "telemetry.retry_max_s": 2.0,
        "telemetry.tls_root_ca": "ca.pem", "telemetry.tls_cert": "v.pem",
        "telemetry.tls_key": "v.key", "telemetry.tls_mtls": True, "telemetry.user": "fleet",
        "telemetry.password_file": str(pw)}).telemetry
    conf = session_config(t)

    def get(k: str) -> Any:
        return json.loads(conf.get_json(k))

    assert get("mode") == "client" and get("connect/endpoints") == ["tls/shore:7447"]
    assert get("transport/link/tx/lease") == 4000 and get("transport/link/tx/keep_alive") == 4
    assert get("transport/unicast/open_timeout") == 4000
    assert get("connect/retry")["period_max_ms"] == 2000
    assert get("scouting/multicast/enabled") is False
    tls = get("transport/link/tls")
    assert tls["root_ca_certificate"] == "ca.pem" and tls["connect_certificate"] == "v.pem"
    assert tls["listen_private_key"] == "v.key" and tls["enable_mtls"] is True
    auth = get("transport/auth/usrpwd")
    assert auth["user"] == "fleet" and auth["password"] == "s3cret"
    with pytest.raises(ConfigError, match="password_file"):
        session_config(with_overrides(Settings(), {"telemetry.user": "x"}).telemetry)
    with pytest.raises(ConfigError, match="tls_cert"):
        session_config(with_overrides(Settings(), {"telemetry.tls_cert": "v.pem"}).telemetry)


def test_publisher_refuses_an_unreadable_password_file_at_construction(tmp_path: Path) -> None:
    settings = with_overrides(Settings(), {"telemetry.user": "fleet",
                                           "telemetry.password_file": str(tmp_path / "no")})
    with pytest.raises(ConfigError, match="password_file"):
        TelemetryPublisher(settings, dict)


def test_history_replay_returns_every_missing_event_not_only_the_last() -> None:
    """The console fills an event gap from the vehicle's history queryable; every reply has
    the same key, so a default-consolidated query would return only the end marker."""
    from service.console.subscriber import ConsoleSubscriber, console_config

    settings = with_overrides(Settings(), {
        "telemetry.listen": ["tcp/127.0.0.1:0"], "telemetry.connect": [],
        "telemetry.scouting": False})
    pub = TelemetryPublisher(settings, dict)
    pub.start()
    sub = None
    try:
        for i in range(5):
            pub.event(float(i), "test", f"event {i}", 6)
        wait_for(lambda: len(pub._sent) >= 5, 30, "five events sent", step=0.05)
        assert len(pub._sent) == 5
        endpoint = wait_for(lambda: pub.listening, 30, "the publisher's bound endpoint")[0]
        sub = ConsoleSubscriber(FleetView(), console_config(
            settings.telemetry, "peer", [], [endpoint]), "*")
        sub.open()
        wait_for(lambda: settings.vehicle.name in sub.view.names(), 30,
                 "the publisher's liveliness token heard (the link is up)")
        # a console that heard only the last event: seq 0..3 missing
        sub.view = gap = FleetView()
        last = decode_event(pub._sent[-1][1])
        gap.on_event(settings.vehicle.name, last)
        assert gap.gaps() == [(settings.vehicle.name, last.run, 0)]
        deadline = time.monotonic() + 30.0
        while gap.gaps() and time.monotonic() < deadline:
            sub._replay(settings.vehicle.name, last.run, 0)
        snap = gap.snapshot(time.monotonic())["vehicles"][settings.vehicle.name]  # type: ignore[index]
        assert [e["text"] for e in snap["events"]] == [f"event {i}" for i in range(5)]
        assert snap["events_skipped"] == 0
    finally:
        if sub is not None:
            sub.close()
        pub.close(linger_s=0.0)
