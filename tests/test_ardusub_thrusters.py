"""The thruster dead band of `[vehicle.thrusters]` (issue #16, item 3): ArduSub's SITL ESC gives
no thrust within ±25 µs of neutral (±6.25 %), while its vehicle holds depth at ~8 %. The curve
gives nothing inside the band and its inverse never commands a nonzero thrust from there."""

from __future__ import annotations

import math

import pytest

from config.vehicle import ThrusterCurve

# ArduSub's vectored frame: two vertical thrusters of 51.48 N · out·|out| (out = u / 100)
ARDUSUB = ThrusterCurve(up_a=-0.010296, up_b=0.0, down_a=0.010296, down_b=0.0,
                        dead_band=6.25)


@pytest.mark.parametrize("u", [0.0, 1.0, -3.0, 6.2, -6.24])
def test_nothing_comes_from_inside_the_band(u: float) -> None:
    assert ARDUSUB.thrust(u) == 0.0


def test_outside_the_band_the_curve_is_the_frames_u_abs_u() -> None:
    assert ARDUSUB.thrust(50.0) == pytest.approx(2 * 51.48 * 0.25, rel=1e-4)
    assert ARDUSUB.thrust(-100.0) == pytest.approx(-2 * 51.48, rel=1e-4)
    assert ARDUSUB.thrust(6.25) > 0.0


@pytest.mark.parametrize("t", [1e-4, 0.01, 0.0402, -0.02])
def test_a_small_thrust_is_asked_at_the_bands_edge_not_inside(t: float) -> None:
    u = ARDUSUB.command(t)
    assert abs(u) == pytest.approx(6.25) and math.copysign(1.0, u) == math.copysign(1.0, t)
    assert ARDUSUB.thrust(u) != 0.0


@pytest.mark.parametrize("t", [0.63, 5.0, -3.0, 80.0])
def test_beyond_the_band_the_inverse_undoes_the_map(t: float) -> None:
    assert ARDUSUB.thrust(ARDUSUB.command(t)) == pytest.approx(t, rel=1e-9)


def test_no_thrust_is_neutral_and_the_default_has_no_band() -> None:
    assert ARDUSUB.command(0.0) == 0.0
    default = ThrusterCurve()
    assert default.dead_band == 0.0 and default.thrust(1.0) > 0.0
