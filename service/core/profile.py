"""Timed reference profiles: a list of (frame, value, hold s) items run one after the other.

The current item's value goes to the core as an ordinary target, so it travels through the
reference generator and the speed and acceleration limits hold. An item is reached when the
core targets the value and both the reference and the estimate are within the tolerance of
it; it is then held for its hold time and the next item starts. A formation item (issue #17)
asks to follow a leader at an offset instead: it is reached once formation mode follows
(not holding for a lost leader), then held the same way. Pure: the caller passes the
time and the tick's record; the ground-station adapter (mission protocol) reads `progress()`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Literal

from mypy_extensions import mypyc_attr

from config.frozen import Frozen
from config.types import Frame, Mode, Reason, Setpoint, TelemetryRecord

ON_TARGET = 1e-6  # m: the core's target is this item's value
OFF_TARGET_TICKS = 3  # ticks with another target (or frame) in force before pausing


class RunState(Enum):
    """Where the runner is."""

    EMPTY = "empty"  # no profile loaded
    READY = "ready"  # loaded, not started
    RUNNING = "running"
    PAUSED = "paused"
    DONE = "done"


@dataclass(frozen=True)
class FormationJoin(Frozen):
    """A formation item's request: formation mode behind `leader` (its position in
    `[formation].fleet`; None keeps the one configured) at `offset_m`."""

    leader: int | None
    offset_m: float


@dataclass(frozen=True)
class ProfileItem(Frozen):
    """One step of a profile: go to `value` in `frame`, then hold it for `hold_s` (or, with
    `join`, follow the leader it names, then stay in formation for `hold_s`)."""

    frame: Frame
    value: float
    hold_s: float
    join: FormationJoin | None = None

    def request(self) -> Setpoint | FormationJoin:
        """What the core is asked for when the item starts."""
        return self.join if self.join is not None else Setpoint(self.frame, self.value)


@dataclass(frozen=True)
class Progress(Frozen):
    """What the ground station is told: current item, reached items, state."""

    state: RunState
    current: int  # index of the item being flown (len(items) when done)
    total: int
    reached: tuple[int, ...]  # indices reached since the last start, in order
    holding_s: float  # how long the current item has been held
    note: str = ""  # why the runner paused itself, until the next start or resume


RawItem = tuple[str, float, float] | tuple[str, float, float, int]


def _as_item(raw: ProfileItem | RawItem) -> ProfileItem:
    """An item from a ProfileItem, a plain (frame, value, hold_s) tuple or a
    ("formation", offset, hold_s, leader) tuple (leader 0: keep it), checked."""
    frame: str
    if isinstance(raw, ProfileItem):
        if raw.join is not None:
            return raw
        frame, value, hold = raw.frame, raw.value, raw.hold_s
    else:
        frame, value, hold = raw[0], float(raw[1]), float(raw[2])
    if frame == "formation" and not isinstance(raw, ProfileItem) and len(raw) == 4:
        if not math.isfinite(value) or not math.isfinite(hold) or hold < 0.0:
            raise ValueError(f"formation item: got offset {value!r}, hold {hold!r}")
        leader = int(raw[3])
        return ProfileItem("depth", value, hold, FormationJoin(leader or None, value))
    if frame not in ("depth", "altitude"):
        raise ValueError(f"profile item frame: got {frame!r}; expected depth or altitude")
    if not math.isfinite(value) or not math.isfinite(hold) or hold < 0.0:
        raise ValueError(f"profile item: got value {value!r}, hold {hold!r}")
    f: Literal["depth", "altitude"] = "altitude" if frame == "altitude" else "depth"
    return ProfileItem(f, value, hold)


@mypyc_attr(serializable=True)
@dataclass
class ProfileRunner:
    """Runs a loaded profile: `step()` each tick returns the setpoint to apply, if any."""

    tolerance_m: float = 0.1
    items: tuple[ProfileItem, ...] = ()
    state: RunState = RunState.EMPTY
    current: int = 0
    reached: list[int] = field(default_factory=list)
    _held_since: float | None = None  # when the current item was reached (time base of hold)
    _held_before_pause: float = 0.0
    _issued: bool = False  # the current item's setpoint went out
    _pause_hold: Setpoint | None = None
    _last_now: float = 0.0
    _off_target: int = 0
    note: str = ""

    def load(self, items: Sequence[ProfileItem | RawItem]) -> None:
        """Replace the profile (stops any run); an empty list clears it."""
        self.items = tuple(_as_item(i) for i in items)
        self.state = RunState.READY if self.items else RunState.EMPTY
        self.current = 0
        self.reached = []
        self._reset_item()

    def clear(self) -> None:
        """Forget the profile."""
        self.load(())

    def _reset_item(self) -> None:
        self._held_since, self._held_before_pause, self._issued = None, 0.0, False
        self._pause_hold, self._off_target = None, 0

    def start(self, first: int = 0) -> str | None:
        """Run from item `first`; a refusal reason or None."""
        if not self.items:
            return "no profile loaded"
        if not 0 <= first < len(self.items):
            return f"item {first} not in 0..{len(self.items) - 1}"
        self.current, self.reached, self.state = first, [], RunState.RUNNING
        self._reset_item()
        self.note = ""
        return None

    def pause(self) -> str | None:
        """Stop progressing and hold where the reference is now."""
        if self.state is not RunState.RUNNING:
            return f"profile is {self.state.value}, not running"
        self.state = RunState.PAUSED
        if self._held_since is not None:
            self._held_before_pause += max(self._last_now - self._held_since, 0.0)
            self._held_since = None
        return None

    def resume(self) -> str | None:
        """Continue the current item where it was (hold time already served is kept)."""
        if self.state is not RunState.PAUSED:
            return f"profile is {self.state.value}, not paused"
        self.state = RunState.RUNNING
        self._issued, self._off_target = False, 0
        self._pause_hold = None
        self.note = ""
        return None

    def set_current(self, index: int) -> str | None:
        """Make item `index` the current one (restarts its approach and hold)."""
        if not 0 <= index < len(self.items):
            return f"item {index} not in 0..{max(len(self.items) - 1, 0)}"
        self.current = index
        held = self.state is RunState.PAUSED
        self._reset_item()
        if self.state is RunState.DONE:
            self.state = RunState.RUNNING
        if held:
            self._issued = True  # stays paused; the new item goes out on resume
        return None

    def progress(self) -> Progress:
        """The run's state for MISSION_CURRENT and MISSION_ITEM_REACHED."""
        holding = self._held_before_pause
        if self._held_since is not None:
            holding += max(self._last_now - self._held_since, 0.0)
        return Progress(self.state, self.current, len(self.items), tuple(self.reached),
                        holding, self.note)

    def step(self, now: float,
             record: TelemetryRecord | None) -> Setpoint | FormationJoin | None:
        """Advance the run with this tick's record; the setpoint to apply now, or None."""
        self._last_now = now
        if self.state is RunState.PAUSED:
            if self._pause_hold is None and record is not None and record.reference:
                ref = record.reference  # at the surface the reference may sit a hair above
                r = max(ref.r, 0.0) if ref.frame == "depth" else ref.r  # it: hold 0, not -0.00
                self._pause_hold = Setpoint(ref.frame, r)
                return self._pause_hold
            return None
        if self.state is not RunState.RUNNING:
            return None
        item = self.items[self.current]
        if not self._issued:
            self._issued = True
            return item.request()
        if self._overridden(item, record):
            self.pause()
            self.note = "target changed"
            return None
        if self._held_since is None:
            if record is not None and self._arrived(item, record):
                self._held_since = now
            else:
                return None
        if self._held_before_pause + now - self._held_since < item.hold_s:
            return None
        self.reached.append(self.current)
        self.current += 1
        self._reset_item()
        if self.current >= len(self.items):
            self.state = RunState.DONE
            return None
        item = self.items[self.current]
        self._issued = True
        return item.request()

    def _overridden(self, item: ProfileItem, record: TelemetryRecord | None) -> bool:
        """Another command (or a refusal, a clamp, an altitude fallback) put a different
        target in force for a few ticks: the profile cannot reach its item."""
        ref = record.reference if record is not None else None
        if ref is None or record is None:
            return False
        if item.join is not None:  # a formation item: another mode put in force
            if record.mode == Mode.FORMATION:
                self._off_target = 0
                return False
            self._off_target += 1
            return self._off_target >= OFF_TARGET_TICKS
        if ref.frame == item.frame and abs(ref.target - item.value) <= ON_TARGET:
            self._off_target = 0
            return False
        self._off_target += 1
        return self._off_target >= OFF_TARGET_TICKS

    def _arrived(self, item: ProfileItem, record: TelemetryRecord) -> bool:
        """The core targets the item's value, and both the reference and the estimate are
        within the tolerance of it."""
        ref, est = record.reference, record.estimate
        if item.join is not None:  # following its leader (not holding for a lost one)
            return record.engaged and record.mode == Mode.FORMATION and not (
                record.reasons & Reason.LEADER_LOST)
        if ref is None or est is None or ref.frame != item.frame:
            return False
        if abs(ref.target - item.value) > ON_TARGET or abs(ref.r - item.value) > self.tolerance_m:
            return False
        y = est.z if item.frame == "depth" else est.altitude
        return y is not None and abs(y - item.value) <= self.tolerance_m
