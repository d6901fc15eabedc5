"""The safety envelope, rule by rule, with the real ControlCore against a simple heave plant:
max depth surfacing, min altitude and the bottom-clearance hold with its hysteresis, max
vertical speed, the ground-station-lost actions, acknowledgement, and the faults the core
derives from the runtime's reports (tick overrun, autopilot mode change, observer divergence).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from config.load import with_overrides
from config.settings import SafetySettings, Settings
from config.types import AutopilotView, Estimate, Measurement, Mode, Reason, Setpoint
from config.vehicle import HeaveModel, ThrusterCurve
from service.core.envelope import Envelope, View, speed_thrust
from service.core.tick import ControlCore, TickInputs, TickOutput

CURVE = ThrusterCurve()


class Plant:
    """The core against a noise-free heave plant: 100 Hz physics, 10 Hz ticks, a floor."""

    def __init__(self, overrides: dict[str, object] | None = None, z0: float = 2.0,
                 floor: float | Callable[[float], float] = 30.0,
                 truth: HeaveModel | None = None) -> None:
        self.core = ControlCore(with_overrides(Settings(), overrides or {}))
        self.truth = truth or HeaveModel()
        self.z, self.w, self.t = z0, 0.0, 0.0
        self.floor: Callable[[float], float] = floor if callable(floor) else (lambda _t: floor)
        self.altimeter = True
        self.push = 0.0  # extra acceleration (m/s², positive down): a disturbance
        self.faults = 0
        self.late_s = 0.0
        self.autopilot: AutopilotView | None = None
        self.outputs: list[TickOutput] = []
        self.track: list[tuple[float, float, float]] = []  # (t, z, w) at each tick

    def run(self, seconds: float) -> TickOutput:
        """Advance `seconds` of closed loop; returns the last tick's output."""
        out = None
        for _ in range(round(seconds * 10)):
            meas = [Measurement(self.t, "depth", self.z)]
            if self.altimeter:
                meas.append(Measurement(self.t, "altitude", self.floor(self.t) - self.z))
            ap = self.autopilot
            if ap is not None:
                ap = AutopilotView(self.t, ap.armed, ap.mode)
            out = self.core.tick(TickInputs(self.t, tuple(meas), ap, self.faults, self.late_s))
            self.outputs.append(out)
            self.track.append((self.t, self.z, self.w))
            for _ in range(10):
                a = self.truth.acceleration(self.w, out.command.thrust_n) + self.push
                self.w += a * 0.01
                self.z += self.w * 0.01
                if self.z <= 0.0:
                    self.z, self.w = 0.0, max(self.w, 0.0)
                if self.z >= self.floor(self.t):
                    self.z, self.w = self.floor(self.t), min(self.w, 0.0)
            self.t += 0.1
        assert out is not None
        return out

    def engage(self, target: float | None = None, frame: str = "depth") -> None:
        """Settle, engage and (optionally) command a target."""
        self.run(1.0)
        ap = None if self.autopilot is None else AutopilotView(self.t, True,
                                                               self.autopilot.mode)
        assert self.core.engage(self.t, ap) is None
        if target is not None:
            assert self.core.set_setpoint(self.t, Setpoint(frame, target)) is None  # type: ignore[arg-type]

    def codes(self, since: int = 0) -> list[str]:
        """Event codes emitted since output index `since`."""
        return [e.code for o in self.outputs[since:] for e in o.events]

    def texts(self, since: int = 0) -> list[str]:
        """Event texts emitted since output index `since`."""
        return [e.text for o in self.outputs[since:] for e in o.events]


def reasons(out: TickOutput) -> int:
    """Reason bits the operator sees for a tick (the telemetry record's)."""
    return out.record.reasons


# -- max depth ---------------------------------------------------------------------------

def breach_max_depth(p: Plant, push: float = 0.5) -> int:
    """Hold near max depth, then push the vehicle down through it; returns the output index
    of the first breach tick."""
    p.engage(4.5)
    p.run(40.0)
    p.push = push
    start = len(p.outputs)
    for _ in range(300):
        out = p.run(0.1)
        if reasons(out) & Reason.MAX_DEPTH_BREACH:
            p.push = 0.0
            return len(p.outputs) - 1
    raise AssertionError(f"never breached; z = {p.z:.2f}, from {start}")


