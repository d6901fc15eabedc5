"""Reference generator (SPEC §6): limits hold for any input, steps settle without overshoot."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from config.settings import ReferenceSettings
from service.core.reference import ReferenceGenerator

LIMITS = ReferenceSettings(max_speed_mps=0.4, max_accel_mps2=0.08)
EPS = 1e-9


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-50, 50), st.sampled_from([0.1]), st.integers(1, 80)),
                min_size=1, max_size=12)
       | st.lists(st.tuples(st.floats(-50, 50), st.floats(0.01, 1.0), st.integers(1, 80)),
                  min_size=1, max_size=1),
       st.floats(0.01, 2.0), st.floats(0.005, 1.0))
def test_limits_hold_for_any_target_sequence(segments: list[tuple[float, float, int]],
                                             v_max: float, a_max: float) -> None:
    gen = ReferenceGenerator(ReferenceSettings(max_speed_mps=v_max, max_accel_mps2=a_max))
    first_dt = segments[0][1]
    for target, dt, steps in segments:
        for _ in range(steps):
            v_before = gen.r_dot
            gen.step(dt, target)
            assert abs(gen.r_dot) <= v_max + EPS
            assert abs(gen.r_ddot) <= a_max + EPS
            if dt == first_dt:  # at a steady sample period the speed changes by ≤ a_max·dt
                assert abs(gen.r_dot - v_before) <= a_max * dt + 1e-9
            assert math.isfinite(gen.r)


@settings(max_examples=200, deadline=None)
@given(st.floats(-30, 30), st.floats(0.02, 0.5))
def test_step_from_rest_settles_without_overshoot(target: float, dt: float) -> None:
    gen = ReferenceGenerator(LIMITS)
    gen.reset(0.0)
    for _ in range(int(400 / dt)):
        gen.step(dt, target)
        assert min(0.0, target) - EPS <= gen.r <= max(0.0, target) + EPS
    for _ in range(int(60 / dt)):
        gen.step(dt, target)
    assert gen.r == target and gen.r_dot == 0.0


def test_profile_is_time_optimal_and_the_smoother_only_adds_its_lag() -> None:
    gen = ReferenceGenerator(LIMITS)
    t, dt, bound = 0.0, 0.1, 2 * math.sqrt(1.0 / LIMITS.max_accel_mps2)  # bang-bang: 7.07 s
    while gen.p != 1.0:
        gen.step(dt, 1.0)
        t += dt
    assert t <= bound + 2 * dt
    while abs(gen.r - 1.0) > 1e-3:
        gen.step(dt, 1.0)
        t += dt
    assert t <= bound + 8 * LIMITS.smoothing_s


def test_acceleration_is_continuous_no_feed_forward_kick() -> None:
    gen = ReferenceGenerator(LIMITS)
    jumps = []
    for _ in range(200):
        before = gen.r_ddot
        gen.step(0.1, 2.0)
        jumps.append(abs(gen.r_ddot - before))
    # jerk bound 2·a_max/τ, so per step at most 2·a_max·dt/τ (the raw profile jumps 2·a_max)
    assert max(jumps) <= 2 * LIMITS.max_accel_mps2 * 0.1 / LIMITS.smoothing_s + 1e-12


def test_no_smoothing_gives_the_raw_profile() -> None:
    gen = ReferenceGenerator(ReferenceSettings(smoothing_s=0.0))
    gen.step(0.1, 1.0)
    assert gen.r == gen.p and gen.r_ddot == gen.p_ddot


def test_long_step_cruises_at_the_speed_limit() -> None:
    gen = ReferenceGenerator(LIMITS)
    peak = 0.0
    for _ in range(400):
        gen.step(0.1, 10.0)
        peak = max(peak, gen.r_dot)
    assert math.isclose(peak, LIMITS.max_speed_mps)


def test_nan_target_is_ignored() -> None:
    gen = ReferenceGenerator(LIMITS)
    gen.reset(2.0)
    gen.step(0.1, math.nan)
    assert gen.r == 2.0


def test_reset_clips_speed_for_a_bumpless_start() -> None:
    gen = ReferenceGenerator(LIMITS)
    gen.reset(1.0, 3.0)
    assert gen.r == 1.0 and gen.r_dot == LIMITS.max_speed_mps


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-50, 50), st.floats(0.01, 1.0), st.integers(1, 40)),
                min_size=1, max_size=12))
def test_speed_and_acceleration_bounds_hold_with_irregular_periods(
        segments: list[tuple[float, float, int]]) -> None:
    gen = ReferenceGenerator(LIMITS)
    for target, dt, steps in segments:
        for _ in range(steps):
            gen.step(dt, target)
            assert abs(gen.r_dot) <= LIMITS.max_speed_mps + EPS
            assert abs(gen.r_ddot) <= LIMITS.max_accel_mps2 + EPS


FRACTIONS = ReferenceSettings(speed_fraction=0.9, accel_fraction=0.9, smoothing_s=0.3)


def _ff_thrust(r_dot: float, r_ddot: float, frame: str) -> float:
    """The thrust the precise law's feed-forward asks for on the reference (depth or
    altitude frame), with the believed buoyancy."""
    from config.vehicle import HeaveModel

    m = HeaveModel()
    w, a = (r_dot, r_ddot) if frame == "depth" else (-r_dot, -r_ddot)
    return (a - m.alpha * w - m.beta * w * abs(w) - m.delta) / m.gamma


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-20, 20), st.integers(1, 120)), min_size=1, max_size=8),
       st.sampled_from(["depth", "altitude"]), st.sampled_from([0.0, 0.3, 1.0]),
       st.sampled_from([0.9, 1.0]))
def test_capability_fractions_never_ask_more_than_the_thrusters_give(
        segments: list[tuple[float, int]], frame: str, tau: float, fraction: float) -> None:
    """With speed and acceleration as fractions of the capability, each direction has its
    own limits and the feed-forward (r̈ + drag − δ) stays inside the thruster range."""
    from dataclasses import replace

    from config.capability import capability
    from config.vehicle import HeaveModel, ThrusterCurve
    from service.core.reference import Limits

    curve = ThrusterCurve()
    cap = capability(HeaveModel(), curve)
    ref = replace(FRACTIONS, smoothing_s=tau, speed_fraction=fraction, accel_fraction=fraction)
    lim = Limits.of(ref, cap, frame)  # type: ignore[arg-type]
    gen = ReferenceGenerator(ref, limits=lim)
    down = 1.0 if frame == "depth" else -1.0  # the direction of r that goes down
    for target, steps in segments:
        for _ in range(steps):
            gen.step(0.1, target)
            top = fraction * (cap.speed_down if gen.r_dot * down > 0 else cap.speed_up)
            assert abs(gen.r_dot) <= top + EPS
            t = _ff_thrust(gen.r_dot, gen.r_ddot, frame)
            assert curve.t_min - 1e-6 <= t <= curve.t_max + 1e-6


def test_fractions_shape_an_asymmetric_profile_near_the_bang_bang_time() -> None:
    """A 4 m step at 90 % of the capability: up is quicker than down (more thrust up), both
    within 30 % of the vehicle's own bang-bang time."""
    from config.capability import capability, rest_to_rest_s
    from config.vehicle import HeaveModel, ThrusterCurve
    from service.core.reference import Limits

    m, curve = HeaveModel(), ThrusterCurve()
    lim = Limits.of(replace_smoothing(0.0), capability(m, curve), "depth")
    times = {}
    for name, target in (("down", 4.0), ("up", -4.0)):
        gen = ReferenceGenerator(replace_smoothing(0.0), limits=lim)
        t = 0.0
        while gen.p != target:
            gen.step(0.01, target)
            t += 0.01
        times[name] = t
        assert t <= 1.3 * rest_to_rest_s(m, curve, 4.0, down=name == "down")
    assert times["up"] < times["down"]


def replace_smoothing(tau: float) -> ReferenceSettings:
    """FRACTIONS with another smoother."""
    from dataclasses import replace

    return replace(FRACTIONS, smoothing_s=tau)
