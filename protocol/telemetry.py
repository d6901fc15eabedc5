"""The vehicle's Zenoh telemetry publisher: state records, events, status queryable, liveliness.

The control tick only ever calls `offer()` and `event()`, which append to bounded in-memory
queues in microseconds; zenoh's synchronous `put()` (tens of µs, up to 1 ms when its queue is
full, seconds for a BLOCK put on a stuck link) runs on two worker threads of its own:
- telemetry: latest-value, best effort, congestion DROP, priority DATA, decimated to
  `[telemetry].rate_hz`; when the radio is slower than the records the oldest drop (counted).
- events: reliable, congestion BLOCK on the higher priority DATA_HIGH (so a blocked event never
  stalls the DROP telemetry queue), through zenoh's advanced publisher with a history cache and
  heartbeat miss detection: a console that joins late or was cut off recovers what it missed.
- identification (only with `[identification].enabled`): the online identifier's estimates,
  latest-value like the records (best effort, DROP), decimated to
  `[telemetry].identification_hz`, drained by the telemetry worker.
Opening the session never raises into the caller: failures are logged and retried.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any

import zenoh
from zenoh import ext as zext

import config
from config.load import digest
from config.settings import Settings
from protocol.telemetry_schema import (
    SCHEMA_VERSION,
    EventMessage,
    IdentificationMessage,
    TelemetrySample,
    encode_event,
    encode_identification,
    encode_record,
    key,
)
from protocol.zenoh_session import (
    binds_port_zero,
    latest_value_publisher,
    listening,
    put_counted,
    release,
    session_config,
)

log = logging.getLogger("fathom.telemetry")

EVENT_QUEUE_MAX = 100_000  # events are rare; this only bounds memory if zenoh never opens
IDENTIFICATION_QUEUE = 8  # estimates waiting for the worker: each supersedes the one before
DECIMATION_SLACK = 0.1  # a record up to 10 % of a period early still counts as due
OPEN_RETRY_S = (0.5, 5.0)  # first and longest wait between failed session opens
# The workers poll their queues: waking a thread from the tick (a futex syscall, ~25 µs in
# this VM) would cost more than the whole offer(); 10 ms adds at most that much latency.
POLL_S = 0.01


def next_due(t: float, due: float, period: float) -> float | None:
    """The next due time when a sample at `t` is due (10 % early slack), else None (skip).

    The same rule `offer()` inlines (a call there costs ~50 ns of its ~0.3 µs, every tick).
    """
    if t < due - DECIMATION_SLACK * period:
        return None
    return due + period if t - due < period else t + period


def software_version() -> str:
    """The installed Fathom version (status queryable)."""
    return config.__version__


@dataclass
class TelemetryStats:
    """Publisher counters (status queryable, logs, tests)."""

    offered: int = 0  # samples handed to offer()
    decimated: int = 0  # skipped to keep rate_hz
    queued: int = 0  # accepted into the record queue
    published: int = 0  # records put on the wire
    dropped: int = 0  # records dropped oldest-first because the queue was full
    put_errors: int = 0  # records or events zenoh refused
    events: int = 0  # events handed to event()
    events_published: int = 0  # events put on the wire
    events_dropped: int = 0  # only if zenoh never took any for EVENT_QUEUE_MAX events
    sessions: int = 0  # sessions opened (more than one: reopened after a failure)
    open_failures: int = 0
    identification_queued: int = 0  # estimates accepted into their queue (after decimation)
    identification_published: int = 0  # estimates put on the wire
    identification_dropped: int = 0  # estimates dropped oldest-first (queue full)


class TelemetryPublisher:
    """Mirrors the service's state to shore over Zenoh without ever blocking the tick."""

    def __init__(self, settings: Settings, status: Callable[[], dict[str, object]]) -> None:
        """Prepare queues and counters; raises ConfigError for an unusable [telemetry]."""
        self._settings = settings
        self._cfg = settings.telemetry
        self._vehicle = settings.vehicle.name
        self._status = status
        self._digest = digest(settings)
        self._version = software_version()
        self._period = 1.0 / self._cfg.rate_hz
        self._due = -math.inf
        self._seq = itertools.count()
        self._event_seq = itertools.count()
        self._records: deque[tuple[int, TelemetrySample]] = deque(maxlen=self._cfg.queue)
        self._ident_on = settings.identification.enabled
        self._ident_period = 1.0 / self._cfg.identification_hz
        self._ident_due = -math.inf
        self._ident_seq = itertools.count()
        self._ident: deque[IdentificationMessage] = deque(maxlen=IDENTIFICATION_QUEUE)
        self._events: deque[EventMessage] = deque()
        self._run = uuid.uuid4().hex[:8]
        self._sent: deque[tuple[int, bytes]] = deque(maxlen=self._cfg.history)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self._token: zenoh.LivelinessToken | None = None
        self._telemetry_pub: zenoh.Publisher | None = None
        self._ident_pub: zenoh.Publisher | None = None
        self._event_pub: zext.AdvancedPublisher | None = None
        self._started_mono = time.monotonic()
        self._last_event_put = -math.inf
        self._lock = threading.Lock()  # guards the session objects between threads
        self.stats = TelemetryStats()
        self.listening: list[str] = []  # once open: the endpoints bound (port 0 resolved)
        if self._cfg.enabled:
            session_config(self._cfg)  # a bad TLS/auth setting is a ConfigError now, not later

    @property
    def vehicle(self) -> str:
        """The vehicle name in this publisher's keys."""
        return self._vehicle

    @property
    def connected(self) -> bool:
        """A session is open and its publishers declared."""
        return self._event_pub is not None

    def start(self) -> None:
        """Open the session in the background; never raises (failures are logged, retried)."""
        if not self._cfg.enabled or self._threads:
            return
        t = threading.Thread(target=self._run_telemetry, name="fathom-telemetry", daemon=True)
        self._threads.append(t)
        t.start()

    def offer(self, sample: TelemetrySample) -> None:
        """Queue a record if one is due at `rate_hz`; O(µs), never blocks, drops oldest."""
        st = self.stats
        st.offered += 1
        t = sample.t
        if t < self._due - DECIMATION_SLACK * self._period:
            st.decimated += 1
            return
        self._due = self._due + self._period if t - self._due < self._period else t + self._period
        if len(self._records) == self._records.maxlen:
            st.dropped += 1
        self._records.append((next(self._seq), sample))
        st.queued += 1

    def identification_due(self, t: float) -> bool:
        """An estimate at `t` would be queued: lets the tick skip building one that is not."""
        return self._ident_on and t >= self._ident_due - DECIMATION_SLACK * self._ident_period

    def offer_identification(self, m: IdentificationMessage) -> None:
        """Queue an estimate if one is due at `identification_hz` (numbered, run-stamped);
        O(µs), never blocks, drops oldest; ignored unless identification is enabled."""
        if not self._ident_on:
            return
        due = next_due(m.t, self._ident_due, self._ident_period)
        if due is None:
            return
        self._ident_due = due
        if len(self._ident) == self._ident.maxlen:
            self.stats.identification_dropped += 1
        self._ident.append(replace(m, seq=next(self._ident_seq), run=self._run))
        self.stats.identification_queued += 1

    def event(self, t: float, code: str, text: str, severity: int) -> None:
        """Queue an event for reliable, ordered delivery with history; O(µs), never blocks."""
        self.stats.events += 1
        if len(self._events) >= EVENT_QUEUE_MAX:
            self._events.popleft()
            self.stats.events_dropped += 1
        self._events.append(EventMessage(next(self._event_seq), t, time.time(), code, text,
                                         int(severity), self._run))

    def close(self, linger_s: float | None = None) -> None:
        """Hand the last events to the link, undeclare the token, close the session.

        Lingers up to `linger_s` (default: two event heartbeats, at most 3 s) while events
        are queued or were just sent, so a console that missed the last ones over a lossy
        link still hears the heartbeat that tells it to recover them from the cache.
        """
        if not self._threads:
            return
        linger = min(2.0 * self._cfg.heartbeat_s, 3.0) if linger_s is None else linger_s
        deadline = time.monotonic() + linger
        while self._events and self.connected and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.connected and time.monotonic() - self._last_event_put < linger:
            self._stop.wait(max(0.0, deadline - time.monotonic()))
        self._stop.set()
        for t in self._threads:
            t.join(timeout=3.0)
        self._threads.clear()
        self._teardown()

    # ---------------------------------------------------------------- worker side

    def _run_telemetry(self) -> None:
        """Open the session (retrying), start the event worker, then drain records."""
        wait = OPEN_RETRY_S[0]
        while not self._stop.is_set() and not self._open():
            self._stop.wait(wait)
            wait = min(wait * 2.0, OPEN_RETRY_S[1])
        if self._stop.is_set():  # closed while the session was opening
            self._teardown()
            return
        ev = threading.Thread(target=self._run_events, name="fathom-events", daemon=True)
        self._threads.append(ev)
        ev.start()
        pub = self._telemetry_pub
        assert pub is not None
        while not self._stop.wait(POLL_S):
            while self._records and not self._stop.is_set():
                seq, sample = self._records.popleft()
                if put_counted(pub, encode_record(sample, seq), "telemetry", log):
                    self.stats.published += 1
                else:
                    self.stats.put_errors += 1
            self._drain_identification()

    def _drain_identification(self) -> None:
        """Put the queued estimates (latest-value, DROP); on the telemetry worker's thread."""
        pub = self._ident_pub
        while pub is not None and self._ident and not self._stop.is_set():
            m = self._ident.popleft()
            if put_counted(pub, encode_identification(m), "identification", log):
                self.stats.identification_published += 1
            else:
                self.stats.put_errors += 1

    def _run_events(self) -> None:
        """Drain events in order; an event leaves the queue only once zenoh took it."""
        pub = self._event_pub
        assert pub is not None
        while not self._stop.wait(POLL_S):
            while self._events and not self._stop.is_set():
                e = self._events[0]
                payload = encode_event(e)
                try:
                    pub.put(payload)
                except Exception as exc:
                    self.stats.put_errors += 1
                    log.warning("event put failed (will retry): %s", exc)
                    self._stop.wait(0.5)
                    continue
                self._events.popleft()
                self._sent.append((e.seq, payload))
                self.stats.events_published += 1
                self._last_event_put = time.monotonic()

    def _open(self) -> bool:
        """Open the session and declare everything; False (logged) when zenoh refuses."""
        c = self._cfg
        try:
            session = zenoh.open(session_config(c))
        except Exception as exc:
            self.stats.open_failures += 1
            log.warning("zenoh session did not open (retrying): %s", exc)
            return False
        try:
            telemetry_pub = latest_value_publisher(
                session, key(self._vehicle, "telemetry"),
                zenoh.Encoding.APPLICATION_OCTET_STREAM)
            ident_pub = self._declare_identification(session)
            event_pub = zext.declare_advanced_publisher(
                session, key(self._vehicle, "events"), encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA_HIGH, reliability=zenoh.Reliability.RELIABLE,
                cache=zext.CacheConfig(c.history, replies_config=zext.RepliesConfig(
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=zenoh.Priority.DATA_HIGH)),
                sample_miss_detection=zext.MissDetectionConfig(heartbeat=c.heartbeat_s,
                                                               sporadic_heartbeat=None),
                publisher_detection=True)
            queryable = session.declare_queryable(key(self._vehicle, "status"), self._on_query)
            history = session.declare_queryable(key(self._vehicle, "events/history"),
                                                self._on_history)
            token = session.liveliness().declare_token(key(self._vehicle, "alive"))
        except Exception as exc:
            self.stats.open_failures += 1
            log.warning("zenoh declarations failed (retrying): %s", exc)
            with contextlib.suppress(Exception):
                session.close()  # type: ignore[no-untyped-call]
            return False
        with self._lock:
            self._session = session
            self._telemetry_pub = telemetry_pub
            self._ident_pub = ident_pub
            self._event_pub = event_pub
            self._token = token
            self._entities = [queryable, history]
        self.stats.sessions += 1
        if any(binds_port_zero(ep) for ep in c.listen):  # the ports the OS picked
            self.listening = listening(session)
        else:
            self.listening = list(c.listen)
        log.info("zenoh telemetry up: fathom/%s (mode %s, listen %s, connect %s)",
                 self._vehicle, c.mode, self.listening, list(c.connect))
        return True

    def _declare_identification(self, session: zenoh.Session) -> zenoh.Publisher | None:
        """The estimates' publisher (latest value, like the records), or None when the
        online identifier is off: then nothing is ever declared or sent on that key."""
        if not self._ident_on:
            return None
        return latest_value_publisher(session, key(self._vehicle, "identification"),
                                      zenoh.Encoding.APPLICATION_JSON)

    def _teardown(self) -> None:
        """Undeclare the liveliness token first (the console sees the vehicle leave), then all."""
        with self._lock:
            token, self._token = self._token, None
            entities = [self._telemetry_pub, self._ident_pub, self._event_pub, *self._entities]
            self._telemetry_pub = self._ident_pub = self._event_pub = None
            self._entities = []
            session, self._session = self._session, None
        release(session, (token, *entities))

    def status_payload(self) -> dict[str, object]:
        """What the status queryable answers: identity, config digest, uptime, health, counts."""
        try:
            extra = dict(self._status())
        except Exception as exc:  # the runtime's callback must never break the queryable
            extra = {"health": "unknown", "status_error": str(exc)}
        out: dict[str, object] = {
            "v": SCHEMA_VERSION, "vehicle": self._vehicle, "version": self._version,
            "config_digest": self._digest, "uptime_s": round(time.monotonic()
                                                             - self._started_mono, 3),
            "health": extra.pop("health", None) or ("fault" if extra.get("faults") else "ok"),
            "counters": asdict(self.stats) | {"queue": len(self._records),
                                             "events_queued": len(self._events),
                                             "identification_queue": len(self._ident)},
        }
        out.update(extra)
        return out

    def _on_history(self, query: zenoh.Query) -> None:
        """Replay the sent events with seq ≥ `since` (one reply each, oldest first, then an
        end marker).

        The advanced subscriber recovers what a console missed once it knows the publisher,
        but the very first events can lose the race against its late-joiner query on a slow
        link; the console asks here for whatever precedes the first event it saw.
        """
        try:
            since = int(query.parameters.get("since") or 0)
        except (ValueError, TypeError):
            since = 0
        sent = list(self._sent)
        end = {"v": SCHEMA_VERSION, "end": True, "r": self._run,
               "first": sent[0][0] if sent else None}  # the last reply: "that was all"
        try:
            for seq, payload in sent:
                if seq >= since:
                    query.reply(key(self._vehicle, "events/history"), payload,
                                encoding=zenoh.Encoding.APPLICATION_JSON)
            query.reply(key(self._vehicle, "events/history"), json.dumps(end).encode(),
                        encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as exc:
            log.warning("history reply failed: %s", exc)

    def _on_query(self, query: zenoh.Query) -> None:
        """Answer `fathom/<vehicle>/status` (on a zenoh thread)."""
        try:
            query.reply(key(self._vehicle, "status"),
                        json.dumps(self.status_payload(), default=str).encode(),
                        encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as exc:
            log.warning("status reply failed: %s", exc)