def test_max_depth_breach_climbs_with_upward_thrust_within_limits_then_neutral() -> None:
    p = Plant({"safety.max_depth_m": 5.0, "safety.surface_margin_m": 1.0})
    first = breach_max_depth(p)
    p.run(60.0)
    climb = p.outputs[first:]
    assert "max_depth" in p.codes(first)
    assert any("surfacing" in t for t in p.texts(first))
    assert next(e.severity for o in climb for e in o.events if e.code == "max_depth") == 2
    assert all(o.command.active and o.command.thrust_n <= 0.0 for o in climb)  # never down
    assert all(CURVE.t_min <= o.command.thrust_n for o in climb)
    assert all(reasons(o) & Reason.MAX_DEPTH_BREACH for o in climb)
    ascent = [w for (_, _, w) in p.track[first + 20:]]
    assert min(ascent) > -(0.3 + 0.1)  # surface_speed_mps, with a little overshoot
    assert p.z < 4.0  # shallower than max − margin ...
    last = p.outputs[-1].command
    assert last.active and last.thrust_n == 0.0 and last.rpm_pct == 0.0  # ... then neutral
    assert any("neutral" in t for t in p.texts(first))


def test_max_depth_ack_refused_while_climbing_then_resumes_holding_where_it_is() -> None:
    p = Plant({"safety.max_depth_m": 5.0, "safety.surface_margin_m": 1.0})
    breach_max_depth(p)
    p.run(0.5)
    refusal = p.core.engage(p.t)  # engaging while engaged acknowledges
    assert refusal is not None and "surfacing" in refusal
    p.run(60.0)
    assert p.core.engage(p.t) is None
    z_ack = p.z
    out = p.run(0.1)
    assert "ack" in p.codes(len(p.outputs) - 1)
    assert not reasons(out) & Reason.MAX_DEPTH_BREACH
    assert abs(out.command.thrust_n) < 0.5  # bumpless out of neutral
    p.run(40.0)
    assert abs(p.z - z_ack) < 0.3  # holds the depth it was acknowledged at, no dive back


def test_a_heavy_vehicle_sinking_again_past_max_depth_climbs_again() -> None:
    p = Plant({"safety.max_depth_m": 5.0, "safety.surface_margin_m": 0.5},
              truth=HeaveModel(delta=0.05))  # heavier than believed: neutral sinks
    first = breach_max_depth(p)
    p.run(120.0)
    assert p.codes(first).count("max_depth") >= 3  # breach, neutral, breach again …
    assert max(z for (_, z, _) in p.track[first + 50:]) < 5.3  # kept in a band at the limit


# -- min altitude and bottom clearance -----------------------------------------------------

def test_min_altitude_breach_in_altitude_mode_climbs_back_above_it() -> None:
    floor = [10.0]
    p = Plant({"safety.min_altitude_m": 1.0, "safety.altitude_hysteresis_m": 0.5},
              z0=6.0, floor=lambda _t: floor[0])
    p.engage(3.0, "altitude")
    p.run(40.0)
    assert p.core.mode is Mode.ALTITUDE
    floor[0] = 7.6  # a ledge: altitude drops to ~0.6 m
    start = len(p.outputs)
    p.run(30.0)
    seen = [reasons(o) for o in p.outputs[start:]]
    assert any(b & Reason.MIN_ALTITUDE_BREACH for b in seen)
    assert "min_altitude" in p.codes(start)
    assert not reasons(p.outputs[-1]) & Reason.MIN_ALTITUDE_BREACH
    assert floor[0] - p.z >= 1.0
    breach_at = next(i for i, b in enumerate(seen) if b & Reason.MIN_ALTITUDE_BREACH)
    climb = p.outputs[start + breach_at:start + breach_at + 5]
    assert all(o.command.thrust_n < 0.0 for o in climb)  # pushing up at once


def test_depth_mode_near_the_floor_holds_clearance_with_hysteresis() -> None:
    floor = [10.0]
    p = Plant({"safety.min_altitude_m": 1.0, "safety.altitude_hysteresis_m": 0.5},
              z0=5.0, floor=lambda _t: floor[0])
    p.engage(9.5)  # 0.5 m above the floor: too close
    p.run(60.0)
    assert reasons(p.outputs[-1]) & Reason.BOTTOM_CLEARANCE
    assert abs((floor[0] - p.z) - 1.5) < 0.1  # held at min_altitude + hysteresis
    assert "clearance" in p.codes()
    floor[0] = 10.8  # target altitude now 1.3 m: above min, inside the hysteresis band
    p.run(30.0)
    assert reasons(p.outputs[-1]) & Reason.BOTTOM_CLEARANCE  # still holding
    assert abs((floor[0] - p.z) - 1.5) < 0.1
    floor[0] = 11.2  # target altitude 1.7 m ≥ 1.5: clear by the hysteresis
    p.run(40.0)
    assert not reasons(p.outputs[-1]) & Reason.BOTTOM_CLEARANCE
    assert abs(p.z - 9.5) < 0.05  # back on the operator's depth
    assert any("released" in t for t in p.texts())


