"""The console facing a hostile peer on its (unauthenticated) zenoh session.

Any peer that reaches the console's session can publish under any vehicle's keys. These tests
run the real vehicle (tests/zenoh_vehicle.py: the control core on a simulated plant feeding the
real publisher), a console (the real `ConsoleSubscriber`, and `fathom console` itself) and a
hostile zenoh session of the test's own, all on loopback with explicit endpoints (the console
listens, the others connect): 1e400 / NaN / huge ints / wrong types / 1 MB event texts /
10,000 events/s / forged record numbers / fake vehicle names. Nothing may print a traceback,
every refused payload is counted by key and reason, memory stays bounded, the real vehicle's
events still show, the loss figure is not forged, and `--once --json` is strict JSON.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh
from runtime_harness import ROOT, wait_for
from test_telemetry import _sample

from config.load import with_overrides
from config.settings import Settings
from protocol.telemetry_schema import (
    EventMessage,
    SchemaError,
    decode_event,
    decode_identification,
    decode_record,
    encode_event,
    encode_record,
)
from protocol.zenoh_session import session_config
from service.console import model
from service.console.model import FleetView
from service.console.render import plain, snapshot_lines
from service.console.subscriber import (
    UNAUTHENTICATED,
    ConsoleSubscriber,
    console_config,
    dumps_strict,
    session_warning,
)

VEHICLE = ROOT / "tests" / "zenoh_vehicle.py"
REAL = "medusa"
GHOST = "ghost"
HEARD_S = 60.0


def _snap(view: FleetView, now: float) -> Any:
    """The view's snapshot, loosely typed for the assertions."""
    return view.snapshot(now)


def _strict_loads(text: str | bytes) -> Any:
    """json.loads that refuses NaN / Infinity (what any strict JSON reader does)."""
    def refuse(name: str) -> object:
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


def _event(n: object = 0, run: object = "f0rged00", **over: object) -> bytes:
    d: dict[str, object] = {"v": 1, "r": run, "n": n, "t": 1.0, "w": 1.7e9, "c": "forged",
                            "x": "forged event", "s": 2}
    d.update(over)
    return json.dumps(d).encode()


def _record(seq: int, **over: Any) -> bytes:
    return encode_record(_sample(**over), seq)


# Payloads no decoder may take, with the reason each is counted under. Raw JSON text where
# json.dumps could not write it (NaN, 1e400, a 5000-digit integer).
BAD_EVENTS: list[tuple[bytes, str]] = [
    (b'{"v":1,"r":"x","n":1e400,"t":0,"w":0,"c":"a","x":"b","s":2}', "range"),
    (b'{"v":1,"r":"x","n":0,"t":NaN,"w":0,"c":"a","x":"b","s":2}', "range"),
    (b'{"v":1,"r":"x","n":0,"t":0,"w":Infinity,"c":"a","x":"b","s":2}', "range"),
    (b'{"v":1,"r":"x","n":0,"t":1e400,"w":0,"c":"a","x":"b","s":2}', "range"),
    (b'{"v":1,"r":"x","n":' + b"9" * 5000 + b',"t":0,"w":0,"c":"a","x":"b","s":2}', "json"),
    (_event(n=10 ** 30), "range"),
    (_event(n=True), "field"),
    (_event(n="0"), "field"),
    (_event(s=99), "range"),
    (_event(x=["not", "text"]), "field"),
    (_event(run=7), "field"),
    (_event(x="y" * 1_000_000), "size"),  # a 1 MB text: refused before parsing
    (b"[" * 3000 + b"]" * 3000, "json"),
    (b"\xff\xfe not utf-8", "json"),
    (b"[1, 2]", "json"),
    (json.dumps({"v": 2, "n": 0}).encode(), "version"),
]
BAD_RECORDS: list[tuple[bytes, str]] = [
    (b"", "version"),
    (_record(1)[:-1], "size"),
    (bytes([2]) + _record(1)[1:], "version"),
    (_record(1, t=math.nan), "range"),
    (_record(1, t=math.inf), "range"),
    (_record(1, thrust_n=math.inf), "range"),
    (_record(1, depth=3e38), "range"),
    (_record(1, mode=9), "range"),
]
BAD_IDENTIFICATION: list[tuple[bytes, str]] = [
    (b'{"v":1,"r":"x","n":0,"t":0,"p":[1,2,3,4],"e":[1,2,3,4],"c":1e400,"d":0,"f":false,'
     b'"k":1,"s":1}', "range"),
    (b'{"v":1,"r":"x","n":0,"t":NaN,"p":[1,2,3,4],"e":[1,2,3,4],"c":1,"d":0,"f":false,'
     b'"k":1,"s":1}', "range"),
    (b'{"v":1,"r":"x","n":0,"t":0,"p":[1e400,2,3,4],"e":[1,2,3,4],"c":1,"d":0,"f":false,'
     b'"k":1,"s":1}', "range"),
    (b'{"v":1,"r":"x","n":0,"t":0,"p":[1,2,3,4],"e":[1,2,3,4],"c":1,"d":0,"f":"yes",'
     b'"k":1,"s":1}', "field"),
]


