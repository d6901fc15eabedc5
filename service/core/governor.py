"""The safety governor: failsafe, envelope and saturation — one stage, the last say on thrust.

Once per tick `decide` trips the failsafe (a FAILSAFE reason while engaged disengages and
latches it) and steps the envelope's latches (service/core/envelope.py: max depth, bottom
clearance, vertical speed, surface guard, ground station lost), giving one `Directive`: the
target the reference must track instead of the operator's, a thrust that replaces the
controller's, and the thrust band the controller's demand is braked into. `govern` then turns
the controller's demand into the thrust the thrusters get. The target checks (`target_allowed`
for refusals, `clamp_target` for the envelope's range) live here too. Every change carries a
`Reason` bit. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math

from config.settings import SafetySettings, Settings
from config.types import MAX_ALTITUDE_M, Estimate, Event, Frame, Reason
from config.vehicle import ThrusterCurve
from service.core.envelope import Directive, View
from service.core.state import CoreState

# Reasons that, while engaged, take the thrusters to the safe state and disengage (latched).
FAILSAFE = (Reason.DEPTH_STALE | Reason.OBSERVER_UNHEALTHY | Reason.AUTOPILOT_LOST
            | Reason.AUTOPILOT_DISARMED | Reason.TASK_FAILED | Reason.TICK_OVERRUN
            | Reason.DEPTH_FROZEN | Reason.AUTOPILOT_MODE)


def clamp_target(settings: SafetySettings, frame: Frame, value: float) -> tuple[float, int]:
    """A setpoint inside the envelope: depth in [0, max depth], altitude ≥ min altitude."""
    if frame == "depth":
        if value < 0.0:
            return 0.0, Reason.REF_CLAMPED_SURFACE
        if value > settings.max_depth_m:
            return settings.max_depth_m, Reason.REF_CLAMPED_MAX_DEPTH
        return value, Reason.NONE
    if value < settings.min_altitude_m:
        return settings.min_altitude_m, Reason.REF_CLAMPED_MIN_ALTITUDE
    return value, Reason.NONE


def target_allowed(settings: SafetySettings, frame: Frame, value: float) -> str | None:
    """Why a commanded target is refused outright (None: allowed). Used for DENIED ACKs."""
    if not math.isfinite(value):
        return f"{frame} target {value!r} is not a number"
    if frame == "depth" and not 0.0 <= value <= settings.max_depth_m:
        return f"depth {value:.2f} m outside [0, {settings.max_depth_m:g}] m"
    if frame == "altitude" and value < settings.min_altitude_m:
        return f"altitude {value:.2f} m below the minimum {settings.min_altitude_m:g} m"
    if frame == "altitude" and value > MAX_ALTITUDE_M:
        return f"altitude {value:.3g} m beyond any altimeter ({MAX_ALTITUDE_M:g} m)"
    return None


def saturate_thrust(curve: ThrusterCurve, thrust: float) -> tuple[float, int]:
    """Thrust inside what the thrusters can give; a NaN demand becomes no thrust."""
    t = curve.saturate(thrust)
    return t, (Reason.THRUST_SATURATED if t != thrust else Reason.NONE)


def decide(settings: Settings, state: CoreState, now: float, est: Estimate | None,
           health: int, faults: int) -> Directive:
    """The failsafe and the envelope for this tick (once): a FAILSAFE reason while engaged
    disengages and latches; then the envelope's latches step on the core's view."""
    if state.engaged and health & FAILSAFE:
        state.latched = health & FAILSAFE
        state.engaged = False
        state.drop_manoeuvre(now, "aborted: failsafe", 4)
        state.emit(now, "failsafe", "failsafe: " + ", ".join(Reason.names(state.latched)), 2)
    env = state.envelope.step(View(state.engaged, state.frame, state.target(), est, faults))
    if env.notices:  # most ticks have none: no generator built for them
        state.pending.extend(Event(now, n.code, n.text, n.severity) for n in env.notices)
    return env


def govern(settings: Settings, env: Directive, wanted: float) -> tuple[float, int]:
    """The thrust the thrusters get for the controller's `wanted` (with its Reason bits):
    the envelope's own thrust when it has one, else `wanted` saturated to the thrusters and
    braked into the envelope's speed-limit band [thrust_lo, thrust_hi]."""
    thr = settings.vehicle.thrusters
    if env.thrust is not None:
        return saturate_thrust(thr, env.thrust)
    applied, sat_bits = saturate_thrust(thr, wanted)
    if not env.thrust_lo <= applied <= env.thrust_hi:  # overspeed: brake to the limit
        applied = thr.saturate(min(max(applied, env.thrust_lo), env.thrust_hi))
    return applied, sat_bits
