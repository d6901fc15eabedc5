"""What the shore console knows about each vehicle: liveliness, latest record, history, events,
and the online identifier's latest estimate.

Zenoh calls back on its own threads; the dashboard reads from its own. `FleetView` is the one
lock-protected place between them, and `snapshot()` is the plain-data view both the terminal
dashboard and `--once --json` draw from.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

from protocol.telemetry_schema import (
    EventMessage,
    IdentificationMessage,
    TelemetrySample,
    event_dict,
    identification_dict,
    record_dict,
)
from service.core.types import Mode, Reason

EVENTS_KEPT = 50
RATE_WINDOW_S = 5.0
LOSS_WINDOW = 200  # records over which the sequence-gap loss is computed


def mode_name(mode: int) -> str:
    """A readable Fathom mode name."""
    try:
        return Mode(mode).name.lower().replace("_", "-")
    except ValueError:
        return f"mode-{mode}"


@dataclass
class VehicleState:
    """One vehicle as the console has seen it (times are the console's monotonic clock)."""

    name: str
    alive: bool = False
    seen_alive: bool = False  # has ever had a liveliness token (lost ≠ never seen)
    alive_changed: float = 0.0
    last: TelemetrySample | None = None
    last_rx: float | None = None
    records: int = 0
    history: deque[tuple[float, float | None, float | None]] = field(default_factory=deque)
    rx_times: deque[float] = field(default_factory=deque)
    seqs: deque[int] = field(default_factory=lambda: deque(maxlen=LOSS_WINDOW))
    events: deque[EventMessage] = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))
    events_total: int = 0
    events_duplicate: int = 0
    events_skipped: int = 0  # lost for good: no longer in the publisher's history
    run: str | None = None
    next_event_seq: int | None = None
    pending: dict[int, EventMessage] = field(default_factory=dict)
    status: dict[str, object] | None = None
    identification: IdentificationMessage | None = None
    identification_rx: float | None = None
    identification_count: int = 0