# ------------------------------------------------------------------ decoding


@pytest.mark.parametrize(("decode", "payload", "reason"),
                         [(decode_event, p, r) for p, r in BAD_EVENTS]
                         + [(decode_record, p, r) for p, r in BAD_RECORDS]
                         + [(decode_identification, p, r) for p, r in BAD_IDENTIFICATION])
def test_decoders_refuse_hostile_payloads_with_a_reason(decode: Callable[[bytes], object],
                                                        payload: bytes, reason: str) -> None:
    """Events, records and identification messages: non-finite, unknown, wrong-typed or
    oversized values are refused with the reason the console counts them under."""
    with pytest.raises(SchemaError) as err:
        decode(payload)
    assert err.value.reason == reason


def test_event_texts_come_back_bounded_and_without_terminal_controls() -> None:
    e = decode_event(_event(x="\x1b[2J\x1b[H" + "z" * 5000, c="\u202eevil"))
    assert len(e.text) <= 200 and e.text.endswith("…") and "\x1b" not in e.text
    assert "\u202e" not in e.code


# ------------------------------------------------------------------ the loss figure


def _loss(view: FleetView, now: float) -> tuple[object, object]:
    snap = _snap(view, now)["vehicles"][REAL]
    return snap["loss_pct"], snap["loss_withheld"]


def test_forged_record_numbers_cannot_set_the_loss_figure() -> None:
    """The figure is what the console saw of the stream's numbering. Before, one forged record
    with seq 0 reset it to 0 %, one with seq 2³²−1 made it 100 %, and replayed records made it
    negative (counted as received twice). Now a record that does not continue the stream
    withholds the figure (saying why) and the figure comes back true once they stop."""
    view = FleetView()
    now = 0.0
    for k in range(100):  # every tenth record lost on the radio: 10 %
        now = k * 0.2
        if k % 10 != 5:
            view.on_telemetry(REAL, _sample(t=now, seq=k), now)
    assert _loss(view, now) == (10.0, None)
    forged: list[tuple[object, object]] = []
    for k, seq in enumerate((0, 0xFFFFFFFF, 99, 99, 99, 98, 0, 1, 2, 3, 4, 5)):
        view.on_telemetry(REAL, _sample(t=now, seq=seq, depth_est=-9.0), now + k * 0.001)
        forged.append(_loss(view, now + k * 0.001))
    assert all(loss is None and why for loss, why in forged), forged
    snap = _snap(view, now + 0.02)["vehicles"][REAL]
    assert snap["last"]["depth_est"] != -9.0  # not shown either
    for k in range(100, 180):  # the real stream goes on; 10 s later the figure is back
        now = k * 0.2
        if k % 10 != 5:
            view.on_telemetry(REAL, _sample(t=now, seq=k), now)
    loss, why = _loss(view, now)
    assert why is None and loss == pytest.approx(10.0, abs=1.0)
    assert snap["records_out_of_sequence"] + snap["records_duplicate"] >= 10


def test_a_restarted_publisher_is_followed_after_its_old_stream_went_quiet() -> None:
    view = FleetView()
    for k in range(50):
        view.on_telemetry(REAL, _sample(t=k * 0.2, seq=1000 + k), k * 0.2)
    t0 = 12.0  # the old run stopped at 9.8 s; the new one numbers from 0 on its own clock
    for k in range(10):
        view.on_telemetry(REAL, _sample(t=k * 0.2, seq=k, depth_est=3.0), t0 + k * 0.2)
    snap = _snap(view, t0 + 2.0)["vehicles"][REAL]
    assert snap["sequence_restarts"] == 1 and snap["last"]["seq"] == 9
    assert snap["last"]["depth_est"] == 3.0
    # a fresh liveliness token (the new run announcing itself) is followed at once
    view.on_alive(REAL, True, 20.0)
    view.on_telemetry(REAL, _sample(seq=0, depth_est=4.0), 20.0)
    snap = _snap(view, 20.0)["vehicles"][REAL]
    assert snap["sequence_restarts"] == 2 and snap["last"]["depth_est"] == 4.0
    for k in range(1, 80):
        view.on_telemetry(REAL, _sample(seq=k), 20.0 + k * 0.2)
    assert _loss(view, 20.0 + 79 * 0.2) == (0.0, None)


