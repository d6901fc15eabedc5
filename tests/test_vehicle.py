"""Heave model and thruster curve (SPEC §2–3): values, inverse, monotonicity, saturation."""

import math

from hypothesis import given
from hypothesis import strategies as st

from config.vehicle import HeaveModel, ThrusterCurve

CURVE = ThrusterCurve()
commands = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False)
thrusts = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)


def test_thrust_range_matches_spec() -> None:
    assert math.isclose(CURVE.t_min, -89.01, abs_tol=0.01)
    assert math.isclose(CURVE.t_max, 86.56, abs_tol=0.01)


def test_default_vehicle_holds_depth_at_about_ten_percent() -> None:
    model = HeaveModel()
    assert math.isclose(CURVE.command(model.hold_thrust()), 10.3, abs_tol=0.1)
    heavy = HeaveModel(delta=-1.1173)
    assert CURVE.command(heavy.hold_thrust()) > 75.0


def test_terminal_speeds_at_full_thrust() -> None:
    model = HeaveModel()
    assert math.isclose(model.terminal_speed(CURVE.t_max), 0.82, abs_tol=0.01)
    assert math.isclose(model.terminal_speed(CURVE.t_min), -0.84, abs_tol=0.01)
    w = model.terminal_speed(CURVE.t_max)
    assert abs(model.acceleration(w, CURVE.t_max)) < 1e-9


def test_derived_physical_parameters() -> None:
    m = HeaveModel()
    assert math.isclose(m.total_mass, 49.50, abs_tol=0.01)
    assert math.isclose(m.added_mass, 19.50, abs_tol=0.01)
    assert math.isclose(m.z_w, -6.4356, abs_tol=1e-3)
    assert math.isclose(m.z_ww, -120.485, abs_tol=1e-2)
    assert math.isclose(m.net_buoyancy, -1.099, abs_tol=1e-2)


@given(commands)
def test_inverse_undoes_the_map(u: float) -> None:
    t = CURVE.thrust(u)
    u_back = CURVE.command(t)
    assert math.isclose(CURVE.thrust(u_back), t, abs_tol=1e-9)
    if abs(u) > 0.3:  # below |u| ≈ 0.26 % the fitted up-branch gives no thrust
        assert math.isclose(u_back, u, abs_tol=1e-6)


@given(commands, commands)
def test_thrust_is_monotonic(u1: float, u2: float) -> None:
    lo, hi = sorted((u1, u2))
    assert CURVE.thrust(lo) <= CURVE.thrust(hi)


@given(thrusts, thrusts)
def test_inverse_is_monotonic(t1: float, t2: float) -> None:
    lo, hi = sorted((t1, t2))
    assert CURVE.command(lo) <= CURVE.command(hi) + 1e-12


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_saturation_never_leaves_the_range(t: float) -> None:
    u = CURVE.command(t)
    assert -100.0 <= u <= 100.0
    assert CURVE.t_min <= CURVE.saturate(t) <= CURVE.t_max


def test_scaled_model_multiplies_each_parameter() -> None:
    m = HeaveModel().scaled(0.5, 0.5, 0.5, 0.5)
    assert math.isclose(m.alpha, -0.065) and math.isclose(m.delta, -0.0111)
