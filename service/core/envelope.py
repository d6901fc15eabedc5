"""The safety envelope: max depth, min altitude / bottom clearance, max vertical speed, and the
ground-station-lost action — what overrides the controllers while engaged, and when it lets go.

Pure and clock-free: `Envelope.step` takes the core's view of one tick and returns a
`Directive` the tick applies (a target or thrust override, thrust bounds, reasons, notices).
Each rule is a small latch with hysteresis, so a reading that hovers at a limit never makes
the vehicle or the operator's screen chatter:

- max depth: ẑ > max_depth → climb (upward thrust only, ascent speed regulated to
  surface_speed_mps, thrusters saturated) until ẑ < max_depth − surface_margin, then neutral;
  sinking past max_depth again climbs again. Latched until acknowledged; acknowledging is
  refused while still climbing, and control resumes holding the depth the vehicle is at.
- min altitude: with a valid floor estimate, ĥ < min_altitude is a breach — the reference
  jumps to the clearance min_altitude + altitude_hysteresis at rest, the target is at least
  that clearance, and while breached the thrust is bounded to what climbs at
  max_vertical_speed (a floor rising under the vehicle outruns the reference's limits). In
  depth mode a depth target whose altitude f − target is below min_altitude starts the same
  bottom-clearance hold without a breach. The hold lets go once the operator's target is
  itself clear by the hysteresis (or on acknowledgement); while the altimeter is lost the
  last clearance depth stays a ceiling.
- max vertical speed: |ŵ| > max_vertical_speed bounds the thrust to what brakes the motion
  back to the limit (the law keeps control inside the bound; anti-windup sees the bound).
- surface guard: rising toward the surface while the target is below it, the thrust is bounded
  below by what stops the ascent at the stop depth min(SURFACE_GUARD_M, target / 2) — a
  braking curve, engaged once stopping there needs SURFACE_BRAKE_SHARE of the believed
  vehicle's downward acceleration at rest, then braking at exactly the deceleration that stops
  on it (a push, an overshooting law, or a reference still carrying a climb must not broach
  the vehicle: no broach unless commanded).
- floor guard: descending toward the believed floor, the thrust is bounded above by what
  stops the descent at the stop altitude — FLOOR_MARGIN_SHARE of altitude_hysteresis above
  min_altitude, or the target's altitude if lower — FLOOR_LEAD_S of travel sooner (the loop's
  lag): the surface guard's braking curve, mirrored, engaged once stopping needs
  SURFACE_BRAKE_SHARE of the upward capability, and at the stop altitude no descent at all;
  so an open-loop thrust (the identification manoeuvre), a push or an overshoot cannot carry
  the vehicle below min altitude.
- ground station lost (GCS_LOST supplied by the runtime): continue, hold where the vehicle is,
  or surface (depth target 0 m), per `gcs_lost_action`; hold and surface stay until the link
  is back and the operator acknowledges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mypy_extensions import mypyc_attr

from config.frozen import Frozen
from config.settings import SafetySettings
from config.types import Estimate, Frame, Reason
from config.vehicle import HeaveModel, ThrusterCurve

SPEED_TAU_S = 1.0  # time constant of the speed regulation used by surfacing and braking
OVERSPEED_REARM = 0.8  # an overspeed notice re-arms below this share of the limit
SURFACE_GUARD_M = 0.5  # an ascent toward a deeper target is stopped this deep (at most)
SURFACE_BRAKE_SHARE = 0.5  # the guard brakes once stopping needs this share of the capability
SURFACE_NEAR_M = 0.02  # closer to the stop depth than this, the braking is that of 2 cm
FLOOR_LEAD_S = 0.5  # the floor guard brakes as if this much later: thrust lag, command delay,
# depth latency and the observer's lag, carried at the descent speed (a 0.8 m/s descent: 0.4 m)
FLOOR_MARGIN_SHARE = 0.5  # ... and stops this share of altitude_hysteresis above min_altitude
# (the estimate's error: the shipped 0.5 m hysteresis stops a fast descent at 1.25 m for 1 m)


@dataclass(frozen=True)
class Notice(Frozen):
    """Something the operator must be told; the tick turns it into an Event."""

    code: str
    text: str  # ≤ 50 characters fit one STATUSTEXT
    severity: int  # MAV_SEVERITY: 2 critical, 4 warning, 5 notice


@dataclass(frozen=True)
class Directive(Frozen):
    """What the envelope makes of one tick; fields left at their defaults change nothing."""

    reasons: int = 0  # Reason bits the envelope asserts this tick (latched ones included)
    target: tuple[Frame, float] | None = None  # replaces the operator's target
    thrust: float | None = None  # replaces the controller's thrust (N)
    thrust_lo: float = -math.inf  # bounds on the controller's thrust (N)
    thrust_hi: float = math.inf
    restart_reference: float | None = None  # a breach: the reference jumps here, at rest
    at_floor_stop: bool = False  # the floor guard holds a descent at its stop altitude
    notices: tuple[Notice, ...] = ()


@dataclass(frozen=True)
class View(Frozen):
    """The core's view of one tick, as the envelope needs it."""

    engaged: bool
    frame: Frame  # what the current mode regulates
    target: float | None  # operator target in that frame
    estimate: Estimate | None
    faults: int = 0  # runtime-supplied Reason bits (GCS_LOST among them)


