"""Modes: the engage/mode state machine and the operator's requests, as functions of the state.

Every request takes (settings, state, now, …) and the same runtime faults the tick sees (by
default the ones the last tick saw, `state.monitors.faults`), changes the state in place and
answers at once with a refusal reason or None, so a MAVLink ACK can be sent immediately; its
events come out with the next tick. There is one acknowledgement gesture, `acknowledge` (an
engage while engaged is one): it clears the envelope's latches whose cause has cleared and is
refused, naming the cause, while one has not — a ground station still lost among them.
Also here: bumpless transfer, the altitude → depth fallback, and handing a manoeuvre back.
"""

from __future__ import annotations

from config.settings import Settings
from config.types import AutopilotView, Estimate, Mode, Reason, Setpoint
from service.core.controllers import Feedback, ManoeuvreController
from service.core.envelope import View
from service.core.excitation import Excitation, ExcitationPlan, band_refusal
from service.core.governor import FAILSAFE, clamp_target, target_allowed
from service.core.monitors import health_reasons
from service.core.reference import reference_limits
from service.core.state import CoreState, make_law

# Runtime-supplied faults that refuse an engage (the ground station lost, and the failsafes)
ENGAGE_BLOCKERS = FAILSAFE | Reason.GCS_LOST


def _faults(state: CoreState, faults: int | None) -> int:
    """The runtime faults a request is judged by: the caller's, or those the tick saw."""
    return state.monitors.faults if faults is None else faults


# -- feedback and bumpless transfer -------------------------------------------------------
def feedback(state: CoreState, est: Estimate, now: float) -> Feedback | None:
    """What the controller of the current frame sees (None: no altitude to regulate)."""
    ref = state.reference
    if state.frame == "depth":
        return Feedback(ref.r, ref.r_dot, ref.r_ddot, est.z, est.w, est.delta, now)
    h_dot = state.observer.altitude_rate()
    if est.altitude is None or h_dot is None:
        return None
    return Feedback(ref.r, ref.r_dot, ref.r_ddot, est.altitude, h_dot, est.delta, now)


def bumpless(settings: Settings, state: CoreState, now: float, thrust: float) -> None:
    """Reference from where the vehicle is, controller output equal to `thrust`."""
    state.formation.leave()  # a formation rejoins from this reference
    est = state.observer.estimate()
    if est is None:
        return
    tg = state.targets
    if state.frame == "depth":
        state.reference.reset(est.z, est.w)
        if tg.depth is None:
            tg.depth = clamp_target(settings.safety, "depth", est.z)[0]
    elif est.altitude is not None:
        state.reference.reset(est.altitude, -est.w)
        if tg.altitude is None:
            tg.altitude = clamp_target(settings.safety, "altitude", est.altitude)[0]
    fb = feedback(state, est, now)
    if fb is not None and state.controller is not None:
        state.controller.align(fb, thrust)


def switch(settings: Settings, state: CoreState, now: float, mode: Mode,
           announce: bool = True) -> None:
    """Put `mode`'s law in force (a flying manoeuvre stays on top of it), bumpless."""
    state.mode = mode
    state.reference.limits = reference_limits(settings, state.frame)
    law = make_law(settings, mode)
    m = state.manoeuvre
    if m is not None and law is not None:
        state.controller = ManoeuvreController(law, m.excitation, m.t0,
                                               settings.vehicle.thrusters)
    else:
        state.controller = law
    if state.engaged:
        bumpless(settings, state, now, state.applied_thrust)
    if announce:
        state.emit(now, "mode", f"mode {mode.controller}", 5)


def configure(settings: Settings, state: CoreState, now: float) -> None:
    """Take new gains and limits in flight; the controller keeps its output (bumpless)."""
    state.settings = settings
    state.reference.settings = settings.reference
    env = state.envelope
    env.settings, env.model, env.thrusters = (settings.safety, settings.vehicle.model,
                                              settings.vehicle.thrusters)
    obs = state.observer
    obs.settings = settings.observer
    obs.depth.settings = settings.observer
    if obs.alt is not None:
        obs.alt.settings = settings.observer
    switch(settings, state, now, state.mode, announce=False)