def test_floor_hovering_at_the_limit_does_not_chatter() -> None:
    p = Plant({"safety.min_altitude_m": 1.0, "safety.altitude_hysteresis_m": 0.5},
              z0=5.0, floor=lambda t: 10.0 + 0.2 * math.sin(0.7 * t))
    p.engage(9.0)  # target altitude 1.0 ± 0.2: right at the limit
    p.run(120.0)
    assert p.codes().count("clearance") <= 2  # entered once, maybe released once: no chatter
    assert min(p.floor(t) - z for (t, z, _) in p.track[200:]) > 0.9


def test_lost_altimeter_keeps_the_last_clearance_as_a_ceiling() -> None:
    p = Plant({"safety.min_altitude_m": 1.0, "safety.altitude_hysteresis_m": 0.5,
               "observer.max_altitude_coast_s": 1.0}, z0=5.0, floor=10.0)
    p.engage(9.8)
    p.run(60.0)
    held = p.z
    assert reasons(p.outputs[-1]) & Reason.BOTTOM_CLEARANCE
    p.altimeter = False
    p.run(30.0)
    assert abs(p.z - held) < 0.1  # does not descend to the target without seeing the floor
    assert reasons(p.outputs[-1]) & Reason.BOTTOM_CLEARANCE


# -- max vertical speed ---------------------------------------------------------------------

def test_overspeed_brakes_back_to_the_limit() -> None:
    p = Plant({"safety.max_vertical_speed_mps": 0.3}, z0=3.0)
    p.engage(3.0)
    p.run(20.0)
    p.w = 1.0  # a violent push downward
    start = len(p.outputs)
    p.run(1.0)
    first = next(o for o in p.outputs[start:] if reasons(o) & Reason.OVERSPEED)
    assert first.command.thrust_n < 0.0  # braking: thrust opposes the motion
    assert "overspeed" in p.codes(start)
    p.run(10.0)
    assert abs(p.w) < 0.3 and not reasons(p.outputs[-1]) & Reason.OVERSPEED
    assert p.codes(start).count("overspeed") == 1


def test_speed_bounds_never_push_further_in_the_direction_of_motion() -> None:
    s = SafetySettings(max_vertical_speed_mps=0.5)
    env = Envelope(s, HeaveModel(), CURVE)
    for w in (0.8, -0.8):
        est = Estimate(z=5.0, w=w, delta=HeaveModel().delta, z_std=0.01, healthy=True)
        d = env.step(View(True, "depth", 5.0, est))
        assert d.reasons & Reason.OVERSPEED
        bound = d.thrust_hi if w > 0 else d.thrust_lo
        assert (d.thrust_lo, d.thrust_hi)[w < 0] == (-math.inf, math.inf)[w < 0]
        # at the bound the vehicle still decelerates toward the limit
        assert HeaveModel().acceleration(w, bound) * w < 0.0


def test_speed_thrust_is_the_model_solved_for_thrust() -> None:
    m = HeaveModel()
    est = Estimate(z=1.0, w=0.2, delta=m.delta, z_std=0.01, healthy=True)
    t = speed_thrust(m, est, 0.2)  # keep the speed: zero acceleration
    assert m.acceleration(0.2, t) == pytest.approx(0.0, abs=1e-12)


# -- ground station lost ----------------------------------------------------------------------

def test_gcs_lost_continue_only_reports() -> None:
    p = Plant({"safety.gcs_lost_action": "continue"})
    p.engage(3.0)
    p.run(5.0)
    p.faults = Reason.GCS_LOST
    start = len(p.outputs)
    p.run(40.0)
    assert abs(p.z - 3.0) < 0.05 and p.outputs[-1].command.active
    assert reasons(p.outputs[-1]) & Reason.GCS_LOST
    assert "gcs_lost" in p.codes(start)
    p.faults = 0
    p.run(0.5)
    assert "gcs_back" in p.codes(start) and not reasons(p.outputs[-1]) & Reason.GCS_LOST