# ------------------------------------------------------------------ bounded view


def test_a_flood_of_forged_runs_cannot_push_the_real_events_out() -> None:
    view = FleetView()
    for n in range(3):
        view.on_event(REAL, EventMessage(n, n, 1.7e9, "real", f"real {n}", 6, "realrun0"), 0.0)
    for n in range(20_000):  # one forged run, in order, and another far ahead of a gap
        view.on_event(REAL, EventMessage(n, 0.0, 1.7e9, "f", "flood", 2, "flood000"), 1.0)
        view.on_event(REAL, EventMessage(n + 1, 0.0, 1.7e9, "f", "gap", 2, "flood001"), 1.0)
    for r in range(100):  # many more forged runs
        view.on_event(REAL, EventMessage(0, 0.0, 1.7e9, "f", "run", 2, f"r{r:07d}"), 1.0)
    snap = _snap(view, 1.0)
    v = snap["vehicles"][REAL]
    real = [e["text"] for e in v["events"] if e["run"] == "realrun0"]
    assert real and real == ["real 0", "real 1", "real 2"][-len(real):]
    assert v["event_runs"] <= model.RUNS_KEPT
    assert v["events_waiting"] <= model.PENDING_MAX
    refused = snap["refused"]["keys"][f"fathom/{REAL}/events"]
    assert refused["runs"] > 0 and refused["backlog"] > 0
    text = plain(snapshot_lines(snap, {}, 120, 2, 60.0))
    assert "real 2" in text and "publisher runs" in text


def test_fake_vehicle_names_are_bounded_and_counted() -> None:
    view = FleetView()
    view.on_telemetry(REAL, _sample(seq=0), 0.0)
    for i in range(500):
        view.on_telemetry(f"fake{i}", _sample(seq=0), 1.0)
        view.refuse(f"fathom/junk{i}/telemetry", "size")
    snap = _snap(view, 1.0)
    assert REAL in snap["vehicles"] and len(snap["vehicles"]) == model.VEHICLES_MAX
    keys = snap["refused"]["keys"]
    assert len(keys) <= model.REFUSED_KEYS_MAX + 1 and keys[model.OTHER_KEYS]["size"] > 0
    assert sum(n for per in keys.values() for n in per.values()) == snap["refused"]["total"]


# ------------------------------------------------------------------ the banner


def test_the_screen_says_when_the_session_is_unauthenticated(tmp_path: Path) -> None:
    t = Settings().telemetry
    assert session_warning(t, None, ["tcp/0.0.0.0:7447"], None) == UNAUTHENTICATED
    tls_only = with_overrides(Settings(), {"telemetry.tls_root_ca": "ca.pem"}).telemetry
    assert session_warning(tls_only, None, None, ["tls/10.0.0.1:7447"]) == UNAUTHENTICATED
    pw = with_overrides(Settings(), {"telemetry.tls_root_ca": "ca.pem",
                                     "telemetry.user": "fathom-shore",
                                     "telemetry.password_file": "pw"}).telemetry
    assert session_warning(pw, None, None, ["tls/10.0.0.1:7447"]) is None
    mtls = with_overrides(Settings(), {
        "telemetry.tls_root_ca": "ca.pem", "telemetry.tls_cert": "s.pem",
        "telemetry.tls_key": "s.key", "telemetry.tls_mtls": True}).telemetry
    assert session_warning(mtls, None, None, ["tls/10.0.0.1:7447"]) is None
    assert session_warning(mtls, None, None, ["tcp/10.0.0.1:7447"]) == UNAUTHENTICATED
    for warning, shown in ((UNAUTHENTICATED, True), (None, False)):
        view = FleetView(warning=warning)
        view.on_telemetry(REAL, _sample(seq=0), 0.0)
        text = plain(snapshot_lines(_snap(view, 0.0), {}, 120, 2, 60.0))
        assert (UNAUTHENTICATED in text) is shown
        assert text.count("\n") > 3


