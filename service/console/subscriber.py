"""The console's Zenoh side: discovers vehicles by liveliness, receives telemetry, events and
the online identifier's estimates.

Telemetry and identification are plain subscribers (latest value); events use zenoh's
advanced subscriber with history (late joiner) and heartbeat recovery, so a console that starts
late or was cut off gets every event it missed from the vehicle's cache. Everything received
can be appended to a JSON-lines recording.

Every payload is decoded strictly (`protocol/telemetry_schema.py`): one that fails — or makes
any callback raise — is counted in the view by key and reason, never raised into zenoh's
thread (where it would print a traceback and lose the sample's neighbours' handling).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any, TypeVar

import zenoh
from zenoh import ext as zext

from config.settings import TelemetrySettings
from protocol.telemetry_schema import (
    STATUS_PAYLOAD_MAX,
    EventMessage,
    SchemaError,
    decode_event,
    decode_formation,
    decode_identification,
    decode_record,
    event_dict,
    formation_dict,
    identification_dict,
    key,
    loads_strict,
    record_dict,
    vehicle_of,
)
from protocol.zenoh_session import listening, release, session_config
from service.console.model import FleetView

log = logging.getLogger("fathom.console")
GAP_RETRY_S = 2.0  # how often a gap that zenoh's recovery did not fill is asked for again
GAP_SETTLE_S = 0.5
GAP_QUERY_TIMEOUT_S = 10.0
T = TypeVar("T")
UNAUTHENTICATED = "unauthenticated session: any peer can publish as a vehicle"


def strict_json(obj: object) -> object:
    """`obj` with every non-finite float replaced by None (strict JSON has no NaN/Infinity)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict_json(v) for v in obj]
    return obj


def dumps_strict(obj: object, **kw: Any) -> str:
    """JSON text that any strict parser reads: NaN/Infinity become null."""
    return json.dumps(strict_json(obj), allow_nan=False, **kw)


class Recording:
    """Appends what the console received as JSON lines (one object per sample, flushed)."""

    def __init__(self, path: str) -> None:
        self._lock = threading.Lock()
        self._file: IO[str] = Path(path).open(  # noqa: SIM115 (lives as long as the console)
            "a", encoding="utf-8", buffering=1)

    def write(self, kind: str, vehicle: str, data: object) -> None:
        """One line: receive time (UNIX and monotonic), kind, vehicle, payload."""
        line = dumps_strict({"rx": round(time.time(), 6), "mono": round(time.monotonic(), 6),
                             "kind": kind, "vehicle": vehicle, "data": data},
                            separators=(",", ":"))
        with self._lock:
            if not self._file.closed:  # a late callback after close writes nothing
                self._file.write(line + "\n")

    def close(self) -> None:
        """Flush and close the file."""
        with self._lock:
            self._file.close()