def default_depth_mode(settings: Settings) -> Mode:
    """The depth controller altitude mode falls back to (the default, or precise)."""
    default = settings.controllers.default
    return Mode.DEPTH_PRECISE if default == "altitude" else Mode.for_controller(default)


# -- engage, acknowledge, disengage -----------------------------------------------------------
def engage_refusal(settings: Settings, state: CoreState, now: float,
                   autopilot: AutopilotView | None = None, faults: int | None = None) -> str | None:
    """Why engaging is impossible now (None: it would be accepted)."""
    if state.mode is Mode.OFF:
        return "mode is off: choose a controller first"
    est = state.observer.estimate()
    bits = health_reasons(settings.safety, now, est, state.monitors.depth.last_t, autopilot)
    bits |= _faults(state, faults) & ENGAGE_BLOCKERS
    if bits:
        return "cannot engage: " + ", ".join(Reason.names(bits))
    if state.frame == "altitude" and (est is None or not est.altitude_healthy):
        return "cannot engage altitude: no altimeter fix"
    return None


def engage(settings: Settings, state: CoreState, now: float,
           autopilot: AutopilotView | None = None, faults: int | None = None) -> str | None:
    """Start controlling (bumpless); returns the refusal reason, or None when engaged.
    Engaging while engaged is the acknowledgement (`acknowledge`, the same faults)."""
    refusal = engage_refusal(settings, state, now, autopilot, faults)
    if refusal is not None:
        return refusal
    if state.engaged:
        return acknowledge(settings, state, now, faults)
    state.engaged = True
    state.latched = 0
    state.monitors.missed_ticks = 0
    state.monitors.ap_mode = autopilot.mode if autopilot is not None else None
    state.envelope.reset()
    bumpless(settings, state, now, state.applied_thrust)
    state.emit(now, "engaged", f"engaged {state.mode.controller}", 5)
    return None


def acknowledge(settings: Settings, state: CoreState, now: float,
                faults: int | None = None) -> str | None:
    """The one acknowledgement: clear the envelope's latches whose cause has cleared; the
    refusal names one that has not (a ground station still lost among them). After a
    surfacing or a ground-station action, hold the current depth."""
    refusal, resume_here = state.envelope.acknowledge(View(
        state.engaged, state.frame, state.target(), state.observer.estimate(),
        _faults(state, faults)))
    if refusal is not None:
        return refusal
    est = state.observer.estimate()
    if resume_here and est is not None:
        if state.mode in (Mode.ALTITUDE, Mode.FORMATION):
            switch(settings, state, now, default_depth_mode(settings), announce=False)
        state.targets.depth = clamp_target(settings.safety, "depth", est.z)[0]
        bumpless(settings, state, now, state.applied_thrust)
    return None


def disengage(settings: Settings, state: CoreState, now: float, why: str = "operator") -> None:
    """Stop controlling and release the thrusters."""
    if state.engaged:
        state.engaged = False
        end_manoeuvre(settings, state, now, "ended: disengaged")
        state.emit(now, "disengaged", f"disengaged: {why}", 5)


# -- mode and setpoint ------------------------------------------------------------------------
def formation_refusal(settings: Settings) -> str | None:
    """Why formation mode cannot be selected (None: it can; the leader may be unheard yet)."""
    f = settings.formation
    if not f.enabled:
        return "formation disabled: [formation].enabled"
    if f.leader_name is None:
        return "no leader: set FTH_FORM_LEAD"
    if f.leader_name == settings.vehicle.name:
        return f"{f.leader_name} cannot lead itself"
    return None


def set_mode(settings: Settings, state: CoreState, now: float, mode: Mode) -> str | None:
    """Select a controller; bumpless when engaged. Returns a refusal reason or None."""
    if mode is Mode.OFF:
        disengage(settings, state, now, "mode off")
        state.mode, state.controller = Mode.OFF, None
        state.emit(now, "mode", "mode off", 5)
        return None
    if mode is Mode.FORMATION:
        refusal = formation_refusal(settings)
        if refusal is not None:
            return refusal
    if mode is Mode.ALTITUDE or (mode is Mode.FORMATION
                                 and settings.formation.frame == "altitude"):
        est = state.observer.estimate()
        if state.engaged and (est is None or not est.altitude_healthy):
            return "no altimeter fix for altitude mode"
    if state.mode is Mode.FORMATION and mode is not Mode.FORMATION:
        state.targets.depth = state.targets.altitude = None  # leaving: hold where it is
    if mode is not state.mode:
        end_manoeuvre(settings, state, now, "ended: mode changed")
        switch(settings, state, now, mode)
    return None