def floor_depth(est: Estimate) -> float | None:
    """Depth of the sea floor under the vehicle, when the altimeter is trusted."""
    if not est.altitude_healthy or est.altitude is None:
        return None
    return est.z + est.altitude


def speed_thrust(model: HeaveModel, est: Estimate, w_want: float) -> float:
    """Thrust (N) that drives the heave speed to `w_want` with time constant SPEED_TAU_S,
    cancelling drag and the δ̂ estimate (the model of SPEC §2 solved for T)."""
    a_want = (w_want - est.w) / SPEED_TAU_S
    w = est.w
    return (a_want - model.alpha * w - model.beta * w * abs(w) - est.delta) / model.gamma


def brake_thrust(model: HeaveModel, est: Estimate, gap: float, full_thrust: float,
                 braking: bool) -> float | None:
    """The surface and floor guards' braking curve: the thrust that stops the motion ŵ
    within `gap` metres, or None while no braking is needed. Stopping within d from speed w
    needs w²/2d; from the moment that is SURFACE_BRAKE_SHARE of what `full_thrust` (the
    thrusters' limit against the motion) gives at rest, the thrust gives that deceleration
    (drag and δ̂ included), which then stays constant (`braking`: already on the curve);
    within SURFACE_NEAR_M of the stop no motion toward it at all."""
    w = est.w
    toward = 1.0 if w > 0.0 else -1.0  # +1 descending toward the floor, -1 rising
    need = w * w / (2.0 * max(gap, SURFACE_NEAR_M))
    if gap <= SURFACE_NEAR_M:  # at the stop: no motion toward it at all
        need = max(need, abs(w) / SPEED_TAU_S)
    elif not braking:
        capability = -toward * (model.gamma * full_thrust + est.delta)
        if need < SURFACE_BRAKE_SHARE * capability:
            return None
    return (-toward * need - model.alpha * w - model.beta * w * abs(w)
            - est.delta) / model.gamma


@mypyc_attr(serializable=True)
@dataclass
class _Surfacing:
    active: bool = False
    climbing: bool = False


@mypyc_attr(serializable=True)
@dataclass
class _Clearance:
    active: bool = False
    breach: bool = False  # ĥ < min altitude right now
    depth_ceiling: float | None = None  # deepest depth that keeps the clearance (last valid)


@mypyc_attr(serializable=True)
@dataclass
class _Gcs:
    lost: bool = False
    action_latched: bool = False  # hold / surface in force until acknowledged
    hold: tuple[Frame, float] | None = None