# ------------------------------------------------------------------ real sessions


def _zenoh(connect: list[str]) -> zenoh.Session:
    """A hostile peer: a plain zenoh session connecting where it is told (retrying)."""
    s = with_overrides(Settings(), {"telemetry.listen": [], "telemetry.connect": connect,
                                    "telemetry.scouting": False})
    return zenoh.open(session_config(s.telemetry))


def _vehicle(connect: list[str], stats: Path) -> list[str]:
    return [sys.executable, str(VEHICLE), "--stats", str(stats), "--event-period", "0.5",
            "--set", f"telemetry.connect={json.dumps(connect)}", "--set", "telemetry.listen=[]",
            "--set", "telemetry.scouting=false"]


def _probe_until_heard(peer: zenoh.Session, refused: Callable[[], object],
                       name: str) -> None:
    """Put malformed probes until the console counts them: the hostile link is up."""
    def heard() -> bool:
        peer.put(f"fathom/{name}/telemetry", b"probe")
        return bool(refused())
    wait_for(heard, HEARD_S, step=0.2, what="the hostile peer's link to the console")


def _barrage(peer: zenoh.Session, flood: int) -> None:
    """Everything hostile, once; then `flood` events as fast as zenoh takes them (a forged
    run, in order) and well-formed records numbered to forge the loss figure."""
    for payload, _ in BAD_EVENTS:
        peer.put(f"fathom/{REAL}/events", payload)
    for payload, _ in BAD_RECORDS:
        peer.put(f"fathom/{REAL}/telemetry", payload)
        peer.put(f"fathom/{GHOST}/telemetry", payload)
    for payload, _ in BAD_IDENTIFICATION:
        peer.put(f"fathom/{REAL}/identification", payload)
    for seq in (0, 0xFFFFFFFF, 0, 0, 0):
        peer.put(f"fathom/{REAL}/telemetry", _record(seq, depth_est=-9.0))
    for n in range(flood):
        peer.put(f"fathom/{REAL}/events",
                 encode_event(EventMessage(n, 0.0, 1.7e9, "forged", f"flood {n}", 2, "f0rged00")))


@pytest.mark.e2e
def test_a_hostile_peer_cannot_crash_flood_or_forge_the_console(
        tmp_path: Path, procs: list[subprocess.Popen[bytes]],
        capfd: pytest.CaptureFixture[str]) -> None:
    """Real vehicle, real console subscriber, a hostile session: all on one listening console."""
    view = FleetView()
    shore = with_overrides(Settings(), {"telemetry.scouting": False})
    sub = ConsoleSubscriber(view, console_config(shore.telemetry, "peer",
                                                 ["tcp/127.0.0.1:0"], None))
    sub.open()
    ep = sub.listening()[0]  # the port the OS picked
    peer = None
    status_q = None
    try:
        procs.append(subprocess.Popen(_vehicle([ep], tmp_path / "v.json"), cwd=ROOT))

        def real() -> Any:
            return _snap(view, time.monotonic())["vehicles"].get(REAL, {})

        def real_events() -> list[str]:
            return [str(e["text"]) for e in real().get("events", [])
                    if e["code"] == "test"]

        wait_for(lambda: real().get("records", 0) >= 10 and real_events(), HEARD_S,
                 what="the real vehicle's records and events")
        peer = _zenoh([ep])
        status_q = peer.declare_queryable(
            f"fathom/{REAL}/status", lambda q: q.reply(f"fathom/{REAL}/status",
                                                       b'{"health": NaN, "uptime_s": 1e400}'))
        _probe_until_heard(peer, lambda: _snap(view, 0.0)["refused"]["keys"].get(
            "fathom/probe/telemetry"), "probe")
        losses: list[object] = []
        stop = threading.Event()

        def watch() -> None:
            while not stop.is_set():
                losses.append(real().get("loss_pct"))
                stop.wait(0.05)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        t0 = time.monotonic()
        _barrage(peer, flood=20_000)
        flood_s = time.monotonic() - t0
        before = set(real_events())
        # the real vehicle's events keep coming and showing through and after the flood
        wait_for(lambda: set(real_events()) - before, HEARD_S,
                 what="a real event after the flood")
        assert sub.query_status() >= 1
        stop.set()
        watcher.join(5)

        snap = _snap(view, time.monotonic())
        v = snap["vehicles"][REAL]
        keys = snap["refused"]["keys"]
        for what, bad in (("events", BAD_EVENTS), ("telemetry", BAD_RECORDS),
                          ("identification", BAD_IDENTIFICATION)):
            want: dict[str, int] = {}
            for _, reason in bad:
                want[reason] = want.get(reason, 0) + 1
            got = keys[f"fathom/{REAL}/{what}"]
            assert all(got.get(r, 0) >= n for r, n in want.items()), (what, got, want)
        assert keys[f"fathom/{REAL}/status"]["range"] >= 1  # the forged NaN status
        assert v["status"]["health"] == "ok"  # the real one
        assert GHOST not in snap["vehicles"]  # malformed: never shown
        assert sum(keys[f"fathom/{GHOST}/telemetry"].values()) == len(BAD_RECORDS)
        # bounded: the forged run's backlog and kept events, whatever the flood
        assert v["events_waiting"] <= model.PENDING_MAX and v["event_runs"] <= 2
        assert sum(e["run"] == "f0rged00" for e in v["events"]) <= model.EVENTS_SHOWN // 2
        # the loss figure was never forged: true (0 % on loopback) or withheld
        assert {x for x in losses if x is not None} <= {0.0}, sorted(set(map(str, losses)))
        assert None in losses  # it was withheld while the forged numbers came
        assert v["last"]["depth_est"] != -9.0
        _strict_loads(dumps_strict(snap))
        print(f"flood of 20000 events took {flood_s:.2f} s to put "
              f"({20_000 / flood_s:.0f}/s); console refused {snap['refused']['total']}")
    finally:
        if status_q is not None:
            status_q.undeclare()  # type: ignore[no-untyped-call]
        if peer is not None:
            peer.close()  # type: ignore[no-untyped-call]
        sub.close()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Error" not in err, err[-3000:]


