"""The values that cross the control core's boundary: measurements in, commands and records out.

SI units and SPEC §1 signs only: depth z positive down, altitude h positive up, thrust T
positive pushes down, command u in rpm % positive down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Literal

from config.frozen import Frozen

MeasurementKind = Literal["depth", "altitude"]
Frame = Literal["depth", "altitude"]

# What a sensor can physically report: a reading outside is garbage, whoever looks at it (the
# runtime's buffer sorts on it, the core's monitors reject on it, the governor refuses targets).
MAX_ALTITUDE_M = 1000.0  # no echo sounder ranges further: a larger altitude is garbage
DEPTH_PLAUSIBLE = (-2.0, 11000.0)  # m: a depth cell's readings outside are sensor garbage
ALTITUDE_PLAUSIBLE = (0.0, MAX_ALTITUDE_M)  # m


class Severity(IntEnum):
    """MAV_SEVERITY, the syslog levels every operator text carries (STATUSTEXT, journal, Zenoh)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True)
class Event(Frozen):
    """Something the operator must be told (STATUSTEXT, Zenoh event, journal)."""

    t: float
    code: str  # engaged, disengaged, failsafe, mode, setpoint, fallback, observer_reset, …
    text: str  # ≤ 50 characters fit one STATUSTEXT
    severity: int = Severity.INFO  # 2 critical … 4 warning, 5 notice, 6 info


class Mode(IntEnum):
    """The Fathom mode; also HEARTBEAT.custom_mode and FTH_MODE (INTERFACES §2)."""

    OFF = 0
    DEPTH_SIMPLE = 1
    DEPTH_PRECISE = 2
    ALTITUDE = 3
    FORMATION = 4  # follow a leader's predicted state plus an offset (docs/formation.md)

    @property
    def controller(self) -> str:
        """Name of the controller that runs in this mode (settings key; formation runs the
        law of its frame: see `formation_controller`)."""
        return _CONTROLLER_OF[self]

    @property
    def frame(self) -> Frame:
        """Which quantity this mode regulates (formation: its configured frame, which the
        core's state knows; depth here)."""
        return "altitude" if self == 3 else "depth"

    @classmethod
    def for_controller(cls, name: str) -> Mode:
        """The mode that runs controller `name` (simple, precise, altitude)."""
        return {"simple": cls.DEPTH_SIMPLE, "precise": cls.DEPTH_PRECISE,
                "altitude": cls.ALTITUDE}[name]


_CONTROLLER_OF = ("off", "simple", "precise", "altitude", "formation")


def formation_controller(frame: Frame) -> str:
    """The law formation mode runs in `frame`: precise depth, or altitude."""
    return "altitude" if frame == "altitude" else "precise"


@dataclass(frozen=True)
class Measurement(Frozen):
    """One sensor sample at time t (s, the caller's monotonic clock)."""

    t: float
    kind: MeasurementKind
    value: float  # depth m (down) or altitude m (up, tilt-compensated)
    valid: bool = True  # the adapter's own validity (range, signal quality)


def plausible(kind: MeasurementKind, value: float) -> bool:
    """A finite reading inside what the sensor of `kind` can report."""
    lo, hi = DEPTH_PLAUSIBLE if kind == "depth" else ALTITUDE_PLAUSIBLE
    return math.isfinite(value) and lo <= value <= hi


@dataclass(frozen=True)
class AutopilotView(Frozen):
    """What is known of the autopilot (decoded from its heartbeat), with times on the caller's
    monotonic clock."""

    last_heartbeat_t: float | None
    armed: bool
    mode: int | None = None  # HEARTBEAT.custom_mode; a change while engaged fails safe


@dataclass(frozen=True)
class Setpoint(Frozen):
    """What the operator asked for: a target value in a frame, optional speed feed-forward (no
    acceleration: the reference generator shapes r̈ itself; a stream's afz is refused at decode,
    protocol/mavlink/setpoints.py)."""

    frame: Frame
    value: float
    velocity: float | None = None  # the target's claimed speed (m/s), if any: not planned on