class FleetView:
    """Thread-safe store of every vehicle the console has heard of."""

    def __init__(self, window_s: float = 180.0, stale_s: float = 2.0) -> None:
        self.window_s = window_s
        self.stale_s = stale_s
        self._lock = threading.Lock()
        self._vehicles: dict[str, VehicleState] = {}

    def _get(self, name: str) -> VehicleState:
        v = self._vehicles.get(name)
        if v is None:
            v = self._vehicles[name] = VehicleState(name)
        return v

    def on_alive(self, name: str, alive: bool, now: float) -> None:
        """A liveliness token appeared (True) or went away (False)."""
        with self._lock:
            v = self._get(name)
            v.alive = alive
            v.seen_alive = v.seen_alive or alive
            v.alive_changed = now

    def on_telemetry(self, name: str, s: TelemetrySample, now: float) -> None:
        """A state record arrived."""
        with self._lock:
            v = self._get(name)
            if v.seqs and s.seq < v.seqs[-1]:
                v.seqs.clear()  # the publisher restarted
            v.last, v.last_rx = s, now
            v.records += 1
            v.seqs.append(s.seq)
            value = s.altitude_est if s.frame_altitude else s.depth_est
            if value is None:
                value = s.altitude if s.frame_altitude else s.depth
            v.history.append((s.t, value, s.r))
            while v.history and v.history[0][0] < s.t - self.window_s:
                v.history.popleft()
            v.rx_times.append(now)
            while v.rx_times and v.rx_times[0] < now - RATE_WINDOW_S:
                v.rx_times.popleft()

    def on_event(self, name: str, e: EventMessage) -> list[EventMessage]:
        """An event arrived (live, recovered or replayed); the events now due, in order.

        Events are delivered strictly in the publisher's sequence: one that arrives ahead
        of a gap waits in `pending` until the gap is filled (by zenoh's recovery or the
        history replay, see `gaps`) or known to be lost for good (`history_answered`).
        """
        with self._lock:
            v = self._get(name)
            if e.run != v.run:  # a new publisher run numbers from 0 again
                v.run, v.next_event_seq = e.run, None
                v.pending.clear()
            if (v.next_event_seq is not None and e.seq < v.next_event_seq) \
                    or e.seq in v.pending:
                v.events_duplicate += 1
                return []
            v.pending[e.seq] = e
            if v.next_event_seq is None and e.seq == 0:
                v.next_event_seq = 0
            return self._flush(v)

    def _flush(self, v: VehicleState) -> list[EventMessage]:
        out: list[EventMessage] = []
        while v.next_event_seq is not None and v.next_event_seq in v.pending:
            e = v.pending.pop(v.next_event_seq)
            v.next_event_seq += 1
            v.events.append(e)
            v.events_total += 1
            out.append(e)
        return out

    def gaps(self) -> list[tuple[str, str, int]]:
        """(vehicle, run, first missing seq) of every vehicle waiting on missing events."""
        with self._lock:
            return [(n, v.run or "", v.next_event_seq or 0)
                    for n, v in self._vehicles.items() if v.pending]

    def history_answered(self, name: str, run: str) -> list[EventMessage]:
        """The publisher replayed its whole history: what is still missing is lost for good,
        so deliver what waits, skipping (and counting) the gaps."""
        with self._lock:
            v = self._get(name)
            if run != v.run or not v.pending:
                return []
            out: list[EventMessage] = []
            while v.pending:
                if v.next_event_seq is None or v.next_event_seq not in v.pending:
                    nxt = min(v.pending)
                    v.events_skipped += nxt - (v.next_event_seq or 0)
                    v.next_event_seq = nxt
                out += self._flush(v)
            return out

    def on_identification(self, name: str, m: IdentificationMessage, now: float) -> None:
        """The online identifier's estimate arrived (latest value: an older one is ignored)."""
        with self._lock:
            v = self._get(name)
            old = v.identification
            if old is not None and old.run == m.run and m.seq <= old.seq:
                return  # best effort may reorder; keep the newest of this run
            v.identification, v.identification_rx = m, now
            v.identification_count += 1

    def on_status(self, name: str, status: dict[str, object]) -> None:
        """A reply of the vehicle's status queryable."""
        with self._lock:
            self._get(name).status = status

    def names(self) -> list[str]:
        """Vehicles heard of, sorted."""
        with self._lock:
            return sorted(self._vehicles)

    def history(self, name: str) -> list[tuple[float, float | None, float | None]]:
        """(vehicle time, value, reference) of the plot window."""
        with self._lock:
            v = self._vehicles.get(name)
            return list(v.history) if v else []

    def snapshot(self, now: float) -> dict[str, object]:
        """A plain-data view of every vehicle (for the dashboard and `--once --json`)."""
        with self._lock:
            return {"vehicles": {n: self._vehicle_snapshot(v, now)
                                 for n, v in sorted(self._vehicles.items())}}

    def _vehicle_snapshot(self, v: VehicleState, now: float) -> dict[str, object]:
        age = None if v.last_rx is None else now - v.last_rx
        span = (v.seqs[-1] - v.seqs[0] + 1) if v.seqs else 0
        loss = 100.0 * (1.0 - len(v.seqs) / span) if span else None
        recent = [t for t in v.rx_times if t >= now - RATE_WINDOW_S]
        rate = (len(recent) - 1) / (recent[-1] - recent[0]) \
            if len(recent) > 1 and recent[-1] > recent[0] else (0.0 if v.records else None)
        last = v.last
        state = "lost" if v.seen_alive and not v.alive else (
            "stale" if age is None or age > self.stale_s else "live")
        out: dict[str, object] = {
            "state": state, "alive": v.alive, "age_s": None if age is None else round(age, 3),
            "stale": age is None or age > self.stale_s, "records": v.records,
            "rx_rate_hz": None if rate is None else round(rate if state == "live" else 0.0, 2),
            "loss_pct": None if loss is None else round(loss, 1),
            "events_total": v.events_total, "events_duplicate": v.events_duplicate,
            "events_skipped": v.events_skipped, "events_waiting": len(v.pending),
            "events": [event_dict(e) for e in list(v.events)[-10:]],
            "status": v.status,
            "identification": self._identification_snapshot(v, now),
        }
        if last is not None:
            out["mode"] = mode_name(last.mode)
            out["engaged"] = last.engaged
            out["reasons"] = Reason.names(last.reasons)
            out["last"] = record_dict(last)
        return out

    @staticmethod
    def _identification_snapshot(v: VehicleState, now: float) -> dict[str, object] | None:
        """The latest estimate with its age and how many arrived; None before the first."""
        m = v.identification
        if m is None or v.identification_rx is None:
            return None
        return identification_dict(m) | {"age_s": round(now - v.identification_rx, 3),
                                         "received": v.identification_count}