class ConsoleSubscriber:
    """One zenoh session feeding a `FleetView` (and optionally a recording)."""

    def __init__(self, view: FleetView, conf: zenoh.Config, vehicle: str = "*",
                 recording: Recording | None = None) -> None:
        self.view = view
        self._conf = conf
        self._vehicle = vehicle
        self._rec = recording
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self.decode_errors = 0
        self._deliver_lock = threading.Lock()
        self._gap = threading.Event()
        self._closing = threading.Event()
        self._filler = threading.Thread(target=self._fill_gaps, name="console-gaps",
                                        daemon=True)

    def open(self) -> None:
        """Open the session and declare the subscribers (raises zenoh errors to the CLI)."""
        s = zenoh.open(self._conf)
        self._session = s
        self._entities = [
            s.liveliness().declare_subscriber(key(self._vehicle, "alive"), self._on_alive,
                                              history=True),
            s.declare_subscriber(key(self._vehicle, "telemetry"), self._on_telemetry),
            s.declare_subscriber(key(self._vehicle, "identification"),
                                 self._on_identification),
            s.declare_subscriber(key(self._vehicle, "formation"), self._on_formation),
            zext.declare_advanced_subscriber(
                s, key(self._vehicle, "events"), self._on_event,
                history=zext.HistoryConfig(detect_late_publishers=True),
                recovery=zext.RecoveryConfig(heartbeat=True, periodic_queries=None),
                subscriber_detection=True),
        ]
        self._filler.start()

    def listening(self) -> list[str]:
        """The endpoints the open session listens on, ports as bound (a `--listen` port 0
        is the OS's pick); [] when closed or when no listen endpoint asked for port 0."""
        if self._session is None:
            return []
        return listening(self._session)

    def close(self) -> None:
        """Undeclare everything and close the session."""
        self._closing.set()
        self._gap.set()
        session, entities = self._session, self._entities
        self._session, self._entities = None, []
        release(session, entities)

    def query_status(self, timeout_s: float = 2.0) -> int:
        """Ask every vehicle's status queryable; the number of replies."""
        if self._session is None:
            return 0
        n = 0
        try:
            # every vehicle's reply, and a forger's, carry the same key: zenoh's default
            # (LATEST) consolidation would keep one of them, perhaps the forged one
            replies = self._session.get(key(self._vehicle, "status"), timeout=timeout_s,
                                        consolidation=zenoh.ConsolidationMode.NONE)
            for reply in replies:
                if reply.ok is None:
                    continue
                got = self._decoded(reply.ok, _decode_status)
                if got is None:
                    continue
                name, status = got
                self.view.on_status(name, status)
                if self._rec:
                    self._rec.write("status", name, status)
                n += 1
        except Exception as exc:  # a query that fails must not end the console
            log.warning("status query failed: %s", exc)
        return n

    def _on_alive(self, sample: zenoh.Sample) -> None:
        got = self._decoded(sample, lambda _: sample.kind == zenoh.SampleKind.PUT)
        if got is None:
            return
        name, alive = got
        self.view.on_alive(name, alive, time.monotonic())
        if self._rec:
            self._rec.write("alive", name, alive)

    def _decoded(self, sample: zenoh.Sample, decode: Callable[[bytes], T]) -> tuple[str, T] | None:
        """(vehicle, payload) of a sample, or None (counted by key and reason) when it is not
        one we can read."""
        key_expr = str(sample.key_expr)
        try:
            return vehicle_of(key_expr), decode(sample.payload.to_bytes())
        except SchemaError as exc:
            self._refused(key_expr, exc.reason)
        except Exception as exc:  # a decoder bug must not print tracebacks on zenoh's thread
            log.debug("payload on %s: %r", key_expr[:120], exc)
            self._refused(key_expr, "error")
        return None

    def _refused(self, key_expr: str, reason: str) -> None:
        self.decode_errors += 1
        self.view.refuse(key_expr, reason)

    def _guarded(self, sample: zenoh.Sample, handle: Callable[[zenoh.Sample], None]) -> None:
        """Run one callback; anything it raises is counted, not thrown at zenoh."""
        try:
            handle(sample)
        except Exception as exc:
            log.debug("callback on %s: %r", str(sample.key_expr)[:120], exc)
            self._refused(str(sample.key_expr), "error")

    def _on_telemetry(self, sample: zenoh.Sample) -> None:
        self._guarded(sample, self._telemetry)

    def _telemetry(self, sample: zenoh.Sample) -> None:
        self._take(sample, decode_record, self.view.on_telemetry, "telemetry", record_dict)

    def _on_identification(self, sample: zenoh.Sample) -> None:
        """An estimate of the online identifier: into the view and the recording."""
        self._guarded(sample, self._identification)

    def _identification(self, sample: zenoh.Sample) -> None:
        self._take(sample, decode_identification, self.view.on_identification,
                   "identification", identification_dict)

    def _on_formation(self, sample: zenoh.Sample) -> None:
        """A formation state (its leader, its offset error): into the view and the recording."""
        self._guarded(sample, self._formation)

    def _formation(self, sample: zenoh.Sample) -> None:
        self._take(sample, decode_formation, self.view.on_formation, "formation",
                   formation_dict)

    def _take(self, sample: zenoh.Sample, decode: Callable[[bytes], T],
              show: Callable[[str, T, float], object], kind: str,
              as_dict: Callable[[T], dict[str, Any]]) -> None:
        """Decode one sample strictly, hand it to the view, and record it."""
        got = self._decoded(sample, decode)
        if got is None:
            return
        name, value = got
        show(name, value, time.monotonic())
        if self._rec:
            self._rec.write(kind, name, as_dict(value))

    def _on_event(self, sample: zenoh.Sample) -> None:
        self._guarded(sample, self._event)

    def _event(self, sample: zenoh.Sample) -> None:
        got = self._decoded(sample, decode_event)
        if got is None:
            return
        name, event = got
        self._deliver(name, self.view.on_event(name, event))
        if self.view.gaps():
            self._gap.set()

    def _deliver(self, name: str, events: list[EventMessage]) -> None:
        """Record events the view released (in order) — under a lock, so the live callback
        and the history replay never interleave their lines."""
        if self._rec and events:
            with self._deliver_lock:
                for e in events:
                    self._rec.write("event", name, event_dict(e))

    def _fill_gaps(self) -> None:
        """While events wait behind a gap, replay the publisher's history to fill it."""
        while not self._closing.is_set():
            self._gap.wait(GAP_RETRY_S)
            self._gap.clear()
            self._closing.wait(GAP_SETTLE_S)  # let zenoh's own recovery go first
            for name, run, since in self.view.gaps():
                self._replay(name, run, since)

    def _replay(self, name: str, run: str, since: int) -> None:
        """Ask `fathom/<name>/events/history?since=N`; feed what comes back, in order."""
        if self._session is None:
            return
        events: list[EventMessage] = []
        complete = other_run = False
        history_key = key(name, "events/history")
        try:
            # Every reply carries the same key: zenoh's default (AUTO → LATEST) consolidation
            # would keep only the last one, the end marker, and the gap would be "lost".
            for reply in self._session.get(f"{key(name, 'events/history')}?since={since}",
                                           timeout=GAP_QUERY_TIMEOUT_S,
                                           consolidation=zenoh.ConsolidationMode.NONE):
                if reply.ok is None:
                    continue
                payload = reply.ok.payload.to_bytes()
                try:
                    d = loads_strict(payload)
                    if isinstance(d, dict) and d.get("end") is True:
                        complete = complete or d.get("r") == run
                        other_run = other_run or d.get("r") != run
                        continue
                    events.append(decode_event(payload))
                except SchemaError as exc:
                    self._refused(history_key, exc.reason)
        except Exception as exc:  # link down: the next round retries
            log.info("event history replay from %s failed: %s", name, exc)
            return
        for e in sorted(events, key=lambda e: e.seq):
            self._deliver(name, self.view.on_event(name, e))
        if complete or other_run:  # the vehicle holds nothing more of this run
            self._deliver(name, self.view.history_answered(name, run))


