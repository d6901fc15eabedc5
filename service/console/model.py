"""What the shore console knows about each vehicle: liveliness, latest record, history, events,
the online identifier's estimate, and what it refused.

Zenoh calls back on its own threads; the dashboard reads from its own. `FleetView` is the one
lock-protected place between them, and `snapshot()` is the plain-data view both the terminal
dashboard and `--once --json` draw from.

Any peer on an unauthenticated session can publish under any vehicle's keys, so nothing here
trusts one payload: every store is bounded (vehicles, events per publisher run, plot points,
refusal keys), events are kept per publisher run so a flood in one run cannot push another's
out, and the loss figure counts only records that continue the stream (`SeqTracker`).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Protocol

from config.types import Mode, Reason
from protocol.telemetry_schema import (
    EventMessage,
    FormationMessage,
    IdentificationMessage,
    TelemetrySample,
    event_dict,
    formation_dict,
    identification_dict,
    key,
    record_dict,
)

EVENTS_KEPT = 50  # delivered events kept per publisher run
EVENTS_SHOWN = 10  # events in a snapshot, shared fairly among the runs
RUNS_KEPT = 8  # publisher runs whose events a vehicle tracks at once
RUN_IDLE_S = 600.0  # a run silent this long may give its place to a new one
PENDING_MAX = 2048  # events waiting behind a gap, per run (a late joiner gets ≤ 1000)
VEHICLES_MAX = 64  # vehicle names tracked at once
VEHICLE_IDLE_S = 600.0  # a vehicle heard of nothing from this long may give its place
HISTORY_MAX = 4096  # plot points per vehicle (180 s at 5 Hz is 900)
REFUSED_KEYS_MAX = 64  # keys refusals are counted by; the rest under OTHER_KEYS
OTHER_KEYS = "(other keys)"
RATE_WINDOW_S = 5.0
LOSS_WINDOW = 200  # records over which the sequence-gap loss is computed
RESTART_RECORDS = 5  # out-of-sequence records in a row that may be a new numbering …
RESTART_S = 1.0  # … once the old stream has been silent this long (console clock)
SUSPECT_S = 10.0  # the loss figure is withheld this long after any out-of-sequence record


def mode_name(mode: int) -> str:
    """A readable Fathom mode name."""
    try:
        return Mode(mode).name.lower().replace("_", "-")
    except ValueError:
        return f"mode-{mode}"


class SeqTracker:
    """The loss figure from the record numbering as this console received it.

    Accepted are only records whose seq continues the stream upwards (at most LOSS_WINDOW
    ahead): a repeat, a step back or a leap ahead is counted as out of sequence, is not shown,
    and withholds the figure for SUSPECT_S — so no single forged or replayed record can reset
    it, push it to 100 % or below 0 %. A new numbering (the publisher restarted, or came back
    after a long cut) is adopted once RESTART_RECORDS of its records came in a row over
    RESTART_S with no record of the old stream between them, or at once after the vehicle's
    liveliness token reappeared (`arm_restart`).
    """

    def __init__(self) -> None:
        self.window: deque[int] = deque(maxlen=LOSS_WINDOW)
        self.candidate: deque[tuple[int, float]] = deque(maxlen=LOSS_WINDOW)
        self.suspect_until = -math.inf
        self.duplicates = 0
        self.out_of_sequence = 0
        self.restarts = 0
        self.armed = False

    def arm_restart(self) -> None:
        """The liveliness token (re)appeared: the next step back may start a new numbering."""
        self.armed = True

    def offer(self, seq: int, now: float) -> str:
        """Classify one record: "accept", "restart" (it and the candidate's are the stream
        now), "duplicate" or "outside" (held as a possible new numbering)."""
        if not self.window:
            self.window.append(seq)
            return "accept"
        high = self.window[-1]
        if high < seq <= high + LOSS_WINDOW:
            self.window.append(seq)
            self.armed = False
            self._abandon(now)
            return "accept"
        if seq in self.window and not self.armed:
            self.duplicates += 1
            self.suspect_until = now + SUSPECT_S
            return "duplicate"
        if self.candidate and not 0 < seq - self.candidate[-1][0] <= LOSS_WINDOW:
            self._abandon(now)
        self.candidate.append((seq, now))
        if self.armed or (len(self.candidate) >= RESTART_RECORDS
                          and now - self.candidate[0][1] >= RESTART_S):
            self.window.clear()
            self.window.extend(s for s, _ in self.candidate)
            self.candidate.clear()
            self.restarts += 1
            self.armed = False
            self.suspect_until = now + SUSPECT_S
            return "restart"
        return "outside"

    def _abandon(self, now: float) -> None:
        """The candidate was not a new numbering: its records were out of sequence."""
        if self.candidate:
            self.out_of_sequence += len(self.candidate)
            self.suspect_until = now + SUSPECT_S
            self.candidate.clear()

    def loss(self, now: float) -> tuple[float | None, str | None]:
        """(loss %, None) over the window, or (None, why it is withheld)."""
        if self.candidate:
            return None, f"{len(self.candidate)} record(s) out of sequence, waiting"
        if now < self.suspect_until:
            return None, (f"records out of sequence in the last {SUSPECT_S:g} s "
                          f"({self.out_of_sequence + self.duplicates} so far, "
                          f"{self.restarts} renumbering(s))")
        if not self.window:
            return None, None
        span = self.window[-1] - self.window[0] + 1
        return 100.0 * (1.0 - len(self.window) / span), None


@dataclass
class RunEvents:
    """The events of one publisher run (its seq numbers start at 0), delivered in order."""

    run: str
    next_seq: int | None = None
    pending: dict[int, EventMessage] = field(default_factory=dict)
    events: deque[tuple[int, EventMessage]] = field(
        default_factory=lambda: deque(maxlen=EVENTS_KEPT))  # (arrival order, event)
    total: int = 0
    duplicate: int = 0
    skipped: int = 0  # lost for good: no longer in the publisher's history
    last_rx: float = 0.0


@dataclass
class VehicleState:
    """One vehicle as the console has seen it (times are the console's monotonic clock)."""

    name: str
    alive: bool = False
    seen_alive: bool = False  # has ever had a liveliness token (lost ≠ never seen)
    alive_changed: float = 0.0
    active: float = 0.0  # when anything of it was last heard
    last: TelemetrySample | None = None
    last_rx: float | None = None
    records: int = 0  # records shown (in sequence)
    history: deque[tuple[float, float | None, float | None]] = field(
        default_factory=lambda: deque(maxlen=HISTORY_MAX))
    rx_times: deque[float] = field(default_factory=lambda: deque(maxlen=1024))
    seq: SeqTracker = field(default_factory=SeqTracker)
    held: deque[TelemetrySample] = field(default_factory=lambda: deque(maxlen=LOSS_WINDOW))
    runs: dict[str, RunEvents] = field(default_factory=dict)
    status: dict[str, object] | None = None
    identification: IdentificationMessage | None = None
    identification_rx: float | None = None
    identification_count: int = 0
    formation: FormationMessage | None = None  # its newest formation state
    formation_rx: float | None = None


class FleetView:
    """Thread-safe, bounded store of every vehicle the console has heard of."""

    def __init__(self, window_s: float = 180.0, stale_s: float = 2.0,
                 warning: str | None = None) -> None:
        self.window_s = window_s
        self.stale_s = stale_s
        self.warning = warning  # shown above everything (e.g. an unauthenticated session)
        self._lock = threading.Lock()
        self._vehicles: dict[str, VehicleState] = {}
        self._refused: dict[str, dict[str, int]] = {}
        self._refused_total = 0
        self._arrivals = 0

    # -- refusals --------------------------------------------------------------------------
    def refuse(self, key_expr: str, reason: str) -> None:
        """Count one payload the console would not take, by key and reason."""
        with self._lock:
            self._refuse(key_expr, reason)

    def _refuse(self, key_expr: str, reason: str) -> None:
        k = key_expr[:120]
        if k not in self._refused and len(self._refused) >= REFUSED_KEYS_MAX:
            k = OTHER_KEYS
        per = self._refused.setdefault(k, {})
        per[reason] = per.get(reason, 0) + 1
        self._refused_total += 1

    def _get(self, name: str, what: str, now: float) -> VehicleState | None:
        """The vehicle's state, made on first hearing; None (refused, counted) when
        VEHICLES_MAX others are tracked and none has been idle VEHICLE_IDLE_S."""
        v = self._vehicles.get(name)
        if v is None:
            if len(self._vehicles) >= VEHICLES_MAX:
                idle = min(self._vehicles.values(), key=lambda x: x.active)
                if now - idle.active < VEHICLE_IDLE_S:
                    self._refuse(key(name, what), "vehicles")
                    return None
                del self._vehicles[idle.name]
            v = self._vehicles[name] = VehicleState(name)
        v.active = now
        return v

    # -- inputs ----------------------------------------------------------------------------
    def on_alive(self, name: str, alive: bool, now: float) -> None:
        """A liveliness token appeared (True) or went away (False)."""
        with self._lock:
            v = self._get(name, "alive", now)
            if v is None:
                return
            if alive:
                v.seq.arm_restart()
            v.alive = alive
            v.seen_alive = v.seen_alive or alive
            v.alive_changed = now

    def on_telemetry(self, name: str, s: TelemetrySample, now: float) -> None:
        """A well-formed state record arrived; shown only if it continues the stream."""
        with self._lock:
            v = self._get(name, "telemetry", now)
            if v is None:
                return
            verdict = v.seq.offer(s.seq, now)
            if verdict == "accept":
                self._show(v, s, now)
            elif verdict == "restart":
                v.history.clear()
                for held in [h for h in v.held if h.seq in v.seq.window]:
                    self._show(v, held, now)
                self._show(v, s, now)
                v.held.clear()
            elif verdict == "outside":
                v.held.append(s)
                self._refuse(key(name, "telemetry"), "sequence")
            else:
                self._refuse(key(name, "telemetry"), "duplicate")

    def _show(self, v: VehicleState, s: TelemetrySample, now: float) -> None:
        v.last, v.last_rx = s, now
        v.records += 1
        value = s.altitude_est if s.frame_altitude else s.depth_est
        if value is None:
            value = s.altitude if s.frame_altitude else s.depth
        v.history.append((s.t, value, s.r))
        while v.history and v.history[0][0] < s.t - self.window_s:
            v.history.popleft()
        v.rx_times.append(now)
        while v.rx_times and v.rx_times[0] < now - RATE_WINDOW_S:
            v.rx_times.popleft()

    def on_event(self, name: str, e: EventMessage,
                 now: float | None = None) -> list[EventMessage]:
        """An event arrived (live, recovered or replayed); the events now due, in order.

        Events are delivered strictly in their run's sequence: one that arrives ahead of a gap
        waits in its run's `pending` until the gap is filled (by zenoh's recovery or the
        history replay, see `gaps`) or known to be lost for good (`history_answered`). Each
        publisher run is kept apart, so events of one run never reset or crowd out another's.
        """
        now = time.monotonic() if now is None else now
        with self._lock:
            v = self._get(name, "events", now)
            if v is None:
                return []
            r = v.runs.get(e.run)
            if r is None:
                r = self._new_run(v, e.run, now)
                if r is None:
                    return []
            r.last_rx = now
            if (r.next_seq is not None and e.seq < r.next_seq) or e.seq in r.pending:
                r.duplicate += 1
                return []
            if len(r.pending) >= PENDING_MAX:
                self._refuse(key(name, "events"), "backlog")
                return []
            r.pending[e.seq] = e
            if r.next_seq is None and e.seq == 0:
                r.next_seq = 0
            return self._flush(r)

    def _new_run(self, v: VehicleState, run: str, now: float) -> RunEvents | None:
        if len(v.runs) >= RUNS_KEPT:
            idle = min(v.runs.values(), key=lambda r: r.last_rx)
            if now - idle.last_rx < RUN_IDLE_S:
                self._refuse(key(v.name, "events"), "runs")
                return None
            del v.runs[idle.run]
        r = v.runs[run] = RunEvents(run, last_rx=now)
        return r

    def _flush(self, r: RunEvents) -> list[EventMessage]:
        out: list[EventMessage] = []
        while r.next_seq is not None and r.next_seq in r.pending:
            e = r.pending.pop(r.next_seq)
            r.next_seq += 1
            self._arrivals += 1
            r.events.append((self._arrivals, e))
            r.total += 1
            out.append(e)
        return out

    def gaps(self) -> list[tuple[str, str, int]]:
        """(vehicle, run, first missing seq) of every run waiting on missing events."""
        with self._lock:
            return [(n, r.run, r.next_seq or 0) for n, v in self._vehicles.items()
                    for r in v.runs.values() if r.pending]

    def history_answered(self, name: str, run: str) -> list[EventMessage]:
        """The vehicle's history has nothing more of `run` (it replayed the run whole, or it
        is on another run now): what is still missing is lost for good, so deliver what
        waits, skipping (and counting) the gaps."""
        with self._lock:
            v = self._vehicles.get(name)
            r = v.runs.get(run) if v else None
            if r is None or not r.pending:
                return []
            out: list[EventMessage] = []
            while r.pending:
                if r.next_seq is None or r.next_seq not in r.pending:
                    nxt = min(r.pending)
                    r.skipped += nxt - (r.next_seq or 0)
                    r.next_seq = nxt
                out += self._flush(r)
            return out

    def on_identification(self, name: str, m: IdentificationMessage, now: float) -> None:
        """The online identifier's estimate arrived (latest value: an older one is ignored)."""
        with self._lock:
            v = self._get(name, "identification", now)
            if v is None:
                return
            if not _newer(m, v.identification):
                return  # best effort may reorder; keep the newest of this run
            v.identification, v.identification_rx = m, now
            v.identification_count += 1

    def on_formation(self, name: str, m: FormationMessage, now: float) -> None:
        """Its formation state arrived (latest value: an older one of the run is ignored)."""
        with self._lock:
            v = self._get(name, "formation", now)
            if v is None:
                return
            if not _newer(m, v.formation):
                return
            v.formation, v.formation_rx = m, now

    def on_status(self, name: str, status: dict[str, object],
                  now: float | None = None) -> None:
        """A reply of the vehicle's status queryable."""
        with self._lock:
            v = self._get(name, "status", time.monotonic() if now is None else now)
            if v is not None:
                v.status = status

    # -- outputs ---------------------------------------------------------------------------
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
            return {"warning": self.warning,
                    "refused": {"total": self._refused_total,
                                "keys": {k: dict(r) for k, r in self._refused.items()}},
                    "vehicles": {n: self._vehicle_snapshot(v, now)
                                 for n, v in sorted(self._vehicles.items())}}

    def _vehicle_snapshot(self, v: VehicleState, now: float) -> dict[str, object]:
        age = None if v.last_rx is None else now - v.last_rx
        loss, loss_note = v.seq.loss(now)
        recent = [t for t in v.rx_times if t >= now - RATE_WINDOW_S]
        rate = (len(recent) - 1) / (recent[-1] - recent[0]) \
            if len(recent) > 1 and recent[-1] > recent[0] else (0.0 if v.records else None)
        last = v.last
        state = "lost" if v.seen_alive and not v.alive else (
            "stale" if age is None or age > self.stale_s else "live")
        runs = list(v.runs.values())
        prefix = key(v.name, "")
        refused: dict[str, int] = {}
        for k, per in self._refused.items():
            if k.startswith(prefix):
                for reason, n in per.items():
                    refused[reason] = refused.get(reason, 0) + n
        out: dict[str, object] = {
            "state": state, "alive": v.alive, "age_s": None if age is None else round(age, 3),
            "stale": age is None or age > self.stale_s, "records": v.records,
            "rx_rate_hz": None if rate is None else round(rate if state == "live" else 0.0, 2),
            "loss_pct": None if loss is None else round(loss, 1), "loss_withheld": loss_note,
            "records_duplicate": v.seq.duplicates,
            "records_out_of_sequence": v.seq.out_of_sequence + len(v.seq.candidate),
            "sequence_restarts": v.seq.restarts,
            "events_total": sum(r.total for r in runs),
            "events_duplicate": sum(r.duplicate for r in runs),
            "events_skipped": sum(r.skipped for r in runs),
            "events_waiting": sum(len(r.pending) for r in runs),
            "event_runs": len(runs),
            "events": [event_dict(e) for e in fair_tail((r.events for r in runs),
                                                        EVENTS_SHOWN)],
            "refused": refused,
            "status": v.status,
            "identification": self._identification_snapshot(v, now),
            "formation": None if v.formation is None or v.formation_rx is None else (
                formation_dict(v.formation) | {"age_s": round(now - v.formation_rx, 3)}),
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


def fair_tail(runs: Iterable[Iterable[tuple[int, EventMessage]]],
              n: int) -> list[EventMessage]:
    """The last `n` events of several runs in arrival order, each run given an equal share
    (a run with fewer leaves its share to the others): one run flooding events cannot push
    another's out of view."""
    tails = [list(r) for r in runs]
    chosen: list[tuple[int, EventMessage]] = []
    depth = 0
    while len(chosen) < n and any(depth < len(t) for t in tails):
        for t in tails:
            if depth < len(t) and len(chosen) < n:
                chosen.append(t[-1 - depth])
        depth += 1
    return [e for _, e in sorted(chosen, key=lambda x: x[0])]


class _Sequenced(Protocol):
    @property
    def run(self) -> str: ...
    @property
    def seq(self) -> int: ...


def _newer(m: _Sequenced, old: _Sequenced | None) -> bool:
    """Whether a latest-value message is newer than the one kept: another run (a restarted
    vehicle) or a later seq of the same run (best effort may reorder)."""
    return old is None or old.run != m.run or m.seq > old.seq