def test_gcs_lost_hold_freezes_the_profile_until_acknowledged() -> None:
    p = Plant({"safety.gcs_lost_action": "hold"})
    p.engage(6.0)
    p.run(8.0)  # on the way down
    p.faults = Reason.GCS_LOST
    p.run(0.1)
    z_lost = p.z
    p.core.set_setpoint(p.t, Setpoint("depth", 9.0))  # a profile keeps feeding setpoints
    p.run(40.0)
    assert abs(p.z - z_lost) < 0.6  # held near where the link was lost (braking distance)
    assert reasons(p.outputs[-1]) & Reason.GCS_LOST
    assert p.core.acknowledge(p.t, p.faults) is not None  # refused while still lost
    p.faults = 0
    p.run(5.0)
    assert reasons(p.outputs[-1]) & Reason.GCS_LOST  # latched until acknowledged
    assert p.core.engage(p.t) is None  # the operator acknowledges
    p.run(1.0)
    assert not reasons(p.outputs[-1]) & Reason.GCS_LOST
    held = p.z
    p.run(20.0)
    assert abs(p.z - held) < 0.2  # resumes holding where it is, the old target forgotten


def test_gcs_lost_surface_from_altitude_mode_goes_up_in_depth_mode() -> None:
    p = Plant({"safety.gcs_lost_action": "surface"}, z0=6.0, floor=10.0)
    p.engage(3.0, "altitude")
    p.run(20.0)
    p.faults = Reason.GCS_LOST
    p.run(60.0)
    assert p.core.mode is not Mode.ALTITUDE
    assert p.z < 0.2
    assert any("surfacing" in t for t in p.texts())


# -- faults derived from the runtime's reports ------------------------------------------------

def test_overrun_limit_consecutive_missed_ticks_fail_safe() -> None:
    p = Plant({"safety.overrun_limit": 5})
    p.engage(3.0)
    p.run(2.0)
    p.late_s = 0.15  # each tick misses one 0.1 s slot
    out = p.run(0.4)
    assert out.command.active  # four in a row: not yet
    p.late_s = 0.0
    p.run(0.1)  # an on-time tick resets the count
    p.late_s = 0.15
    assert p.run(0.4).command.active
    out = p.run(0.1)
    assert not out.command.active and p.core.latched & Reason.TICK_OVERRUN
    assert "failsafe" in p.codes()


def test_one_long_stall_fails_safe_at_once() -> None:
    p = Plant({"safety.overrun_limit": 5})
    p.engage(3.0)
    p.run(2.0)
    p.late_s = 0.7
    out = p.run(0.1)
    assert not out.command.active and reasons(out) & Reason.TICK_OVERRUN


def test_autopilot_mode_changed_under_us_fails_safe() -> None:
    p = Plant()
    p.autopilot = AutopilotView(0.0, True, 19)  # MANUAL
    p.engage(3.0)
    p.run(3.0)
    assert p.outputs[-1].command.active
    p.autopilot = AutopilotView(0.0, True, 2)  # ALT_HOLD, switched by someone else
    out = p.run(0.1)
    assert not out.command.active and p.core.latched & Reason.AUTOPILOT_MODE
    assert any("autopilot_mode" in t for t in p.texts())


def test_observer_divergence_fails_safe() -> None:
    p = Plant()
    p.engage(3.0)
    p.run(10.0)
    offset = [0.0]
    real_run = p.run

    def biased(seconds: float) -> TickOutput:
        p.z += offset[0]
        try:
            return real_run(seconds)
        finally:
            p.z -= offset[0]

    offset[0] = 2.0  # the sensor jumps 2 m and stays there: every sample gated out
    start = len(p.outputs)
    for _ in range(30):
        out = biased(0.1)
        if not out.command.active:
            break
    assert not out.command.active and p.core.latched & Reason.OBSERVER_UNHEALTHY
    assert "observer_reset" in p.codes(start) and "failsafe" in p.codes(start)
    assert all(abs(o.command.thrust_n - p.outputs[start].command.thrust_n) < 1.0
               for o in p.outputs[start:-1] if o.command.active)  # no kick before it


def test_an_altitude_target_beyond_any_altimeter_is_refused() -> None:
    """Found by the wire fuzz: a COMMAND_INT DO_CHANGE_ALTITUDE of 3.4e38 m in the terrain
    frame was accepted and the vehicle climbed to the surface."""
    core = ControlCore(Settings())
    refusal = core.set_setpoint(0.0, Setpoint("altitude", 3.4e38))
    assert refusal is not None and "altimeter" in refusal
    assert core.set_setpoint(0.0, Setpoint("altitude", 1000.5)) is not None
    assert core.set_setpoint(0.0, Setpoint("altitude", 50.0)) is None