def _decode_status(payload: bytes) -> dict[str, object]:
    """A status reply: a strict JSON object of at most STATUS_PAYLOAD_MAX bytes."""
    d = loads_strict(payload, STATUS_PAYLOAD_MAX)
    if not isinstance(d, dict):
        raise SchemaError("status reply is not a JSON object", "json")
    return d


def session_warning(t: TelemetrySettings, mode: str | None, listen: Sequence[str] | None,
                    connect: Sequence[str] | None) -> str | None:
    """UNAUTHENTICATED when nothing proves who the other ends of this console's session are,
    else None. They are proven by user/password (`user` + `password_file` or an
    `auth_dictionary_file`: zenoh refuses a link whose other end lacks them) or by mutual TLS
    when every endpoint is `tls/` and scouting cannot bring in peers by other links. Plain TLS
    (only `tls_root_ca`) encrypts but lets any peer that can reach a listener in."""
    if (t.user and t.password_file) or t.auth_dictionary_file:
        return None
    endpoints = list(listen or []) + list(connect if connect else t.connect)
    if t.tls_mtls and endpoints and not t.scouting \
            and all(ep.startswith("tls/") for ep in endpoints):
        return None
    return UNAUTHENTICATED


def console_config(t: TelemetrySettings, mode: str | None, listen: list[str] | None,
                   connect: list[str] | None) -> zenoh.Config:
    """The console's session config: the file's security and lease, shore-side endpoints.

    A vehicle's own listen endpoints make no sense on shore, so the console listens only
    where `--listen` says; it connects where `--connect` says, else where the file does.
    """
    return session_config(t, mode=mode, listen=listen or [],
                          connect=connect if connect else list(t.connect))