@mypyc_attr(serializable=True)
@dataclass
class Envelope:
    """The envelope's latches; one instance lives in the ControlCore."""

    settings: SafetySettings
    model: HeaveModel
    thrusters: ThrusterCurve
    _surf: _Surfacing = field(default_factory=_Surfacing)
    _clear: _Clearance = field(default_factory=_Clearance)
    _gcs: _Gcs = field(default_factory=_Gcs)
    _overspeed: bool = False
    _surface_braking: bool = False  # the surface guard is on its braking curve
    _floor_braking: bool = False  # the floor guard is on its braking curve
    _notices: list[Notice] = field(default_factory=list)

    # -- operator ------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every latch (a fresh engage re-evaluates the envelope from scratch)."""
        lost = self._gcs.lost
        self._surf, self._clear, self._gcs = _Surfacing(), _Clearance(), _Gcs(lost=lost)
        self._overspeed = self._surface_braking = self._floor_braking = False

    def acknowledge(self, view: View) -> tuple[str | None, bool]:
        """The operator's acknowledgement: (refusal, resume_here). A refusal names the cause
        that has not cleared; resume_here asks the core to hold the current depth."""
        if self._surf.climbing:
            return (f"max depth breach: still surfacing to "
                    f"{self.settings.max_depth_m - self.settings.surface_margin_m:g} m"), False
        if view.faults & Reason.GCS_LOST:
            return "ground station still lost", False
        resume = self._surf.active or self._gcs.action_latched
        had = self.latched()
        self._surf = _Surfacing()
        self._gcs = _Gcs(lost=False)
        est = view.estimate
        if self._clear.active and est is not None and est.altitude is not None \
                and est.altitude >= self.settings.min_altitude_m:
            self._clear = _Clearance()
        if had:
            self._notice("ack", "acknowledged: " + ", ".join(Reason.names(had)), 5)
        return None, resume

    def latched(self) -> int:
        """Reason bits of the latches in force (for engage refusals and telemetry)."""
        bits = 0
        if self._surf.active:
            bits |= Reason.MAX_DEPTH_BREACH
        if self._clear.active:
            bits |= Reason.BOTTOM_CLEARANCE
        if self._clear.breach:
            bits |= Reason.MIN_ALTITUDE_BREACH
        if self._gcs.lost or self._gcs.action_latched:
            bits |= Reason.GCS_LOST
        return bits

    # -- the tick ------------------------------------------------------------------------
    def _notice(self, code: str, text: str, severity: int) -> None:
        self._notices.append(Notice(code, text[:50], severity))

    def step(self, view: View) -> Directive:
        """Evaluate every rule for one tick and say what overrides the controllers."""
        self._track_gcs(view)
        est = view.estimate
        if not view.engaged or est is None:
            if not view.engaged:
                self.reset()
            return Directive(reasons=self.latched(), notices=self._take_notices())
        target = self._gcs_target(view)
        thrust = self._surface(est)
        c_target, restart = self._clearance(view, est, target)
        if c_target is not None:
            target = c_target
        lo, hi = self._speed_bounds(est)
        at_floor_stop = False
        if self._clear.breach:  # climb now: the reference's gentle limits are no escape
            climb = speed_thrust(self.model, est, -self.settings.max_vertical_speed_mps)
            hi = max(lo, min(hi, climb))
        else:  # rising into the surface toward a deeper target: brake to stop short of it
            guard = self._surface_guard(view, est, target)
            if guard is not None:
                lo = min(hi, max(lo, guard))
            cap, at_floor_stop = self._floor_guard(view, est, target)  # stop above the floor
            if cap is not None:
                hi = max(lo, min(hi, cap))
        return Directive(
            reasons=self.latched() | (Reason.OVERSPEED if self._overspeed else 0),
            target=target, thrust=thrust, thrust_lo=lo, thrust_hi=hi,
            restart_reference=restart, at_floor_stop=at_floor_stop,
            notices=self._take_notices())

    def _take_notices(self) -> tuple[Notice, ...]:
        """The notices of this tick (and forget them); most ticks have none."""
        if not self._notices:
            return ()
        notices, self._notices = tuple(self._notices), []
        return notices

    def _surface(self, est: Estimate) -> float | None:
        """Max-depth rule: the climb thrust while surfacing, 0 (neutral) after it, or None."""
        s, st = self.settings, self._surf
        if est.z > s.max_depth_m and not st.climbing:
            st.active = st.climbing = True
            self._notice("max_depth", f"max depth {s.max_depth_m:g} m breached: surfacing", 2)
        elif st.climbing and est.z < s.max_depth_m - s.surface_margin_m:
            st.climbing = False
            self._notice("max_depth", f"above {s.max_depth_m - s.surface_margin_m:g} m: "
                                      "neutral, ack to resume", 4)
        if not st.active:
            return None
        if not st.climbing:
            return 0.0
        w_up = -min(s.surface_speed_mps, s.max_vertical_speed_mps)
        t = speed_thrust(self.model, est, w_up)
        return min(self.thrusters.saturate(t), 0.0)  # upward only, within the thrusters

    def _clearance(self, view: View, est: Estimate,
                   target: tuple[Frame, float] | None
                   ) -> tuple[tuple[Frame, float] | None, float | None]:
        """Min-altitude rule and bottom-clearance hold: the target override, and on a breach
        the clearance point the reference jumps to (in the controlled frame)."""
        s, c = self.settings, self._clear
        keep = s.min_altitude_m + s.altitude_hysteresis_m  # the clearance the hold keeps
        floor = floor_depth(est)
        frame, wanted = target if target is not None else (view.frame, view.target)
        restart = None
        if floor is None:  # no floor: keep the last clearance depth as a ceiling, if holding
            c.breach = False
            if c.active and c.depth_ceiling is not None and frame == "depth":
                value = c.depth_ceiling if wanted is None else min(wanted, c.depth_ceiling)
                return ("depth", value), None
            return None, None
        h = floor - est.z
        wanted_h = None if wanted is None else (wanted if frame == "altitude" else floor - wanted)
        breach = h < s.min_altitude_m
        if breach and not c.breach:
            restart = keep if frame == "altitude" else floor - keep
            self._notice("min_altitude", f"altitude {h:.1f} m < {s.min_altitude_m:g} m: "
                                         "climbing", 2)
        c.breach = breach
        if not c.active and (breach or (frame == "depth" and wanted_h is not None
                                        and wanted_h < s.min_altitude_m)):
            c.active = True
            self._notice("clearance", f"bottom clearance hold at {keep:g} m altitude", 4)
        elif c.active and not breach and wanted_h is not None and wanted_h >= keep:
            c.active = False
            self._notice("clearance", "bottom clearance released", 5)
        if not c.active:
            c.depth_ceiling = None
            return None, restart
        c.depth_ceiling = floor - keep
        if frame == "altitude":
            return ("altitude", keep if wanted is None else max(wanted, keep)), restart
        return ("depth", c.depth_ceiling if wanted is None
                else min(wanted, c.depth_ceiling)), restart

    def _surface_guard(self, view: View, est: Estimate,
                       target: tuple[Frame, float] | None) -> float | None:
        """The least thrust that stops an ascent at the stop depth above a target (the
        operator's, or the envelope's own) that is below the surface; None while no braking
        is needed. The braking curve: stopping within d from speed w needs w²/2d; from the
        moment that is SURFACE_BRAKE_SHARE of what full downward thrust gives at rest, the
        thrust gives that deceleration (drag and δ̂ included), which then stays constant."""
        self._surface_braking &= est.w < 0.0
        if est.w >= 0.0:
            return None
        frame, wanted = target if target is not None else (view.frame, view.target)
        depth = None if wanted is None else wanted if frame == "depth" else (
            None if est.altitude is None else est.z + est.altitude - wanted)
        if depth is None or depth <= 0.0:  # no target, or the surface was asked for
            self._surface_braking = False
            return None
        stop = min(SURFACE_GUARD_M, 0.5 * depth)
        thrust = brake_thrust(self.model, est, est.z - stop, self.thrusters.t_max,
                              self._surface_braking)
        self._surface_braking = thrust is not None  # on the curve until the ascent stops
        return thrust

    def _floor_guard(self, view: View, est: Estimate,
                     target: tuple[Frame, float] | None) -> tuple[float | None, bool]:
        """The most downward thrust that stops a descent at the stop altitude over the
        believed floor — FLOOR_MARGIN_SHARE of the hysteresis above min_altitude, or the
        target's own altitude if that is lower (never below min_altitude) — FLOOR_LEAD_S of
        travel early; None while no braking is needed (no trusted floor, not descending, or
        stopping there needs less than SURFACE_BRAKE_SHARE of what full upward thrust gives
        at rest), and whether the vehicle is at the stop altitude, where no descent is let
        through at all (an open-loop push, the manoeuvre, cannot creep on down). The surface
        guard's braking curve (`brake_thrust`), mirrored."""
        self._floor_braking &= est.w > 0.0
        floor = floor_depth(est)
        if floor is None or est.w <= 0.0:
            return None, False
        s, w = self.settings, est.w
        stop_h = s.min_altitude_m + FLOOR_MARGIN_SHARE * s.altitude_hysteresis_m
        frame, wanted = target if target is not None else (view.frame, view.target)
        if wanted is not None:
            wanted_h = wanted if frame == "altitude" else floor - wanted
            stop_h = max(s.min_altitude_m, min(stop_h, wanted_h))
        gap = floor - stop_h - est.z - w * FLOOR_LEAD_S
        thrust = brake_thrust(self.model, est, gap, self.thrusters.t_min, self._floor_braking)
        self._floor_braking = thrust is not None  # on the curve until the descent stops
        return thrust, thrust is not None and gap <= SURFACE_NEAR_M

    def _speed_bounds(self, est: Estimate) -> tuple[float, float]:
        """Max-vertical-speed rule: thrust bounds that brake |ŵ| back to the limit."""
        v = self.settings.max_vertical_speed_mps
        over = abs(est.w) > v
        if over and not self._overspeed:
            self._notice("overspeed", f"vertical speed {est.w:+.2f} m/s over {v:g}: braking", 4)
        if over:
            self._overspeed = True
        elif abs(est.w) <= OVERSPEED_REARM * v:
            self._overspeed = False
        if not over:
            return -math.inf, math.inf
        brake = speed_thrust(self.model, est, math.copysign(v, est.w))
        return (brake, math.inf) if est.w < 0 else (-math.inf, brake)

    # -- ground station ------------------------------------------------------------------
    def _track_gcs(self, view: View) -> None:
        lost = bool(view.faults & Reason.GCS_LOST)
        g, action = self._gcs, self.settings.gcs_lost_action
        if lost and not g.lost:
            what = {"continue": "continuing", "hold": "holding here",
                    "surface": "surfacing"}[action]
            self._notice("gcs_lost", f"ground station lost: {what}", 4)
            if view.engaged and action != "continue":
                g.action_latched = True
                g.hold = self._hold_point(view) if action == "hold" else ("depth", 0.0)
        elif g.lost and not lost:
            self._notice("gcs_back", "ground station back" + (": ack to resume" if
                                                            g.action_latched else ""), 5)
        g.lost = lost

    def _hold_point(self, view: View) -> tuple[Frame, float] | None:
        est = view.estimate
        if est is None:
            return None
        if view.frame == "altitude" and est.altitude is not None:
            return "altitude", max(est.altitude, self.settings.min_altitude_m)
        return "depth", min(max(est.z, 0.0), self.settings.max_depth_m)

    def _gcs_target(self, view: View) -> tuple[Frame, float] | None:
        g = self._gcs
        if not g.action_latched:
            return None
        if self.settings.gcs_lost_action == "hold" and (g.hold is None
                                                         or g.hold[0] != view.frame):
            g.hold = self._hold_point(view)  # no estimate when lost, or the mode fell back
        return g.hold
