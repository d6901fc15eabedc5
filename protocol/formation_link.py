"""The fleet's formation states over Zenoh: this vehicle's on `fathom/<vehicle>/formation`, the
others' from `fathom/*/formation`, each with the wall and monotonic times it arrived.

The tick only calls `offer()` (a latest-value slot, microseconds) and `latest()` (a dict
read under a lock); zenoh's put runs on a worker thread of its own, and its subscriber
callback decodes strictly, so a malformed peer costs only a counted refusal. The session
connects where `[telemetry].connect` says (the fleet's router) and listens nowhere: the
telemetry publisher's session holds the vehicle's listening endpoints.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from config.settings import Settings
from protocol.telemetry_schema import (
    KEY_PREFIX,
    FormationMessage,
    SchemaError,
    decode_formation,
    encode_formation,
    key,
    vehicle_of,
)
from protocol.zenoh_session import (
    latest_value_publisher,
    put_counted,
    release,
    session_config,
)

log = logging.getLogger("fathom.formation")

POLL_S = 0.01  # the worker polls its slot (waking it from the tick would cost more)
OPEN_RETRY_S = (0.5, 5.0)


@dataclass(frozen=True)
class Heard:
    """A vehicle's newest formation message and when it came (our clocks)."""

    message: FormationMessage
    wall: float  # time.time() at arrival
    mono: float  # time.monotonic() at arrival (the runtime's tick clock)


@dataclass
class FormationLinkStats:
    """Counters for the status document and the tests."""

    published: int = 0
    heard: int = 0
    refused: dict[str, int] = field(default_factory=dict)  # by SchemaError reason
    put_errors: int = 0


class FormationLink:
    """Publishes this vehicle's formation state and keeps the fleet's newest ones."""

    def __init__(self, settings: Settings) -> None:
        self._cfg = settings.telemetry
        self._vehicle = settings.vehicle.name
        self._slot: FormationMessage | None = None
        self._heard: dict[str, Heard] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self.stats = FormationLinkStats()
        session_config(self._cfg, listen=())  # a bad TLS/auth setting fails now, not later

    def start(self) -> None:
        """Open the session in the background; never raises (failures logged, retried)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="fathom-formation",
                                            daemon=True)
            self._thread.start()

    def offer(self, message: FormationMessage) -> None:
        """The newest own state for the worker to put (the one before it is superseded)."""
        self._slot = message

    def latest(self, vehicle: str) -> Heard | None:
        """`vehicle`'s newest formation message, None when none came."""
        with self._lock:
            return self._heard.get(vehicle)

    def fleet(self) -> dict[str, Heard]:
        """Every vehicle heard, with its newest message."""
        with self._lock:
            return dict(self._heard)

    def close(self) -> None:
        """Stop the worker and close the session (blocking: call off the loop)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._teardown()

    # -- the worker ------------------------------------------------------------------------
    def _run(self) -> None:
        wait = OPEN_RETRY_S[0]
        while not self._stop.is_set():
            pub = self._open()
            if pub is not None:
                break
            self._stop.wait(wait)
            wait = min(wait * 2.0, OPEN_RETRY_S[1])
        else:
            return
        while not self._stop.wait(POLL_S):
            m, self._slot = self._slot, None
            if m is None:
                continue
            if put_counted(pub, encode_formation(m), "formation", log):
                self.stats.published += 1
            else:
                self.stats.put_errors += 1

    def _open(self) -> zenoh.Publisher | None:
        try:
            session = zenoh.open(session_config(self._cfg, listen=()))
        except Exception as exc:
            log.warning("formation session did not open (retrying): %s", exc)
            return None
        try:
            pub = latest_value_publisher(session, key(self._vehicle, "formation"),
                                         zenoh.Encoding.APPLICATION_JSON)
            sub = session.declare_subscriber(f"{KEY_PREFIX}/*/formation", self._on_sample)
        except Exception as exc:
            log.warning("formation declarations failed (retrying): %s", exc)
            release(session, ())
            return None
        self._session, self._entities = session, [pub, sub]
        log.info("formation link up: fathom/%s/formation (connect %s)", self._vehicle,
                 list(self._cfg.connect))
        return pub

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """A fleet member's state (zenoh's thread): decoded strictly, kept if newest."""
        wall, mono = time.time(), time.monotonic()
        try:
            name = vehicle_of(str(sample.key_expr))
            m = decode_formation(sample.payload.to_bytes())
        except SchemaError as exc:
            self.stats.refused[exc.reason] = self.stats.refused.get(exc.reason, 0) + 1
            return
        if name == self._vehicle:
            return
        with self._lock:
            self._heard[name] = Heard(m, wall, mono)
        self.stats.heard += 1

    def _teardown(self) -> None:
        session, entities = self._session, self._entities
        self._session, self._entities = None, []
        release(session, entities)
