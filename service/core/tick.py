"""The tick: one deterministic step of the control core (ARCHITECTURE "the data path").

`ControlCore.tick(inputs)` takes the measurements since the last tick, the autopilot's state
and the time (all supplied by the caller: no clock, no I/O here) and returns the thruster
command, the telemetry record and the events. Operator requests (engage, mode, setpoint)
are methods that answer at once with a refusal reason or None, so a MAVLink ACK can be sent
immediately; their events come out with the next tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from config.settings import Settings
from config.types import (
    Command,
    Estimate,
    Event,
    Frame,
    Measurement,
    Mode,
    Reason,
    ReferenceState,
    Setpoint,
    TelemetryRecord,
)
from service.core.controllers import Controller, Feedback, make_controller
from service.core.envelope import Directive, Envelope, View
from service.core.excitation import Excitation, ExcitationPlan, band_refusal
from service.core.observer import Observer
from service.core.reference import ReferenceGenerator
from service.core.safety import (
    FAILSAFE,
    AutopilotView,
    clamp_target,
    health_reasons,
    saturate_thrust,
    target_allowed,
)

DEPTH_PLAUSIBLE = (-2.0, 11000.0)  # m: readings outside are sensor garbage
ALTITUDE_PLAUSIBLE = (0.0, 1000.0)  # m
NO_RETURN_FRACTION = 0.98  # altimeter readings this close to its range are no echo
FROZEN_THRUST_FRACTION = 0.1  # thrust above this share of full scale "acts" on the depth
AT_SURFACE_M = 0.05  # readings this shallow: a vehicle floating at the surface cannot rise


@dataclass(frozen=True)
class TickInputs:
    """Everything one tick consumes."""

    now: float
    measurements: tuple[Measurement, ...] = ()
    autopilot: AutopilotView | None = None  # None: no autopilot to check (offline runs)
    faults: int = 0  # runtime-detected Reason bits (task failed, tick overrun, …)
    late_s: float = 0.0  # how late this tick started after its slot (runtime's clock)


@dataclass(frozen=True)
class TickOutput:
    """Everything one tick produces."""

    command: Command
    record: TelemetryRecord
    events: tuple[Event, ...] = ()


FEED_FORWARD_HOLD_S = 1.0  # a streamed target's speed is believed this long after its message


@dataclass
class _Targets:
    depth: float | None = None
    altitude: float | None = None
    velocity_ff: float = 0.0
    accel_ff: float = 0.0
    set_t: float = -math.inf  # when the last setpoint arrived
    set_frame: Frame | None = None
    set_value: float = math.nan

    def observed_feed_forward(self, now: float, frame: Frame, value: float,
                              claimed: float | None) -> float:
        """The target speed believed: what the setpoint claims, but no more than the target
        was seen to move since the previous setpoint, and nothing when it did not move that
        way (a fixed z with vz ≠ 0 must not carry the vehicle past z)."""
        if claimed is None or not math.isfinite(claimed) or claimed == 0.0 or \
                self.set_frame != frame or not 0.0 < now - self.set_t <= 2 * FEED_FORWARD_HOLD_S:
            return 0.0
        seen = (value - self.set_value) / (now - self.set_t)
        if seen * claimed <= 0.0:
            return 0.0
        return math.copysign(min(abs(claimed), abs(seen)), claimed)


@dataclass
class _DepthWatch:
    """The frozen-depth monitor: since the reading last changed, was thrust acting, and how
    far does the heave model say the vehicle has moved (speed and travel, open loop)?"""

    last_value: float | None = None
    changed_t: float | None = None
    thrust_acted: bool = False
    last_t: float | None = None
    model_w: float = 0.0  # the model's heave speed since the reading last changed (m/s)
    model_travel: float = 0.0  # the model's travel since then (m)
    delta0: float = 0.0  # the observer's δ̂ when the reading last changed (m/s²)


@dataclass
class _AltWatch:
    """The frozen-altimeter monitor: the last reading and the depth estimate when it came."""

    last_value: float | None = None
    changed_z: float | None = None
    frozen: bool = False


@dataclass
class ControlCore:
    """Observer → reference → controller → thruster map → safety governor, one tick at a time."""

    settings: Settings
    mode: Mode = Mode.OFF
    engaged: bool = False
    observer: Observer = field(init=False)
    reference: ReferenceGenerator = field(init=False)
    controller: Controller | None = field(init=False, default=None)
    applied_thrust: float = 0.0
    latched: int = 0  # failsafe reasons that disengaged us, until the next engage
    envelope: Envelope = field(init=False)
    _ap_mode: int | None = None  # autopilot mode when we engaged
    _missed_ticks: int = 0  # periods missed by consecutive late ticks
    _targets: _Targets = field(default_factory=_Targets)
    _watch: _DepthWatch = field(default_factory=_DepthWatch)
    _alt_watch: _AltWatch = field(default_factory=_AltWatch)
    _last_t: float | None = None
    _last_altitude: float | None = None
    _pending: list[Event] = field(default_factory=list)
    _now: float = 0.0
    _manoeuvre: Excitation | None = None  # the onboard identification manoeuvre, if flying
    _manoeuvre_t0: float = 0.0

    def __post_init__(self) -> None:
        s = self.settings
        self.observer = Observer(s.vehicle.model, s.observer)
        self.reference = ReferenceGenerator(s.reference)
        self.envelope = Envelope(s.safety, s.vehicle.model, s.vehicle.thrusters)
        self.mode = Mode.for_controller(s.controllers.default)
        self.controller = self._make(self.mode)

    # -- configuration -------------------------------------------------------------------
    def _make(self, mode: Mode) -> Controller | None:
        if mode is Mode.OFF:
            return None
        s = self.settings
        return make_controller(mode.controller, s.vehicle.model, s.gains(mode.controller),
                               s.controllers.bumpless_s)

    def apply_settings(self, settings: Settings) -> None:
        """Take new gains and limits in flight; the controller keeps its output (bumpless)."""
        self.settings = settings
        self.reference.settings = settings.reference
        self.envelope.settings = settings.safety
        self.envelope.model, self.envelope.thrusters = (settings.vehicle.model,
                                                        settings.vehicle.thrusters)
        self.observer.settings = settings.observer
        self.observer.depth.settings = settings.observer
        if self.observer.alt is not None:
            self.observer.alt.settings = settings.observer
        self._switch(self.mode, announce=False)

    # -- operator requests ----------------------------------------------------------------
    def _emit(self, code: str, text: str, severity: int = 6) -> None:
        self._pending.append(Event(self._now, code, text, severity))

    def engage_refusal(self, now: float, autopilot: AutopilotView | None = None) -> str | None:
        """Why engaging is impossible now (None: it would be accepted)."""
        if self.mode is Mode.OFF:
            return "mode is off: choose a controller first"
        bits = health_reasons(self.settings.safety, now, self.observer.estimate(),
                              self._watch.last_t, autopilot)
        if bits:
            return "cannot engage: " + ", ".join(Reason.names(bits))
        est = self.observer.estimate()
        if self.mode is Mode.ALTITUDE and (est is None or not est.altitude_healthy):
            return "cannot engage altitude: no altimeter fix"
        return None

    def engage(self, now: float, autopilot: AutopilotView | None = None) -> str | None:
        """Start controlling (bumpless); returns the refusal reason, or None when engaged.
        Engaging while engaged is the operator's acknowledgement of the envelope's latches."""
        self._now = now
        refusal = self.engage_refusal(now, autopilot)
        if refusal is not None:
            return refusal
        if self.engaged:
            return self.acknowledge(now)
        self.engaged = True
        self.latched = 0
        self._missed_ticks = 0
        self._ap_mode = autopilot.mode if autopilot is not None else None
        self.envelope.reset()
        self._bumpless(self.applied_thrust)
        self._emit("engaged", f"engaged {self.mode.controller}", 5)
        return None

    def acknowledge(self, now: float, faults: int = 0) -> str | None:
        """Clear the envelope's latches whose cause has cleared; the refusal names one that
        has not. After a surfacing or a ground-station action, hold the current depth."""
        self._now = now
        refusal, resume_here = self.envelope.acknowledge(View(
            self.engaged, self.frame, self.target(), self.observer.estimate(), faults))
        if refusal is not None:
            return refusal
        est = self.observer.estimate()
        if resume_here and est is not None:
            if self.mode is Mode.ALTITUDE:
                self._switch(self._default_depth_mode(), announce=False)
            self._targets.depth = clamp_target(self.settings.safety, "depth", est.z)[0]
            self._bumpless(self.applied_thrust)
        return None

    def _default_depth_mode(self) -> Mode:
        default = self.settings.controllers.default
        return Mode.DEPTH_PRECISE if default == "altitude" else Mode.for_controller(default)

    def disengage(self, now: float, why: str = "operator") -> None:
        """Stop controlling and release the thrusters."""
        self._now = now
        if self.engaged:
            self.engaged = False
            self._end_manoeuvre("ended: disengaged")
            self._emit("disengaged", f"disengaged: {why}", 5)

    # -- the identification manoeuvre (open-loop thrust inside the envelope) --------------
    def start_manoeuvre(self, now: float, plan: ExcitationPlan) -> str | None:
        """Fly the excitation instead of the controller until it is done; the envelope
        (max depth, floor, speed, failsafes) stays above it. Refusal reason or None."""
        self._now = now
        s = self.settings.safety
        if not self.engaged:
            return "engage first: the manoeuvre flies engaged"
        if self.frame != "depth":
            return "manoeuvre needs a depth mode"
        if self._manoeuvre is not None:
            return "a manoeuvre is flying: stop it first"
        refusal = band_refusal(plan, s.max_depth_m, s.surface_margin_m)
        if refusal is not None:
            return refusal
        if self.observer.estimate() is None:
            return "no depth estimate"
        self._manoeuvre, self._manoeuvre_t0 = Excitation(plan), now
        self._emit("manoeuvre", f"manoeuvre {plan.kind} {plan.duration_s:g} s in "
                                f"{plan.band_top_m:g}-{plan.band_bottom_m:g} m", 5)
        return None

    def stop_manoeuvre(self, now: float, why: str = "stopped by the operator") -> bool:
        """End the manoeuvre and hold the current depth; False when none was flying."""
        self._now = now
        return self._end_manoeuvre(why)

    @property
    def manoeuvre_active(self) -> bool:
        """Whether the identification manoeuvre drives the thrusters."""
        return self._manoeuvre is not None

    def _end_manoeuvre(self, why: str, severity: int = 5) -> bool:
        if self._manoeuvre is None:
            return False
        elapsed = self._now - self._manoeuvre_t0
        self._manoeuvre = None
        est = self.observer.estimate()
        if self.engaged and est is not None and self.frame == "depth":
            self._targets.depth = clamp_target(self.settings.safety, "depth", est.z)[0]
            self._targets.velocity_ff = self._targets.accel_ff = 0.0
            self._bumpless(self.applied_thrust)
        self._emit("manoeuvre", f"manoeuvre {why} after {elapsed:.0f} s"[:50], severity)
        return True

    def _governed(self, wanted: float, env: Directive) -> tuple[float, int]:
        """The thrust the thrusters can give (with its saturation bits), braked to the
        envelope's speed-limit band [thrust_lo, thrust_hi]."""
        thr = self.settings.vehicle.thrusters
        applied, sat_bits = saturate_thrust(thr, wanted)
        if not env.thrust_lo <= applied <= env.thrust_hi:  # overspeed: brake to the limit
            applied = thr.saturate(min(max(applied, env.thrust_lo), env.thrust_hi))
        return applied, sat_bits

    def _manoeuvre_command(self, fb: Feedback, est: Estimate, bits: int,
                           env: Directive) -> tuple[Command, ReferenceState]:
        """The excitation's thrust, saturated and speed-braked like the controller's; the
        reference and controller track the vehicle so the hold after it is bumpless."""
        assert self._manoeuvre is not None and self.controller is not None
        thr = self.settings.vehicle.thrusters
        u = self._manoeuvre.command(self._now - self._manoeuvre_t0, est.z)
        applied, sat_bits = self._governed(thr.thrust(u), env)
        self.reference.reset(fb.y, fb.y_dot)
        self.controller.align(fb, applied)
        return (Command(thr.command(applied), applied, True,
                        bits | sat_bits | Reason.MANOEUVRE),
                ReferenceState(self.frame, fb.y, fb.y, fb.y_dot, 0.0))

    def set_mode(self, now: float, mode: Mode) -> str | None:
        """Select a controller; bumpless when engaged. Returns a refusal reason or None."""
        self._now = now
        if mode is Mode.OFF:
            self.disengage(now, "mode off")
            self.mode, self.controller = Mode.OFF, None
            self._emit("mode", "mode off", 5)
            return None
        if mode is Mode.ALTITUDE:
            est = self.observer.estimate()
            if self.engaged and (est is None or not est.altitude_healthy):
                return "no altimeter fix for altitude mode"
        if mode is not self.mode:
            self._end_manoeuvre("ended: mode changed")
            self._switch(mode)
        return None

    def _switch(self, mode: Mode, announce: bool = True) -> None:
        self.mode = mode
        self.controller = self._make(mode)
        if self.engaged:
            self._bumpless(self.applied_thrust)
        if announce:
            self._emit("mode", f"mode {mode.controller}", 5)

    def set_setpoint(self, now: float, sp: Setpoint) -> str | None:
        """Take a target; an altitude target selects altitude mode and a depth target in
        altitude mode selects the default depth controller. Refusal reason or None."""
        self._now = now
        refusal = target_allowed(self.settings.safety, sp.frame, sp.value)
        if refusal is not None:
            return refusal
        self._end_manoeuvre("ended: new setpoint")
        if sp.frame == "altitude":
            if self.mode is not Mode.ALTITUDE:
                refusal = self.set_mode(now, Mode.ALTITUDE)
                if refusal is not None:
                    return refusal
            self._targets.altitude = sp.value
        else:
            if self.mode in (Mode.ALTITUDE, Mode.OFF):
                self._switch(self._default_depth_mode())
            self._targets.depth = sp.value
        tg = self._targets
        tg.velocity_ff = tg.observed_feed_forward(now, sp.frame, sp.value, sp.velocity)
        tg.accel_ff = sp.acceleration or 0.0
        tg.set_t, tg.set_frame, tg.set_value = now, sp.frame, sp.value
        return None

    @property
    def frame(self) -> Frame:
        """The frame the current mode regulates."""
        return self.mode.frame

    def target(self) -> float | None:
        """The current target in the current frame."""
        return self._targets.altitude if self.frame == "altitude" else self._targets.depth

    # -- the tick ---------------------------------------------------------------------------
    def _feedback(self, est: Estimate) -> Feedback | None:
        ref = self.reference
        if self.frame == "depth":
            return Feedback(ref.r, ref.r_dot, ref.r_ddot, est.z, est.w, est.delta)
        h_dot = self.observer.altitude_rate()
        if est.altitude is None or h_dot is None:
            return None
        return Feedback(ref.r, ref.r_dot, ref.r_ddot, est.altitude, h_dot, est.delta)

    def _bumpless(self, thrust: float) -> None:
        """Reference from where the vehicle is, controller output equal to `thrust`."""
        est = self.observer.estimate()
        if est is None:
            return
        if self.frame == "depth":
            self.reference.reset(est.z, est.w)
            if self._targets.depth is None:
                self._targets.depth = clamp_target(self.settings.safety, "depth", est.z)[0]
        elif est.altitude is not None:
            self.reference.reset(est.altitude, -est.w)
            if self._targets.altitude is None:
                self._targets.altitude = clamp_target(
                    self.settings.safety, "altitude", est.altitude)[0]
        fb = self._feedback(est)
        if fb is not None and self.controller is not None:
            self.controller.align(fb, thrust)

    def _ingest(self, inputs: TickInputs) -> int:
        """Feed the samples to the observer in time order; returns Reason bits seen."""
        bits = 0
        obs = self.observer
        floor = obs.floor_channel
        suspect = floor.floor_suspect
        no_return = NO_RETURN_FRACTION * self.settings.observer.altimeter_max_m
        for m in sorted(inputs.measurements, key=lambda m: m.t):
            lo, hi = DEPTH_PLAUSIBLE if m.kind == "depth" else (ALTITUDE_PLAUSIBLE[0],
                                                                no_return)
            ok = m.valid and math.isfinite(m.value) and lo <= m.value <= hi
            if m.kind == "depth":
                if not ok:
                    bits |= Reason.DEPTH_INVALID
                    obs.depth.primary.rejected += 1
                    continue
                self._watch_depth(m.t, m.value)
                before = obs.depth.resets
                if not obs.add_depth(m.t, m.value, self.applied_thrust):
                    bits |= Reason.DEPTH_INVALID
                if obs.depth.resets != before:
                    self._emit("observer_reset",
                               "observer reset: depth jumped, filter restarted", 4)
            else:
                if not ok:
                    obs.altitude_stats.rejected += 1
                    continue
                if self._altimeter_frozen(m.value):
                    obs.altitude_stats.rejected += 1
                    continue
                resets = floor.floor_resets
                if obs.add_altitude(m.t, m.value, self.applied_thrust):
                    self._last_altitude = m.value
                if floor.floor_resets != resets:
                    self._emit("floor_reset", f"floor reset: altimeter jump "
                                              f"{floor.last_jump_m:+.1f} m confirmed", 4)
        if floor.floor_suspect and not suspect:
            self._emit("floor_suspect", "altimeter disagrees with the floor: floor held", 4)
        if floor.floor_suspect:
            bits |= Reason.FLOOR_SUSPECT
        return bits

    def _altimeter_frozen(self, h: float) -> bool:
        """An echo-sounder reading identical to the last while the depth estimate moved
        `frozen_travel_m`: a stuck sounder, whose readings would drag the floor along with
        the vehicle (a floor that follows the vehicle down is a dive into the real one)."""
        w = self._alt_watch
        est = self.observer.estimate()
        z = est.z if est is not None else None
        if h != w.last_value or z is None or w.changed_z is None:
            w.last_value, w.changed_z = h, z
            if w.frozen:
                w.frozen = False
                self._emit("altimeter", "altimeter readings change again", 5)
            return False
        if abs(z - w.changed_z) > self.settings.safety.frozen_travel_m and not w.frozen:
            w.frozen = True
            self._emit("altimeter", "altimeter frozen: readings ignored", 4)
        return w.frozen

    def _watch_depth(self, t: float, z: float) -> None:
        w = self._watch
        w.last_t = t if w.last_t is None else max(w.last_t, t)
        if w.last_value is None or z != w.last_value:
            w.last_value, w.changed_t, w.thrust_acted = z, t, False
            est = self.observer.estimate()
            w.model_w, w.model_travel = (est.w if est is not None else 0.0), 0.0
            w.delta0 = est.delta if est is not None else self.settings.vehicle.model.delta

    def _frozen(self, now: float, dt: float) -> bool:
        """Identical depth readings while thrust acted for `depth_frozen_s`, or while the
        heave model moved the vehicle `frozen_travel_m`: a stuck sensor must not blind the
        controller for ten seconds of full thrust. The model (SPEC §2 with the observer's δ̂)
        starts at the estimated speed and is driven by the applied thrust; a vehicle pinned
        at the surface by its buoyancy is left to the `depth_frozen_s` rule."""
        w = self._watch
        t_full = self.settings.vehicle.thrusters.t_max
        if abs(self.applied_thrust) > FROZEN_THRUST_FRACTION * t_full:
            w.thrust_acted = True
        if w.changed_t is not None and dt > 0.0:
            m = self.settings.vehicle.model
            v = w.model_w
            v += (m.alpha * v + m.beta * v * abs(v) + m.gamma * self.applied_thrust
                  + w.delta0) * dt
            w.model_travel += (w.model_w + v) * dt / 2.0
            w.model_w = v
        at_surface = w.last_value is not None and w.last_value <= AT_SURFACE_M
        return (self.engaged and w.changed_t is not None and (
            (abs(w.model_travel) > self.settings.safety.frozen_travel_m and not at_surface)
            or (w.thrust_acted and now - w.changed_t > self.settings.safety.depth_frozen_s)))

    def tick(self, inputs: TickInputs) -> TickOutput:
        """One control step at time `inputs.now`."""
        now = inputs.now
        self._now = now
        dt = 0.0 if self._last_t is None else max(now - self._last_t, 0.0)
        self._last_t = now
        s = self.settings
        resets = self.observer.depth.resets
        bits = self._ingest(inputs)
        self.observer.advance_to(now, self.applied_thrust)
        est = self.observer.estimate()

        health = health_reasons(s.safety, now, est, self._watch.last_t, inputs.autopilot)
        health |= inputs.faults | self._runtime_health(inputs)
        if self.observer.depth.resets != resets:  # innovations gated too long: diverged
            health |= Reason.OBSERVER_UNHEALTHY
        if self._frozen(now, dt):
            health |= Reason.DEPTH_FROZEN
        if self.engaged and health & FAILSAFE:
            self.latched = health & FAILSAFE
            self.engaged = False
            self._end_manoeuvre("aborted: failsafe", 4)
            self._emit("failsafe", "failsafe: " + ", ".join(Reason.names(self.latched)), 2)
        bits |= health

        if self.engaged and self.mode is Mode.ALTITUDE and (est is None
                                                            or not est.altitude_healthy):
            bits |= Reason.ALTITUDE_LOST
            self._targets.depth = est.z if est is not None else self._targets.depth
            self._switch(Mode.DEPTH_PRECISE, announce=False)
            self._emit("fallback", "altimeter lost: holding current depth", 4)

        env = self.envelope.step(View(self.engaged, self.frame, self.target(), est,
                                      inputs.faults))
        self._pending.extend(Event(now, n.code, n.text, n.severity) for n in env.notices)
        if env.target is not None and env.target[0] == "depth" and self.frame == "altitude":
            self._switch(self._default_depth_mode(), announce=False)  # surface from altitude
        bits |= env.reasons
        command, ref_state = self._control(dt, est, bits, env)
        self.applied_thrust = command.thrust_n
        record = TelemetryRecord(
            t=now, mode=int(self.mode), engaged=self.engaged,
            depth=self._watch.last_value, altitude=self._last_altitude, estimate=est,
            reference=ref_state, thrust_n=command.thrust_n, rpm_pct=command.rpm_pct,
            reasons=command.reasons | self.latched,
            depth_rejected=self.observer.depth.primary.rejected,
            altitude_rejected=self.observer.altitude_stats.rejected)
        events, self._pending = tuple(self._pending), []
        return TickOutput(command, record, events)

    def _runtime_health(self, inputs: TickInputs) -> int:
        """Faults the core derives from what the runtime reports: ticks that missed
        `overrun_limit` periods in a row, and the autopilot's mode changing under us."""
        bits = 0
        period = 1.0 / self.settings.mavlink.tick_hz
        if inputs.late_s > period:
            self._missed_ticks += int(inputs.late_s / period)
        else:
            self._missed_ticks = 0
        if self._missed_ticks >= self.settings.safety.overrun_limit:
            bits |= Reason.TICK_OVERRUN
        ap = inputs.autopilot
        if self.engaged and ap is not None and ap.mode is not None:
            if self._ap_mode is None:
                self._ap_mode = ap.mode
            elif ap.mode != self._ap_mode:
                bits |= Reason.AUTOPILOT_MODE
        return bits

    def _control(self, dt: float, est: Estimate | None, bits: int,
                 env: Directive) -> tuple[Command, ReferenceState | None]:
        s = self.settings
        fb = self._feedback(est) if est is not None else None
        if not self.engaged or self.controller is None or fb is None:
            if est is not None and fb is not None:  # track the vehicle for a bumpless engage
                self.reference.reset(fb.y, fb.y_dot)
            target = self.target()
            ref = None if fb is None else ReferenceState(
                self.frame, target if target is not None else fb.y,
                self.reference.r, self.reference.r_dot, self.reference.r_ddot)
            return Command(0.0, 0.0, False, bits | Reason.NOT_ENGAGED), ref
        if env.thrust is not None:  # the envelope owns the thrusters (surfacing)
            self._end_manoeuvre("aborted: envelope breach", 4)
            self.reference.reset(fb.y, fb.y_dot)
            applied, sat_bits = saturate_thrust(s.vehicle.thrusters, env.thrust)
            return (Command(s.vehicle.thrusters.command(applied), applied, True,
                            bits | sat_bits),
                    ReferenceState(self.frame, fb.y, fb.y, fb.y_dot, 0.0))
        if self._manoeuvre is not None:
            if env.target is not None:  # e.g. bottom clearance: the envelope takes over
                self._end_manoeuvre("aborted: envelope holds clearance", 4)
            elif self._manoeuvre.done(self._now - self._manoeuvre_t0):
                self._end_manoeuvre("complete")
            elif est is not None:
                return self._manoeuvre_command(fb, est, bits, env)
        target = env.target[1] if env.target is not None else self.target()
        if target is None:
            target = fb.y
        target, clamp_bits = clamp_target(s.safety, self.frame, target)
        if env.restart_reference is not None:  # a breach: jump to the clearance, at rest
            self.reference.reset(env.restart_reference, 0.0)
        fresh = self._now - self._targets.set_t <= FEED_FORWARD_HOLD_S
        self.reference.step(dt, target, self._targets.velocity_ff
                            if fresh and not env.target else 0.0)
        fb = self._feedback(est) if est is not None else None
        assert fb is not None
        wanted = self.controller.thrust(fb)
        applied, sat_bits = self._governed(wanted, env)
        self.controller.advance(fb, wanted if math.isfinite(wanted) else applied, applied, dt)
        rpm = s.vehicle.thrusters.command(applied)
        ref = ReferenceState(self.frame, target, self.reference.r, self.reference.r_dot,
                             self.reference.r_ddot)
        return Command(rpm, applied, True, bits | clamp_bits | sat_bits), ref
