"""Controllers A, B, C (SPEC §7): laws, anti-windup, derivative on measurement, bumpless."""

import math

import pytest

from config.settings import PreciseGains, SimpleGains
from config.types import Reason
from config.vehicle import HeaveModel, ThrusterCurve
from service.core.controllers import (
    Feedback,
    PreciseAltitudeController,
    PreciseDepthController,
    SimpleDepthController,
    guarded_rate,
    make_controller,
)

MODEL = HeaveModel()
CURVE = ThrusterCurve()


def test_simple_law_is_the_thesis_pid() -> None:
    c = SimpleDepthController(MODEL, SimpleGains())
    fb = Feedback(r=1.0, r_dot=0.0, r_ddot=0.0, y=1.5, y_dot=0.1, delta_hat=MODEL.delta)
    assert math.isclose(c.thrust(fb), -(17.1174 * 0.5 + 48.2326 * 0.1))


def test_precise_law_cancels_the_nonlinearities() -> None:
    c = PreciseDepthController(MODEL, PreciseGains())
    fb = Feedback(r=2.0, r_dot=0.1, r_ddot=0.02, y=1.8, y_dot=0.3, delta_hat=-0.05)
    a = (0.02 + 0.3015 * 0.2 + 1.2387 * (0.1 - 0.3) - MODEL.alpha * 0.3
         - MODEL.beta * 0.3 * 0.3 + 0.05)
    assert math.isclose(c.thrust(fb), a / MODEL.gamma)


def test_altitude_law_mirrors_the_depth_law() -> None:
    depth = PreciseDepthController(MODEL, PreciseGains(use_delta_estimate=False))
    alt = PreciseAltitudeController(MODEL, PreciseGains(use_delta_estimate=False))
    # over a flat floor at 10 m: h = 10 − z, ḣ = −ż, and the altitude reference mirrors depth
    fd = Feedback(r=3.0, r_dot=0.1, r_ddot=0.01, y=2.5, y_dot=0.05, delta_hat=0.0)
    fa = Feedback(r=7.0, r_dot=-0.1, r_ddot=-0.01, y=7.5, y_dot=-0.05, delta_hat=0.0)
    assert math.isclose(depth.thrust(fd), alt.thrust(fa))


def test_derivative_acts_on_the_measurement_no_kick_on_a_setpoint_step() -> None:
    c = SimpleDepthController(MODEL, SimpleGains())
    before = Feedback(r=1.0, r_dot=0.0, r_ddot=0.0, y=1.0, y_dot=0.0, delta_hat=0.0)
    after = Feedback(r=1.0, r_dot=0.5, r_ddot=0.0, y=1.0, y_dot=0.0, delta_hat=0.0)
    assert c.thrust(before) == c.thrust(after)  # ṙ never enters the simple law


@pytest.mark.parametrize("name", ["simple", "precise", "altitude"])
def test_back_calculation_unwinds_as_soon_as_the_error_changes_sign(name: str) -> None:
    gains = SimpleGains() if name == "simple" else PreciseGains()
    c = make_controller(name, MODEL, gains)
    sign = -1.0 if name == "altitude" else 1.0  # altitude: r − h > 0 asks to go up
    far = Feedback(r=sign * 50.0, r_dot=0.0, r_ddot=0.0, y=0.0, y_dot=0.0, delta_hat=0.0)
    for _ in range(600):  # a minute saturated
        wanted = c.thrust(far)
        c.advance(far, wanted, CURVE.saturate(wanted), 0.1)
    assert CURVE.saturate(c.thrust(far)) == CURVE.t_max
    # error changes sign: the saturated (downward) thrust must come off within a few ticks
    past = Feedback(r=-sign * 0.5, r_dot=0.0, r_ddot=0.0, y=0.0, y_dot=0.0, delta_hat=0.0)
    ticks = 0
    while c.thrust(past) > 0.0 and ticks < 100:
        wanted = c.thrust(past)
        c.advance(past, wanted, CURVE.saturate(wanted), 0.1)
        ticks += 1
    assert ticks < 10


def test_without_anti_windup_the_integral_would_wind_up() -> None:
    wound = SimpleDepthController(MODEL, SimpleGains(antiwindup=0.0))
    guarded = SimpleDepthController(MODEL, SimpleGains())
    far = Feedback(r=50.0, r_dot=0.0, r_ddot=0.0, y=0.0, y_dot=0.0, delta_hat=0.0)
    for c in (wound, guarded):
        for _ in range(600):
            wanted = c.thrust(far)
            c.advance(far, wanted, CURVE.saturate(wanted), 0.1)
    assert abs(wound.integral) > 10 * abs(guarded.integral)


@pytest.mark.parametrize("name", ["simple", "precise", "altitude"])
def test_align_gives_the_applied_thrust_then_hands_over(name: str) -> None:
    gains = SimpleGains() if name == "simple" else PreciseGains()
    c = make_controller(name, MODEL, gains, transfer_s=2.0)
    fb = Feedback(r=1.0, r_dot=0.0, r_ddot=0.0, y=1.0, y_dot=0.0, delta_hat=MODEL.delta)
    c.align(fb, 25.0)
    assert math.isclose(c.thrust(fb), 25.0)
    for _ in range(200):
        c.advance(fb, c.thrust(fb), c.thrust(fb), 0.1)
    assert math.isclose(c.thrust(fb), MODEL.hold_thrust(), abs_tol=0.05)


