"""The tick and the safety governor: determinism, engage rules, failsafes, reasons, clamps."""

import itertools
import math

import pytest

from config.load import with_overrides
from config.settings import SafetySettings, Settings
from config.types import AutopilotView, Measurement, Mode, Reason, Setpoint
from config.vehicle import HeaveModel, ThrusterCurve
from service.core.governor import clamp_target, saturate_thrust, target_allowed
from service.core.monitors import health_reasons
from service.core.tick import ControlCore, TickInputs, TickOutput

MODEL = HeaveModel()


class Loop:
    """The real core against a noise-free plant, 100 Hz physics, 10 Hz ticks."""

    def __init__(self, settings: Settings | None = None, z0: float = 2.0,
                 floor: float | None = 12.0) -> None:
        self.core = ControlCore(settings or Settings())
        self.z, self.w, self.t, self.floor = z0, 0.0, 0.0, floor
        self.outputs: list[TickOutput] = []
        self.depth_ok = True

    def run(self, seconds: float, autopilot: AutopilotView | None = None,
            depth_value: float | None = None) -> TickOutput:
        out = None
        for _ in range(round(seconds * 10)):
            meas: list[Measurement] = []
            if self.depth_ok:
                meas.append(Measurement(self.t, "depth",
                                        self.z if depth_value is None else depth_value))
            if self.floor is not None:
                meas.append(Measurement(self.t, "altitude", self.floor - self.z))
            ap = autopilot
            if ap is not None and ap.last_heartbeat_t is not None:
                ap = AutopilotView(self.t, ap.armed)
            out = self.core.tick(TickInputs(self.t, tuple(meas), ap))
            self.outputs.append(out)
            for _ in range(10):
                self.w += MODEL.acceleration(self.w, out.command.thrust_n) * 0.01
                self.z = max(0.0, self.z + self.w * 0.01)
            self.t += 0.1
        assert out is not None
        return out


def events(loop: Loop) -> list[str]:
    return [e.code for o in loop.outputs for e in o.events]


def test_same_inputs_give_the_same_outputs() -> None:
    a, b = Loop(), Loop()
    for loop in (a, b):
        loop.run(1.0)
        loop.core.engage(loop.t)
        loop.core.set_setpoint(loop.t, Setpoint("depth", 3.0))
        loop.run(20.0)
    assert [o.command for o in a.outputs] == [o.command for o in b.outputs]


def test_no_thrust_before_engage_and_engage_needs_depth() -> None:
    loop = Loop()
    assert loop.core.engage(0.0) is not None  # no depth yet
    out = loop.run(1.0)
    assert not out.command.active and out.command.reasons & Reason.NOT_ENGAGED
    assert loop.core.engage(loop.t) is None
    assert loop.run(0.1).command.active


def test_engage_is_bumpless() -> None:
    loop = Loop()
    loop.run(1.0)
    loop.core.engage(loop.t)
    first = loop.run(0.1)
    # the thrusters were at 0: the first command moves only by one tick of dynamics (the
    # hold thrust is 1.1 N; a non-bumpless start would jump to the law's full output)
    assert abs(first.command.thrust_n) < 1.0
    thrusts = [o.command.thrust_n for o in loop.outputs[-1:]] + [
        loop.run(0.1).command.thrust_n for _ in range(30)]
    assert max(abs(b - a) for a, b in itertools.pairwise(thrusts)) < 1.0


def test_mode_switch_is_bumpless() -> None:
    loop = Loop()
    loop.run(1.0)
    loop.core.engage(loop.t)
    loop.core.set_setpoint(loop.t, Setpoint("depth", 4.0))
    before = loop.run(6.0).command.thrust_n
    assert loop.core.set_mode(loop.t, Mode.DEPTH_SIMPLE) is None
    after = loop.run(0.1).command.thrust_n
    assert abs(after - before) < 1.5


def test_stale_depth_fails_safe_latched_with_an_event() -> None:
    loop = Loop()
    loop.run(1.0)
    loop.core.engage(loop.t)
    loop.run(3.0)
    loop.depth_ok = False
    out = loop.run(2.0)
    assert not out.command.active and not loop.core.engaged
    assert loop.core.latched & Reason.DEPTH_STALE
    assert "failsafe" in events(loop)
    loop.depth_ok = True
    assert not loop.run(3.0).command.active  # never re-engages by itself