class Reason(IntEnum):
    """Why the safety governor changed or refused what the controllers wanted (bit flags)."""

    NONE = 0
    REF_CLAMPED_SURFACE = 1 << 0  # depth reference < 0
    REF_CLAMPED_MAX_DEPTH = 1 << 1  # depth reference > max depth
    REF_CLAMPED_MIN_ALTITUDE = 1 << 2  # altitude reference < min altitude
    THRUST_SATURATED = 1 << 3  # controller asked for more than the thrusters give
    NOT_ENGAGED = 1 << 4  # operator has not engaged
    DEPTH_STALE = 1 << 5  # no fresh depth sample
    DEPTH_INVALID = 1 << 6  # NaN / out of range / rejected
    OBSERVER_UNHEALTHY = 1 << 7  # the filter lost confidence
    ALTITUDE_LOST = 1 << 8  # altimeter invalid or lost (altitude mode falls back to depth)
    AUTOPILOT_LOST = 1 << 9  # autopilot heartbeat lost
    AUTOPILOT_DISARMED = 1 << 10  # autopilot not armed
    MAX_DEPTH_BREACH = 1 << 11  # deeper than max depth: surfacing
    MIN_ALTITUDE_BREACH = 1 << 12  # closer to the floor than min altitude: climbing
    BOTTOM_CLEARANCE = 1 << 13  # depth mode near the floor: holding clearance
    OVERSPEED = 1 << 14  # vertical speed above the limit
    TASK_FAILED = 1 << 15  # an internal task raised
    TICK_OVERRUN = 1 << 16  # ticks overran their period
    GCS_LOST = 1 << 17  # ground-station link lost
    DEPTH_FROZEN = 1 << 18  # depth unchanged for too long while thrust acts
    AUTOPILOT_MODE = 1 << 19  # autopilot changed mode under us
    MANOEUVRE = 1 << 20  # the identification manoeuvre drives the thrusters (open loop)
    FLOOR_SUSPECT = 1 << 21  # the altimeter disagrees with the believed floor: held
    LEADER_LOST = 1 << 22  # formation: the leader is unknown, stale, skewed or unfit: held

    @staticmethod
    def names(bits: int) -> list[str]:
        """The flag names set in `bits`, lowest first (for telemetry and text)."""
        return [r.name.lower() for r in Reason if r.value and bits & r.value]


@dataclass(frozen=True)
class Command(Frozen):
    """What leaves the core for the thruster sink: rpm % or a release of the channel."""

    rpm_pct: float  # [-100, 100], positive down
    thrust_n: float  # the thrust that command should give (N)
    active: bool  # False: release the channel (neutral, let the pilot have it)
    reasons: int = 0  # Reason bits that shaped this command


@dataclass(frozen=True)
class Estimate(Frozen):
    """The observer's view: depth frame always, altitude when the floor is known."""

    z: float  # depth (m)
    w: float  # heave velocity ż (m/s, positive down)
    delta: float  # buoyancy bias estimate δ̂ (m/s²)
    z_std: float  # 1σ of z (m)
    healthy: bool
    altitude: float | None = None  # h = f − z (m), None while unknown
    altitude_std: float | None = None
    altitude_healthy: bool = False
    floor: float | None = None  # sea-floor depth f (m)


@dataclass(frozen=True)
class ReferenceState(Frozen):
    """Reference generator output in the controlled frame."""

    frame: Frame
    target: float  # raw (clamped) setpoint
    r: float
    r_dot: float
    r_ddot: float


@dataclass(frozen=True)
class TelemetryRecord(Frozen):
    """Everything one tick knows, for telemetry, the recorder and tests."""

    t: float
    mode: int
    engaged: bool
    depth: float | None  # last accepted depth measurement (m)
    altitude: float | None  # last accepted altitude measurement (m)
    estimate: Estimate | None
    reference: ReferenceState | None
    thrust_n: float
    rpm_pct: float
    reasons: int
    events: tuple[str, ...] = field(default_factory=tuple)
    depth_rejected: int = 0
    altitude_rejected: int = 0