def test_engaging_deeper_than_max_depth_surfaces_at_once() -> None:
    p = Plant({"safety.max_depth_m": 5.0, "safety.surface_margin_m": 1.0}, z0=6.0)
    p.engage()
    out = p.run(0.5)
    assert reasons(out) & Reason.MAX_DEPTH_BREACH and out.command.thrust_n < 0.0
    p.core.disengage(p.t)
    assert not reasons(p.run(0.2)) & Reason.MAX_DEPTH_BREACH  # disengaging clears the envelope
    assert p.core.engage(p.t) is None  # a fresh engage evaluates it afresh
    assert reasons(p.run(0.2)) & Reason.MAX_DEPTH_BREACH


def test_engage_while_the_ground_station_is_lost_is_refused_and_nothing_rearms() -> None:
    """Issue #13's named bug: an engage (the acknowledgement while engaged) judged with no
    runtime faults was accepted while GCS_LOST held, and the latch re-armed on the next tick
    with a fresh hold point. Now every request sees the faults the tick sees."""
    p = Plant({"safety.gcs_lost_action": "hold"})
    p.engage(6.0)
    p.run(8.0)
    p.faults = Reason.GCS_LOST
    p.run(1.0)
    hold = p.core.state.envelope._gcs.hold
    start = len(p.outputs)
    refusal = p.core.engage(p.t)  # the old callers' form: no faults argument
    assert refusal is not None and "gcs_lost" in refusal
    assert p.core.acknowledge(p.t) == "ground station still lost"
    assert p.core.engage(p.t, faults=int(Reason.GCS_LOST)) is not None
    p.run(5.0)
    assert "gcs_lost" not in p.codes(start) and "ack" not in p.codes(start)  # nothing re-arms
    assert p.core.state.envelope._gcs.hold == hold and p.core.engaged
    assert reasons(p.outputs[-1]) & Reason.GCS_LOST
    p.faults = 0
    p.run(1.0)
    assert p.core.engage(p.t) is None  # back: the one acknowledgement is accepted


def test_a_fresh_engage_while_the_ground_station_is_lost_is_refused() -> None:
    p = Plant()
    p.run(1.0)
    p.faults = Reason.GCS_LOST
    p.run(0.5)
    refusal = p.core.engage(p.t)
    assert refusal is not None and "gcs_lost" in refusal and not p.core.engaged
    p.faults = 0
    p.run(0.5)
    assert p.core.engage(p.t) is None


def test_the_core_state_forks_and_compares() -> None:
    """A fork runs on bit-identically to the original and is independent of it."""
    p = Plant()
    p.engage(4.0)
    p.run(5.0)
    fork = p.core.fork()
    assert fork.state == p.core.state and fork.state is not p.core.state
    meas = (Measurement(p.t, "depth", p.z), Measurement(p.t, "altitude", 30.0 - p.z))
    a = p.core.tick(TickInputs(p.t, meas))
    b = fork.tick(TickInputs(p.t, meas))
    assert a == b and fork.state == p.core.state
    fork.disengage(p.t)
    assert fork.state != p.core.state and p.core.engaged


@pytest.mark.parametrize("controller", ["simple", "precise", "altitude"])
def test_no_broach_on_a_fast_ascent_to_a_target_below_the_surface(controller: str) -> None:
    """A 4 m ascent to 1 m near the vehicle's capability, 5 Hz depth with 2 cm noise: the
    simple law overshoots ~1 m and rode through to the surface; the surface guard's braking
    curve keeps every law below the surface margin — judged from the world's truth."""
    from dataclasses import replace

    from service.offline import closed_loop
    from sim.scenarios import Scenario
    from sim.world import Altimeter, DepthSensor, SeaFloor

    base = Settings()
    settings = replace(base, reference=replace(base.reference, max_speed_mps=0.74,
                                               max_accel_mps2=1.55))
    depth = DepthSensor(rate_hz=5.0, noise_m=0.02)
    if controller == "altitude":  # 5 m → 1 m depth over a flat floor at 10 m
        sc = Scenario("ascent", frame="altitude", controller="altitude", duration_s=30.0,
                      z0=5.0, points=((0.0, 5.0), (2.0, 9.0)), depth_sensor=depth,
                      floor=SeaFloor(depth=10.0), altimeter=Altimeter(noise_m=0.05))
    else:
        sc = Scenario("ascent", duration_s=30.0, z0=5.0, points=((0.0, 5.0), (2.0, 1.0)),
                      depth_sensor=depth)
    run = closed_loop.run(sc, controller, settings)
    assert float(run["depth"].min()) >= 0.25  # half the 0.5 m stop depth, never the surface


def test_the_surface_guard_lets_a_commanded_surfacing_through() -> None:
    """Asked for the surface, the vehicle may reach it: the guard is for deeper targets."""
    p = Plant(z0=3.0)
    p.engage(0.0)
    p.run(30.0)
    assert p.z < 0.05
