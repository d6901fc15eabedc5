"""The vehicle's heave capability from the configured model (config/capability.py), checked
against the figures computed independently in issue #14 for the shipped Medusa profile."""

import math

from config.capability import capability, rest_to_rest_s
from config.vehicle import HeaveModel, ThrusterCurve

MODEL, CURVE = HeaveModel(), ThrusterCurve()


def test_terminal_speeds_and_accelerations_at_rest_of_medusa() -> None:
    cap = capability(MODEL, CURVE)
    assert math.isclose(cap.speed_down, 0.816, abs_tol=5e-4)
    assert math.isclose(cap.speed_up, 0.839, abs_tol=5e-4)
    assert math.isclose(cap.accel_down, 1.73, abs_tol=5e-3)
    assert math.isclose(cap.accel_up, 1.82, abs_tol=5e-3)
    # at its terminal speed the drag takes all that full thrust gives
    assert math.isclose(cap.drag(cap.speed_down), cap.accel_down, rel_tol=1e-9)


def test_bang_bang_rest_to_rest_times_of_medusa() -> None:
    down = [rest_to_rest_s(MODEL, CURVE, d) for d in (1.0, 2.0, 4.0)]
    assert [round(t, 2) for t in down] == [1.75, 2.98, 5.43]
    up = [rest_to_rest_s(MODEL, CURVE, d, down=False) for d in (1.0, 2.0, 4.0)]
    assert all(u < d for u, d in zip(up, down, strict=True))  # more thrust up than down
    assert rest_to_rest_s(MODEL, CURVE, 0.0) == 0.0


def test_a_vehicle_too_heavy_to_climb_has_no_finite_ascent() -> None:
    heavy = HeaveModel(delta=5.0)  # sinks faster than the thrusters can lift
    assert capability(heavy, CURVE).accel_up == 0.0
    assert rest_to_rest_s(heavy, CURVE, 1.0, down=False) == math.inf
