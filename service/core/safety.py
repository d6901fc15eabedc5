"""Safety governor: clamps references into the envelope, saturates thrust, and decides when the
service is too unsure to command thrust. Every change it makes carries a `Reason` bit.

Pure functions of (settings, the core's view, now); the tick applies what they return.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from config.settings import SafetySettings
from config.types import Estimate, Frame, Reason
from config.vehicle import ThrusterCurve

# Reasons that, while engaged, take the thrusters to the safe state and disengage (latched).
FAILSAFE = (Reason.DEPTH_STALE | Reason.OBSERVER_UNHEALTHY | Reason.AUTOPILOT_LOST
            | Reason.AUTOPILOT_DISARMED | Reason.TASK_FAILED | Reason.TICK_OVERRUN
            | Reason.DEPTH_FROZEN | Reason.AUTOPILOT_MODE)
MAX_ALTITUDE_M = 1000.0  # no echo sounder ranges further: a larger altitude target is garbage


@dataclass(frozen=True)
class AutopilotView:
    """What the runtime knows of the autopilot, with times on the caller's monotonic clock."""

    last_heartbeat_t: float | None
    armed: bool
    mode: int | None = None  # HEARTBEAT.custom_mode; a change while engaged fails safe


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


def health_reasons(settings: SafetySettings, now: float, estimate: Estimate | None,
                   last_depth_t: float | None, autopilot: AutopilotView | None) -> int:
    """Reasons the core must not command thrust right now (0: all is well)."""
    bits = 0
    if last_depth_t is None or now - last_depth_t > settings.depth_timeout_s:
        bits |= Reason.DEPTH_STALE
    if estimate is None or not estimate.healthy:
        bits |= Reason.OBSERVER_UNHEALTHY
    if autopilot is not None:
        if autopilot.last_heartbeat_t is None or \
                now - autopilot.last_heartbeat_t > settings.autopilot_timeout_s:
            bits |= Reason.AUTOPILOT_LOST
        elif not autopilot.armed:
            bits |= Reason.AUTOPILOT_DISARMED
    return bits
