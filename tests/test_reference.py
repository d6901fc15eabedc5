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
