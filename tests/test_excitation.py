"""The identification manoeuvre's excitation: PRBS/chirp inside the depth band, repeatable."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config.vehicle import HeaveModel, ThrusterCurve
from service.core.excitation import Excitation, ExcitationPlan
from service.offline.manoeuvre import AutopilotClock
from sim.world import Plant


def fly(plan: ExcitationPlan, z0: float = 3.0) -> tuple[np.ndarray, np.ndarray, Excitation]:
    ex = Excitation(plan)
    plant = Plant(HeaveModel(), ThrusterCurve(), z0=z0)
    zs, us = [], []
    for k in range(int(plan.duration_s * 10)):
        u = ex.command(k * 0.1, plant.z)
        plant.step(0.1, u)
        zs.append(plant.z)
        us.append(u)
    return np.array(zs), np.array(us), ex


def test_prbs_stays_near_the_band_and_reverses_with_varied_levels() -> None:
    plan = ExcitationPlan(duration_s=600.0, band_top_m=2.0, band_bottom_m=8.0)
    z, u, ex = fly(plan)
    assert z.min() > 2.0 - 0.8 and z.max() < 8.0 + 0.8  # overshoot of one turn-round only
    assert ex.guard_events > 5
    assert (u > 20).mean() > 0.2 and (u < -20).mean() > 0.2  # both directions
    levels = np.unique(np.round(np.abs(u[np.abs(u) > 1]), 1))
    assert levels.size > 20  # many levels: a range of speeds for α vs β


def test_same_seed_same_manoeuvre_other_seed_other() -> None:
    plan = ExcitationPlan(duration_s=120.0)
    _, a, _ = fly(plan)
    _, b, _ = fly(plan)
    _, c, _ = fly(ExcitationPlan(duration_s=120.0, seed=7))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_chirp_sweeps_and_is_guarded() -> None:
    z, u, _ = fly(ExcitationPlan(kind="chirp", duration_s=300.0, level_max_pct=60.0))
    assert np.abs(u).max() <= 60.0 + 1e-9
    assert z.max() < 8.8 and z.min() > 1.2


@settings(max_examples=200, deadline=None)
@given(st.floats(-50.0, 60.0, allow_nan=False), st.floats(0.0, 1000.0),
       st.floats(-100.0, 100.0))
def test_command_is_always_within_range(depth: float, t: float, bias: float) -> None:
    ex = Excitation(ExcitationPlan(bias_pct=bias))
    assert -100.0 <= ex.command(t, depth) <= 100.0
    assert -100.0 <= ex.command(t + 1.0, None) <= 100.0
    guard = Excitation(ExcitationPlan())  # no bias: the guard's direction is the sign
    u = guard.command(t, depth)
    if depth > 8.0:
        assert u < 0.0  # below the band: up
    elif depth < 2.0:
        assert u > 0.0  # above the band: down


def test_bad_plans_are_refused() -> None:
    with pytest.raises(ValueError, match="band"):
        ExcitationPlan(band_top_m=5.0, band_bottom_m=4.0)
    with pytest.raises(ValueError, match="levels"):
        ExcitationPlan(level_min_pct=50.0, level_max_pct=20.0)


def test_autopilot_clock_follows_the_stamps_and_scales_between_them() -> None:
    c = AutopilotClock(scale=4.0)
    assert c.now(100.0) == 0.0
    c.observe(10_000, 100.0)
    assert c.now(100.5) == pytest.approx(12.0)
    c.observe(11_000, 101.0)  # the SITL ran slower than 4×: the stamp wins
    assert c.now(101.0) == pytest.approx(11.0)