def test_autopilot_lost_or_disarmed_fails_safe() -> None:
    loop = Loop()
    armed = AutopilotView(0.0, armed=True)
    loop.run(1.0, armed)
    assert loop.core.engage(loop.t, AutopilotView(loop.t, False)) is not None
    assert loop.core.engage(loop.t, AutopilotView(loop.t, True)) is None
    loop.run(1.0, armed)
    out = loop.run(0.5, AutopilotView(0.0, armed=False))
    assert not out.command.active and loop.core.latched & Reason.AUTOPILOT_DISARMED
    loop.core.engage(loop.t, AutopilotView(loop.t, True))
    out = loop.run(1.0, AutopilotView(None, armed=True))
    assert not out.command.active and loop.core.latched & Reason.AUTOPILOT_LOST


def test_runtime_fault_fails_safe() -> None:
    loop = Loop()
    loop.run(1.0)
    loop.core.engage(loop.t)
    out = loop.core.tick(TickInputs(loop.t, (Measurement(loop.t, "depth", loop.z),),
                                    faults=Reason.TASK_FAILED))
    assert not out.command.active and out.command.reasons & Reason.TASK_FAILED


def test_nan_and_spike_never_reach_the_thrusters() -> None:
    loop = Loop()
    loop.run(1.0)
    loop.core.engage(loop.t)
    loop.core.set_setpoint(loop.t, Setpoint("depth", 2.0))
    steady = loop.run(10.0).command.thrust_n
    for bad in (math.nan, loop.z + 50.0, math.inf, -500.0):
        out = loop.run(0.1, depth_value=bad)
        assert out.command.active
        assert abs(out.command.thrust_n - steady) < 1.0
        assert out.command.reasons & Reason.DEPTH_INVALID


def test_altitude_setpoint_selects_altitude_mode_and_holds() -> None:
    loop = Loop(z0=4.0, floor=10.0)
    loop.run(2.0)
    loop.core.engage(loop.t)
    assert loop.core.set_setpoint(loop.t, Setpoint("altitude", 5.0)) is None
    assert loop.core.mode is Mode.ALTITUDE
    loop.run(40.0)
    assert abs((10.0 - loop.z) - 5.0) < 0.05


def test_altimeter_loss_falls_back_to_depth_hold() -> None:
    loop = Loop(z0=4.0, floor=10.0)
    loop.run(2.0)
    loop.core.engage(loop.t)
    loop.core.set_setpoint(loop.t, Setpoint("altitude", 6.0))
    loop.run(10.0)
    loop.floor = None
    out = loop.run(5.0)
    assert out.command.active and loop.core.mode is Mode.DEPTH_PRECISE
    assert "fallback" in events(loop)
    z = loop.z
    loop.run(10.0)
    assert abs(loop.z - z) < 0.1


def test_targets_outside_the_envelope_are_refused_or_clamped() -> None:
    s = SafetySettings(max_depth_m=10.0, min_altitude_m=1.0)
    assert target_allowed(s, "depth", 12.0) is not None
    assert target_allowed(s, "depth", -1.0) is not None
    assert target_allowed(s, "altitude", 0.5) is not None
    assert target_allowed(s, "depth", math.nan) is not None
    assert target_allowed(s, "depth", 5.0) is None
    assert clamp_target(s, "depth", 12.0) == (10.0, Reason.REF_CLAMPED_MAX_DEPTH)
    assert clamp_target(s, "depth", -1.0) == (0.0, Reason.REF_CLAMPED_SURFACE)
    assert clamp_target(s, "altitude", 0.2) == (1.0, Reason.REF_CLAMPED_MIN_ALTITUDE)
    core = ControlCore(with_overrides(Settings(), {"safety.max_depth_m": 10.0}))
    assert core.set_setpoint(0.0, Setpoint("depth", 12.0)) is not None


def test_saturation_carries_a_reason() -> None:
    curve = ThrusterCurve()
    assert saturate_thrust(curve, 500.0) == (curve.t_max, Reason.THRUST_SATURATED)
    assert saturate_thrust(curve, math.nan) == (0.0, Reason.THRUST_SATURATED)
    assert saturate_thrust(curve, 10.0) == (10.0, Reason.NONE)


def test_health_reasons_name_what_is_wrong() -> None:
    s = SafetySettings()
    bits = health_reasons(s, 10.0, None, None, AutopilotView(None, False))
    assert set(Reason.names(bits)) == {"depth_stale", "observer_unhealthy", "autopilot_lost"}


@pytest.mark.parametrize("controller", ["simple", "precise"])
def test_heavy_bias_is_held(controller: str) -> None:
    global MODEL
    saved = MODEL
    MODEL = HeaveModel(delta=-1.1173)  # truth: a float attached (SPEC §2)
    try:
        loop = Loop()
        loop.core.set_mode(0.0, Mode.for_controller(controller))
        loop.run(1.0)
        loop.core.engage(loop.t)
        loop.core.set_setpoint(loop.t, Setpoint("depth", 3.0))
        loop.run(120.0)
        assert abs(loop.z - 3.0) < 0.05
    finally:
        MODEL = saved
