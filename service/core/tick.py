"""The tick: one deterministic step of the control core, a function of (settings, state, inputs).

`tick(settings, state, inputs)` returns the next `CoreState` and the `TickOutput` (the thruster
command, the telemetry record, the events); `advance` is the same step done in place on the
state (what a running core does, no copy per tick). The inputs are the measurements since the
last tick, the autopilot's state, the runtime's faults and the time — all supplied by the
caller: no clock, no I/O here. The stages run in order, each once:

    monitors → observer → modes (altitude fallback) → governor.decide (failsafe, envelope)
    → reference → controller (a law, or the identification manoeuvre) → governor.govern

`ControlCore` is the thin object over (settings, state) the runtime, the offline loop and the
tests drive: its operator requests (service/core/modes.py) answer at once with a refusal
reason or None, so a MAVLink ACK can be sent immediately; their events come out with the next
tick. `fork()` copies it, so replay can branch the core at any tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mypy_extensions import mypyc_attr

from config.frozen import Frozen
from config.settings import Settings
from config.types import (
    AutopilotView,
    Command,
    Estimate,
    Event,
    Measurement,
    Mode,
    Reason,
    ReferenceState,
    Setpoint,
    TelemetryRecord,
)
from service.core import formation, governor, modes, monitors
from service.core.controllers import Feedback
from service.core.envelope import Directive
from service.core.excitation import ExcitationPlan
from service.core.governor import clamp_target
from service.core.state import CoreState

__all__ = ["ControlCore", "TickInputs", "TickOutput", "advance", "tick"]


@dataclass(frozen=True)
class TickInputs(Frozen):
    """Everything one tick consumes."""

    now: float
    measurements: tuple[Measurement, ...] = ()
    autopilot: AutopilotView | None = None  # None: no autopilot to check (offline runs)
    faults: int = 0  # runtime-detected Reason bits (task failed, tick overrun, …)
    late_s: float = 0.0  # how late this tick started after its slot (runtime's clock)
    leader: formation.LeaderState | None = None  # the formation leader's newest message


@dataclass(frozen=True)
class TickOutput(Frozen):
    """Everything one tick produces."""

    command: Command
    record: TelemetryRecord
    events: tuple[Event, ...] = ()


# -- the tick -------------------------------------------------------------------------------
def tick(settings: Settings, state: CoreState, inputs: TickInputs) -> tuple[CoreState, TickOutput]:
    """One control step as a pure function: the state after it and what it produced."""
    after = state.copy()
    return after, advance(settings, after, inputs)


def advance(settings: Settings, state: CoreState, inputs: TickInputs) -> TickOutput:
    """One control step at time `inputs.now`, done in place on `state`."""
    now = inputs.now
    if settings is not state.settings:  # new settings take effect as `apply_settings` does
        modes.configure(settings, state, now)
    mon, obs = state.monitors, state.observer
    dt = 0.0 if mon.last_t is None else max(now - mon.last_t, 0.0)
    mon.last_t, mon.faults = now, inputs.faults
    resets = obs.depth.resets
    state.formation.take(inputs.leader, settings.formation.leader_name)
    bits = monitors.ingest(settings, state, now, inputs.measurements)
    obs.advance_to(now, state.applied_thrust)
    est = obs.estimate()
    health = monitors.health(settings, state, now, dt, est, resets, inputs.autopilot,
                             inputs.faults, inputs.late_s)
    bits |= health | modes.fall_back(settings, state, now, est, health)
    env = governor.decide(settings, state, now, est, health, inputs.faults)
    modes.follow_envelope(settings, state, now,
                          env.target is not None and env.target[0] == "depth")
    bits |= env.reasons
    command, ref_state = _control(settings, state, now, dt, est, bits, env)
    state.applied_thrust = command.thrust_n
    record = TelemetryRecord(
        t=now, mode=int(state.mode), engaged=state.engaged,
        depth=mon.depth.last_value, altitude=mon.last_altitude, estimate=est,
        reference=ref_state, thrust_n=command.thrust_n, rpm_pct=command.rpm_pct,
        reasons=command.reasons | state.latched,
        depth_rejected=obs.depth.primary.rejected,
        altitude_rejected=obs.altitude_stats.rejected)
    if not state.pending:  # most ticks have no events
        return TickOutput(command, record)
    events, state.pending = tuple(state.pending), []
    return TickOutput(command, record, events)


def _control(settings: Settings, state: CoreState, now: float, dt: float,
             est: Estimate | None, bits: int,
             env: Directive) -> tuple[Command, ReferenceState | None]:
    """Reference → controller → governor: the command of this tick."""
    thr = settings.vehicle.thrusters
    fb = modes.feedback(state, est, now) if est is not None else None
    ctl = state.controller
    ref = state.reference
    if not state.engaged or ctl is None or fb is None or est is None:
        if fb is not None:  # track the vehicle for a bumpless engage
            ref.reset(fb.y, fb.y_dot)
        target = state.target()
        idle = None if fb is None else ReferenceState(
            state.frame, target if target is not None else fb.y, ref.r, ref.r_dot, ref.r_ddot)
        return Command(0.0, 0.0, False, bits | Reason.NOT_ENGAGED), idle
    handing_back = ctl.hands_back(now, env)
    if handing_back is not None:  # an open-loop controller yields to the law beneath
        modes.end_manoeuvre(settings, state, now, *handing_back)
        ctl = state.controller
        assert ctl is not None
    if env.thrust is not None:  # the envelope owns the thrusters (surfacing)
        ref.reset(fb.y, fb.y_dot)
        applied, sat_bits = governor.govern(settings, env, env.thrust)
        return (Command(thr.command(applied), applied, True, bits | sat_bits),
                ReferenceState(state.frame, fb.y, fb.y, fb.y_dot, 0.0))
    if ctl.tracks_reference:
        fb, ref_state, clamp_bits = _reference(settings, state, now, dt, env, est, fb.y)
    else:
        ref_state, clamp_bits = ReferenceState(state.frame, fb.y, fb.y, fb.y_dot, 0.0), 0
    wanted = ctl.thrust(fb)
    applied, sat_bits = governor.govern(settings, env, wanted)
    ctl.advance(fb, wanted if math.isfinite(wanted) else applied, applied, dt)
    if not ctl.tracks_reference:  # the reference follows the vehicle for the hand-back
        ref.reset(fb.y, fb.y_dot)
    return (Command(thr.command(applied), applied, True,
                    bits | clamp_bits | sat_bits | ctl.reasons), ref_state)


def _reference(settings: Settings, state: CoreState, now: float, dt: float, env: Directive,
               est: Estimate, y: float) -> tuple[Feedback, ReferenceState, int]:
    """Step the reference toward the target (the envelope's, else the operator's, inside the
    envelope's range); the feedback it gives and the reference state for telemetry."""
    ref = state.reference
    if state.mode is Mode.FORMATION:
        if env.target is None:  # the envelope always wins; else follow the leader
            shown, clamp_bits = formation.steer(
                settings.formation, state.formation, ref, now, dt,
                settings.vehicle.name, lambda v: clamp_target(settings.safety, state.frame, v),
                lambda code, text, sev: state.emit(now, code, text, sev))
            fb = modes.feedback(state, est, now)
            assert fb is not None
            return (fb, ReferenceState(state.frame, shown, ref.r, ref.r_dot, ref.r_ddot),
                    clamp_bits)
        state.formation.leave()
    target = env.target[1] if env.target is not None else state.target()
    if target is None:
        target = y
    target, clamp_bits = clamp_target(settings.safety, state.frame, target)
    if env.restart_reference is not None:  # a breach: jump to the clearance, at rest
        ref.reset(env.restart_reference, 0.0)
    ref.step(dt, target)
    fb = modes.feedback(state, est, now)
    assert fb is not None
    return fb, ReferenceState(state.frame, target, ref.r, ref.r_dot, ref.r_ddot), clamp_bits


# -- the object the callers drive --------------------------------------------------------------
@mypyc_attr(native_class=False)  # a plain class: callers and tests may wrap its methods
class ControlCore:
    """(settings, CoreState) with the operator requests and the tick as methods."""

    def __init__(self, settings: Settings, state: CoreState | None = None) -> None:
        self.settings = settings
        self.state = state if state is not None else CoreState.initial(settings)

    def fork(self) -> ControlCore:
        """An independent copy of this core (replay branches here)."""
        return ControlCore(self.settings, self.state.copy())

    def tick(self, inputs: TickInputs) -> TickOutput:
        """One control step at time `inputs.now`."""
        return advance(self.settings, self.state, inputs)

    def apply_settings(self, settings: Settings) -> None:
        """Take new gains and limits in flight; the controller keeps its output (bumpless)."""
        self.settings = settings
        now = self.state.monitors.last_t
        modes.configure(settings, self.state, now if now is not None else 0.0)

    # -- operator requests -----------------------------------------------------------------
    def engage_refusal(self, now: float, autopilot: AutopilotView | None = None,
                       faults: int | None = None) -> str | None:
        """Why engaging is impossible now (None: it would be accepted)."""
        return modes.engage_refusal(self.settings, self.state, now, autopilot, faults)

    def engage(self, now: float, autopilot: AutopilotView | None = None,
               faults: int | None = None) -> str | None:
        """Start controlling, or acknowledge when engaged; refusal reason or None. `faults`
        are the runtime's Reason bits (default: those the last tick saw)."""
        return modes.engage(self.settings, self.state, now, autopilot, faults)

    def acknowledge(self, now: float, faults: int | None = None) -> str | None:
        """The operator's acknowledgement of the envelope's latches (refusal or None)."""
        return modes.acknowledge(self.settings, self.state, now, faults)

    def disengage(self, now: float, why: str = "operator") -> None:
        """Stop controlling and release the thrusters."""
        modes.disengage(self.settings, self.state, now, why)

    def set_mode(self, now: float, mode: Mode) -> str | None:
        """Select a controller; bumpless when engaged. Refusal reason or None."""
        return modes.set_mode(self.settings, self.state, now, mode)

    def set_setpoint(self, now: float, sp: Setpoint) -> str | None:
        """Take a target (it may select the mode of its frame). Refusal reason or None."""
        return modes.set_setpoint(self.settings, self.state, now, sp)

    def start_manoeuvre(self, now: float, plan: ExcitationPlan) -> str | None:
        """Fly the identification manoeuvre inside the envelope. Refusal reason or None."""
        return modes.start_manoeuvre(self.settings, self.state, now, plan)

    def stop_manoeuvre(self, now: float, why: str = "stopped by the operator") -> bool:
        """End the manoeuvre and hold the current depth; False when none was flying."""
        return modes.end_manoeuvre(self.settings, self.state, now, why)

    # -- what callers read -------------------------------------------------------------------
    def _own_target(self) -> float | None:
        """The target of this vehicle's own reference (formation: its hold)."""
        st = self.state
        hold = st.formation.hold
        return hold if st.mode is Mode.FORMATION and hold is not None else st.target()

    def plan_target(self) -> float:
        """The target of the plan `published` would give now, cheaply (asked every tick)."""
        st = self.state
        return formation.plan_target(st.formation, st.reference, st.mode is Mode.FORMATION,
                                     self._own_target())

    def published(self, est: Estimate | None) -> formation.Published:
        """This vehicle's formation state after a tick whose estimate was `est`: its plan
        (the desired trajectory while it follows), flags, leaders and offset error."""
        st, f = self.state, self.settings.formation
        fs = st.formation
        in_formation = st.mode is Mode.FORMATION
        plan = formation.published(fs, st.reference, in_formation, self._own_target(),
                                   1.0 / self.settings.mavlink.tick_hz)
        error = None
        if in_formation and fs.following and fs.last_d is not None and est is not None:
            y = est.z if st.frame == "depth" else est.altitude
            error = None if y is None else y - fs.last_d[0]
        return formation.Published(
            st.frame, plan, est.z if est is not None else math.nan,
            est.floor if est is not None else None, st.engaged, st.latched,
            in_formation and st.engaged and not fs.following,
            (f.leader_name or "") if in_formation else "",
            formation.chain_of(self.settings.vehicle.name, fs.leader) if in_formation else (),
            error)

    @property
    def manoeuvre_active(self) -> bool:
        """Whether the identification manoeuvre drives the thrusters."""
        return self.state.manoeuvre is not None

    def target(self) -> float | None:
        """The current target in the current frame."""
        return self.state.target()

    @property
    def mode(self) -> Mode:
        """The selected mode."""
        return self.state.mode

    @property
    def engaged(self) -> bool:
        """Whether the core drives the thrusters."""
        return self.state.engaged

    @property
    def latched(self) -> int:
        """Failsafe reasons that disengaged us, until the next engage."""
        return self.state.latched
