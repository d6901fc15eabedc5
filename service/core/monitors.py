"""Monitors: the first stage of the tick — what the inputs are worth before anything acts on them.

Plausibility (readings outside what a depth cell or an echo sounder can report are garbage),
staleness (no depth for `depth_timeout_s`), a frozen depth cell (identical readings while thrust
acted, or while the heave model moved the vehicle), a stuck echo sounder, the autopilot's link
and arming, late ticks, and the autopilot changing mode under us. Each answer is a `Reason` bit;
the memory they need lives in `CoreState.monitors`. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from operator import attrgetter

from config.settings import SafetySettings, Settings
from config.types import (
    ALTITUDE_PLAUSIBLE,
    DEPTH_PLAUSIBLE,
    AutopilotView,
    Estimate,
    Measurement,
    Reason,
)
from service.core.state import CoreState

NO_RETURN_FRACTION = 0.98  # altimeter readings this close to its range are no echo
FROZEN_THRUST_FRACTION = 0.1  # thrust above this share of full scale "acts" on the depth
AT_SURFACE_M = 0.05  # readings this shallow: a vehicle floating at the surface cannot rise
_SAMPLE_TIME = attrgetter("t")  # the order samples are fed to the observer in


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


def ingest(settings: Settings, state: CoreState, now: float,
           measurements: tuple[Measurement, ...]) -> int:
    """Check each sample and feed the usable ones to the observer in time order; returns
    the Reason bits seen (invalid depth, a suspect floor)."""
    bits = 0
    obs = state.observer
    floor = obs.floor_channel
    suspect = floor.floor_suspect
    no_return = NO_RETURN_FRACTION * settings.observer.altimeter_max_m
    for m in sorted(measurements, key=_SAMPLE_TIME):
        lo, hi = DEPTH_PLAUSIBLE if m.kind == "depth" else (ALTITUDE_PLAUSIBLE[0], no_return)
        ok = m.valid and math.isfinite(m.value) and lo <= m.value <= hi
        if m.kind == "depth":
            if not ok:
                bits |= Reason.DEPTH_INVALID
                obs.depth.primary.rejected += 1
                continue
            _watch_depth(settings, state, m.t, m.value)
            before = obs.depth.resets
            if not obs.add_depth(m.t, m.value, state.applied_thrust):
                bits |= Reason.DEPTH_INVALID
            if obs.depth.resets != before:
                state.emit(now, "observer_reset",
                           "observer reset: depth jumped, filter restarted", 4)
        else:
            if not ok:
                obs.altitude_stats.rejected += 1
                continue
            if _altimeter_frozen(settings, state, now, m.value):
                obs.altitude_stats.rejected += 1
                continue
            resets = floor.floor_resets
            if obs.add_altitude(m.t, m.value, state.applied_thrust):
                state.monitors.last_altitude = m.value
            if floor.floor_resets != resets:
                state.emit(now, "floor_reset", f"floor reset: altimeter jump "
                                               f"{floor.last_jump_m:+.1f} m confirmed", 4)
    if floor.floor_suspect and not suspect:
        state.emit(now, "floor_suspect", "altimeter disagrees with the floor: floor held", 4)
    if floor.floor_suspect:
        bits |= Reason.FLOOR_SUSPECT
    return bits


def _altimeter_frozen(settings: Settings, state: CoreState, now: float, h: float) -> bool:
    """An echo-sounder reading identical to the last while the depth estimate moved
    `frozen_travel_m`: a stuck sounder, whose readings would drag the floor along with
    the vehicle (a floor that follows the vehicle down is a dive into the real one)."""
    w = state.monitors.altimeter
    heave = _heave(state)
    z = heave[0] if heave is not None else None
    if h != w.last_value or z is None or w.changed_z is None:
        w.last_value, w.changed_z = h, z
        if w.frozen:
            w.frozen = False
            state.emit(now, "altimeter", "altimeter readings change again", 5)
        return False
    if abs(z - w.changed_z) > settings.safety.frozen_travel_m and not w.frozen:
        w.frozen = True
        state.emit(now, "altimeter", "altimeter frozen: readings ignored", 4)
    return w.frozen


def _heave(state: CoreState) -> tuple[float, float, float] | None:
    """(ẑ, ŵ, δ̂) straight from the depth filter (None before its first sample): what the
    per-sample watches need, without building a whole Estimate for each reading."""
    depth = state.observer.depth
    return depth.state() if depth.initialised else None


def _watch_depth(settings: Settings, state: CoreState, t: float, z: float) -> None:
    """Note a plausible depth reading: its time, and a restart of the frozen watch on change."""
    w = state.monitors.depth
    w.last_t = t if w.last_t is None else max(w.last_t, t)
    if w.last_value is None or z != w.last_value:
        w.last_value, w.changed_t, w.thrust_acted = z, t, False
        heave = _heave(state)
        w.model_w, w.model_travel = (heave[1] if heave is not None else 0.0), 0.0
        w.delta0 = heave[2] if heave is not None else settings.vehicle.model.delta


def depth_frozen(settings: Settings, state: CoreState, now: float, dt: float) -> bool:
    """Identical depth readings while thrust acted for `depth_frozen_s`, or while the
    heave model moved the vehicle `frozen_travel_m`: a stuck sensor must not blind the
    controller for ten seconds of full thrust. The model (SPEC §2 with the observer's δ̂)
    starts at the estimated speed and is driven by the applied thrust; a vehicle pinned
    at the surface by its buoyancy (readings within `frozen_travel_m` above to
    AT_SURFACE_M below the surface) is left to the `depth_frozen_s` rule; a reading stuck
    further above the surface is an offset sensor, not a floating vehicle."""
    w = state.monitors.depth
    thrust = state.applied_thrust
    t_full = settings.vehicle.thrusters.t_max
    if abs(thrust) > FROZEN_THRUST_FRACTION * t_full:
        w.thrust_acted = True
    if w.changed_t is not None and dt > 0.0:
        m = settings.vehicle.model
        v = w.model_w
        v += (m.alpha * v + m.beta * v * abs(v) + m.gamma * thrust + w.delta0) * dt
        w.model_travel += (w.model_w + v) * dt / 2.0
        w.model_w = v
    # floating at the surface: readings near 0 m; one far above it is an offset, no surface
    pinned = (w.last_value is not None
              and -settings.safety.frozen_travel_m <= w.last_value <= AT_SURFACE_M)
    return (state.engaged and w.changed_t is not None and (
        (abs(w.model_travel) > settings.safety.frozen_travel_m and not pinned)
        or (w.thrust_acted and now - w.changed_t > settings.safety.depth_frozen_s)))


def runtime_health(settings: Settings, state: CoreState, late_s: float,
                   autopilot: AutopilotView | None) -> int:
    """Faults the core derives from what the runtime reports: ticks that missed
    `overrun_limit` periods in a row, and the autopilot's mode changing under us."""
    mon = state.monitors
    bits = 0
    period = 1.0 / settings.mavlink.tick_hz
    if late_s > period:
        mon.missed_ticks += int(late_s / period)
    else:
        mon.missed_ticks = 0
    if mon.missed_ticks >= settings.safety.overrun_limit:
        bits |= Reason.TICK_OVERRUN
    if state.engaged and autopilot is not None and autopilot.mode is not None:
        if mon.ap_mode is None:
            mon.ap_mode = autopilot.mode
        elif autopilot.mode != mon.ap_mode:
            bits |= Reason.AUTOPILOT_MODE
    return bits


def health(settings: Settings, state: CoreState, now: float, dt: float, est: Estimate | None,
           resets_before: int, autopilot: AutopilotView | None, faults: int,
           late_s: float) -> int:
    """Every health bit of this tick (`est` the observer's estimate at `now`): sensors,
    observer, autopilot, runtime, frozen depth."""
    bits = health_reasons(settings.safety, now, est, state.monitors.depth.last_t, autopilot)
    bits |= faults | runtime_health(settings, state, late_s, autopilot)
    if state.observer.depth.resets != resets_before:  # innovations gated too long: diverged
        bits |= Reason.OBSERVER_UNHEALTHY
    if depth_frozen(settings, state, now, dt):
        bits |= Reason.DEPTH_FROZEN
    return bits