def test_delta_estimate_is_optional() -> None:
    fb = Feedback(r=1.0, r_dot=0.0, r_ddot=0.0, y=1.0, y_dot=0.0, delta_hat=-0.2)
    used = PreciseDepthController(MODEL, PreciseGains(use_delta_estimate=True))
    unused = PreciseDepthController(MODEL, PreciseGains(use_delta_estimate=False))
    assert math.isclose(used.thrust(fb), 0.2 / MODEL.gamma)
    assert unused.thrust(fb) == 0.0
    simple_ff = SimpleDepthController(MODEL, SimpleGains(use_delta_estimate=True))
    assert math.isclose(simple_ff.thrust(fb), 0.2 / MODEL.gamma)


def test_unknown_controller_is_an_error() -> None:
    with pytest.raises(ValueError):
        make_controller("pid", MODEL, SimpleGains())


@pytest.mark.parametrize("name", ["simple", "precise", "altitude"])
def test_a_saturating_feed_forward_does_not_wind_the_integral_against_the_error(
        name: str) -> None:
    """The reference's r̈ (or δ̂) alone saturates the thrusters while the vehicle is on the
    reference: the integral has no error to absorb and must not wind the other way."""
    gains = (SimpleGains(use_delta_estimate=True) if name == "simple"
             else PreciseGains(integral_leak=0.0))
    c = make_controller(name, MODEL, gains)
    sign = -1.0 if name == "altitude" else 1.0
    # a small error toward the push (r ahead of y) and a feed-forward that saturates
    delta = -3.0 if name == "simple" else 0.0  # −δ̂/γ ≈ +150 N of feed-forward, down
    fb = Feedback(r=sign * 0.02, r_dot=0.0, r_ddot=sign * 3.0, y=0.0, y_dot=0.0,
                  delta_hat=delta)
    for _ in range(20):  # 2 s at the limit
        wanted = c.thrust(fb)
        applied = CURVE.saturate(wanted)
        assert applied != wanted
        c.advance(fb, wanted, applied, 0.1)
    # the integral's push (thrust units) is not opposite to the error's (downward here)
    push = -c.integral if name == "simple" else sign * c.integral
    assert push >= 0.0


def test_back_calculation_bleeds_only_the_integrals_own_push() -> None:
    """guarded_rate: no integration toward the saturated side, the integral's own push bled
    at most to zero, a plain integral without anti-windup."""
    assert guarded_rate(0.3, 0.0, 1.0, 0.5) == 0.0  # toward saturation: frozen
    assert guarded_rate(-0.3, 0.0, 1.0, 0.5) == -0.3  # away from it: integrates
    assert math.isclose(guarded_rate(0.0, 0.2, 1.0, 0.5), -0.5 * 0.2)  # own push ≤ unmet
    assert math.isclose(guarded_rate(0.0, 2.0, 1.0, 0.5), -0.5 * 1.0)  # at most the unmet
    assert guarded_rate(0.0, -0.2, 1.0, 0.5) == 0.0  # pushes the other way: not its fault
    assert guarded_rate(0.3, 0.2, 1.0, 0.0) == 0.3  # antiwindup 0: plain integral
    assert guarded_rate(0.3, 0.2, 0.0, 0.5) == 0.3  # nothing unmet


@pytest.mark.parametrize(("start", "target"), [(1.0, 2.0), (2.0, 1.0), (1.0, 5.0), (5.0, 1.0)])
def test_after_a_saturated_step_the_vehicle_settles_when_the_reference_arrives(
        start: float, target: float) -> None:
    """No smoother and the acceleration at 90 % of the capability at rest (1.55 m/s²: as
    the speed grows the feed-forward saturates the thrusters): judged from the world's truth,
    the vehicle reaches the 5 % band within a second of the reference's arrival — it does
    not stop short and creep. The cruise (0.6 m/s) is one the vehicle can hold, so what is
    left after the arrival is the integral's doing: an infeasible cruise leaves a lag that
    the thesis's slow feedback closes at its own pace (poles −0.19 ± 0.17j), windup or not."""
    from dataclasses import replace

    import numpy as np

    from config.settings import Settings
    from service.offline import closed_loop, metrics
    from sim.scenarios import Scenario

    base = Settings()
    settings = replace(base, reference=replace(base.reference, max_speed_mps=0.6,
                                               max_accel_mps2=1.55, smoothing_s=0.0))
    run = closed_loop.run(Scenario("windup", duration_s=30.0, z0=start,
                                   points=((0.0, start), (5.0, target))), "precise", settings)
    step = metrics.steps(run)[-1]
    r, t = run["filtered_reference"], run["t"]
    arrived = float(t[np.nonzero((t > step.t) & (np.abs(r - target) < 1e-9))[0][0]])
    settled = metrics.settling_time(run, step)
    sat = (run["reasons"].astype(np.int64) & int(Reason.THRUST_SATURATED)) != 0
    assert sat.any()  # the case this is about: the thrusters were at their limit
    assert settled is not None and step.t + settled <= arrived + 1.0