@pytest.mark.e2e
def test_fathom_console_once_stays_strict_and_warns_under_a_hostile_peer(
        tmp_path: Path, procs: list[subprocess.Popen[bytes]]) -> None:
    """`fathom console --once` (JSON and text) with the real vehicle and a hostile peer: no
    traceback, strict JSON, the refusals and the unauthenticated banner on screen."""
    outs = [tmp_path / "json.out", tmp_path / "text.out"]
    errs = [tmp_path / "json.err", tmp_path / "text.err"]
    consoles = []
    for out, err, extra in zip(outs, errs, (["--json"], []), strict=True):
        with out.open("wb") as o, err.open("wb") as e:
            consoles.append(subprocess.Popen(
                [sys.executable, "-m", "service", "console", "--listen", "tcp/127.0.0.1:0",
                 "--once", *extra, "--wait", "12"], cwd=ROOT, stdout=o, stderr=e))
    procs.extend(consoles)
    eps = [wait_for(lambda err=err: re.search(r"listening on (\S+)", err.read_text()),
                    HEARD_S, f"{err.name}: the endpoint bound").group(1) for err in errs]
    procs.append(subprocess.Popen(_vehicle(eps, tmp_path / "v.json"), cwd=ROOT))
    peer = _zenoh(eps)
    try:
        # the --once consoles listen for 12 s: the barrage goes once the hostile peer's links
        # to both are up (before, its puts would go nowhere)
        wait_for(lambda: len(list(peer.info.peers_zid())) >= 2, HEARD_S,
                 "the hostile peer's links to both consoles")
        _barrage(peer, flood=5_000)
        # events that would go straight into the snapshot, one carrying 1e400 as inf
        peer.put(f"fathom/{REAL}/events", _event(n=0, run="inf00000", t=1e300))
        peer.put(f"fathom/{REAL}/events",
                 b'{"v":1,"r":"inf00001","n":0,"t":1e400,"w":0,"c":"a","x":"b","s":2}')
        for c in consoles:
            c.wait(timeout=60)
    finally:
        peer.close()  # type: ignore[no-untyped-call]
    for c, err in zip(consoles, errs, strict=True):
        text = err.read_text()
        assert c.returncode == 0 and "Traceback" not in text, text[-3000:]
    snap = _strict_loads(outs[0].read_text())
    assert isinstance(snap, dict) and snap["warning"] == UNAUTHENTICATED
    assert snap["vehicles"][REAL]["records"] > 0 and GHOST not in snap["vehicles"]
    assert snap["refused"]["keys"][f"fathom/{REAL}/events"]["range"] >= 1
    screen = outs[1].read_text()
    assert UNAUTHENTICATED in screen and "refused" in screen and REAL in screen