def set_setpoint(settings: Settings, state: CoreState, now: float, sp: Setpoint) -> str | None:
    """Take a target; an altitude target selects altitude mode and a depth target in
    altitude mode selects the default depth controller. Refusal reason or None."""
    refusal = target_allowed(settings.safety, sp.frame, sp.value)
    if refusal is not None:
        return refusal
    end_manoeuvre(settings, state, now, "ended: new setpoint")
    tg = state.targets
    if sp.frame == "altitude":
        if state.mode is not Mode.ALTITUDE:
            refusal = set_mode(settings, state, now, Mode.ALTITUDE)
            if refusal is not None:
                return refusal
        tg.altitude = sp.value
    else:
        if state.mode in (Mode.ALTITUDE, Mode.OFF, Mode.FORMATION):
            switch(settings, state, now, default_depth_mode(settings))
        tg.depth = sp.value
    return None


# -- the identification manoeuvre (one more controller, inside the envelope) --------------------
def start_manoeuvre(settings: Settings, state: CoreState, now: float,
                    plan: ExcitationPlan) -> str | None:
    """Fly the excitation instead of the law until it is done; the governor (max depth,
    floor, speed, failsafes) stays above it. Refusal reason or None."""
    s = settings.safety
    if not state.engaged:
        return "engage first: the manoeuvre flies engaged"
    if state.frame != "depth":
        return "manoeuvre needs a depth mode"
    if state.manoeuvre is not None:
        return "a manoeuvre is flying: stop it first"
    refusal = band_refusal(plan, s.max_depth_m, s.surface_margin_m)
    if refusal is not None:
        return refusal
    if state.observer.estimate() is None or state.controller is None:
        return "no depth estimate"
    state.controller = ManoeuvreController(state.controller, Excitation(plan), now,
                                           settings.vehicle.thrusters)
    state.emit(now, "manoeuvre", f"manoeuvre {plan.kind} {plan.duration_s:g} s in "
                                 f"{plan.band_top_m:g}-{plan.band_bottom_m:g} m", 5)
    return None


def end_manoeuvre(settings: Settings, state: CoreState, now: float, why: str,
                  severity: int = 5) -> bool:
    """End the manoeuvre and hold the current depth; False when none was flying."""
    if not state.drop_manoeuvre(now, why, severity):
        return False
    est = state.observer.estimate()
    if state.engaged and est is not None and state.frame == "depth":
        tg = state.targets
        tg.depth = clamp_target(settings.safety, "depth", est.z)[0]
        bumpless(settings, state, now, state.applied_thrust)
    return True


# -- what the tick asks of the mode logic -----------------------------------------------------
def fall_back(settings: Settings, state: CoreState, now: float, est: Estimate | None,
              health: int) -> int:
    """Altitude mode without a healthy altimeter (`est` the tick's estimate) holds the current
    depth in precise depth mode (unless a failsafe disengages us this tick); Reason bits."""
    if not state.engaged or health & FAILSAFE or state.frame != "altitude" or (
            est is not None and est.altitude_healthy):
        return 0
    state.targets.depth = est.z if est is not None else state.targets.depth
    switch(settings, state, now, Mode.DEPTH_PRECISE, announce=False)
    state.emit(now, "fallback", "altimeter lost: holding current depth", 4)
    return int(Reason.ALTITUDE_LOST)


def follow_envelope(settings: Settings, state: CoreState, now: float,
                    surfacing_in_depth: bool) -> None:
    """An envelope depth target (surfacing, a depth hold) takes altitude mode to depth."""
    if surfacing_in_depth and state.frame == "altitude":
        switch(settings, state, now, default_depth_mode(settings), announce=False)
