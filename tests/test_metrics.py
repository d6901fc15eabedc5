"""Metric definitions of `fathom sim` (INTERFACES §1) on hand-made traces."""

import numpy as np

from config.settings import Settings
from service.offline import metrics
from service.offline.closed_loop import COLUMNS, Trace
from sim.scenarios import Scenario
from sim.world import Disturbance


def make(t: np.ndarray, ref: np.ndarray, y: np.ndarray, r: np.ndarray | None = None,
         scenario: Scenario | None = None, rpm: np.ndarray | None = None) -> Trace:
    cols = {c: np.zeros_like(t) for c in COLUMNS}
    cols.update(t=t, reference=ref, value=y, filtered_reference=ref if r is None else r,
                velocity=np.gradient(y, t), engaged=np.ones_like(t),
                rpm_pct=np.zeros_like(t) if rpm is None else rpm)
    return Trace(scenario or Scenario("synthetic"), "precise", 1, Settings(), cols)


def test_exact_interface_keys_come_first() -> None:
    t = np.arange(0, 10, 0.1)
    doc = metrics.result(make(t, np.ones_like(t), np.ones_like(t)), "x.csv")
    assert list(doc) == ["scenario", "controller", "duration_s", "seed", "metrics", "trace"]
    assert list(doc["metrics"])[:9] == [  # type: ignore[call-overload]
        "rms_error_m", "max_abs_error_m", "overshoot_m", "overshoot_pct", "settling_time_s",
        "steady_pp_m", "u_rms_pct", "saturation_fraction", "diverged"]


def test_overshoot_and_settling_of_a_step() -> None:
    t = np.arange(0, 60, 0.1)
    ref = np.where(t < 10, 1.0, 2.0)
    # a damped response from 1 to 2 m starting at 10 s that peaks 30 cm over
    s = np.clip(t - 10, 0, None)
    y = np.where(t < 10, 1.0, 2.0 - np.exp(-0.3 * s) * np.cos(0.6 * s))
    m = metrics.compute(make(t, ref, y))
    peak = float(np.max(y) - 2.0)
    assert abs(m["overshoot_m"] - peak) < 1e-6  # type: ignore[operator]
    assert abs(m["overshoot_pct"] - 100 * peak) < 1e-4  # type: ignore[operator]
    outside = np.nonzero(np.abs(y - 2.0) > 0.05)[0][-1]
    assert abs(m["settling_time_s"] - (t[outside + 1] - 10.0)) < 1e-9  # type: ignore[operator]
    assert m["diverged"] is False


def test_never_settled_is_none_and_steady_pp_uses_the_last_fifth() -> None:
    t = np.arange(0, 100, 0.1)
    ref = np.where(t < 10, 0.0, 1.0)
    y = ref + 0.2 * np.sin(t)  # never inside 5 cm
    m = metrics.compute(make(t, ref, y))
    assert m["settling_time_s"] is None
    assert abs(m["steady_pp_m"] - 0.4) < 0.01  # type: ignore[operator]


def test_steady_pp_is_against_the_filtered_reference() -> None:
    t = np.arange(0, 100, 0.1)
    r = np.minimum(t * 0.05, 3.0)  # a slow ramp the vehicle tracks exactly
    m = metrics.compute(make(t, np.full_like(t, 3.0), r, r=r))
    assert m["steady_pp_m"] == 0.0
    assert m["rms_error_m"] > 0.5  # type: ignore[operator]  # but far from the raw target


def test_diverged_when_far_from_the_reference_at_the_end() -> None:
    t = np.arange(0, 50, 0.1)
    ref = np.ones_like(t)
    m = metrics.compute(make(t, ref, ref + 0.05 * t))
    assert m["diverged"] is True


def test_disturbance_recovery_and_steps_stop_at_the_onset() -> None:
    t = np.arange(0, 100, 0.1)
    ref = np.where(t < 10, 1.0, 2.0)
    y = ref.copy()
    bump = (t >= 50) & (t < 60)
    y[bump] += 0.3 * np.sin(np.pi * (t[bump] - 50) / 10)
    sc = Scenario("d", disturbance=Disturbance(step_n=5.0, step_t=50.0))
    m = metrics.compute(make(t, ref, y, scenario=sc))
    assert m["overshoot_m"] == 0.0  # the push is not the step's overshoot
    assert abs(m["disturbance_peak_m"] - 0.3) < 1e-3  # type: ignore[operator]
    last_out = t[bump][np.abs(y[bump] - 2.0) > 0.05][-1]
    assert abs(m["recovery_time_s"] - (last_out + 0.1 - 50.0)) < 1e-6  # type: ignore[operator]


def test_command_rms_and_saturation_fraction() -> None:
    t = np.arange(0, 10, 0.1)
    tr = make(t, np.ones_like(t), np.ones_like(t), rpm=np.full_like(t, -30.0))
    tr.columns["reasons"][:50] = 8.0  # THRUST_SATURATED
    m = metrics.compute(tr)
    assert abs(m["u_rms_pct"] - 30.0) < 1e-9  # type: ignore[operator]
    assert m["saturation_fraction"] == 0.5


def test_saturation_fraction_is_per_step_from_the_step_to_its_settling() -> None:
    """A step saturated for its first second of 1.9 s to settle reads 10/19, however long
    the holds around it (over the whole run it would read 10 / 600)."""
    t = np.arange(0, 60, 0.1)
    ref = np.where(t < 10, 1.0, 2.0)
    y = np.where(t < 10, 1.0, np.minimum(1.0 + 0.5 * (t - 10), 2.0))  # settled from 11.9 s
    tr = make(t, ref, y)
    tr.columns["reasons"][(t >= 10 - 1e-9) & (t < 11 - 1e-9)] = 8.0  # THRUST_SATURATED
    m = metrics.compute(tr)
    assert m["settling_time_s"] is not None
    settled = float(m["settling_time_s"])  # type: ignore[arg-type]
    assert abs(m["saturation_fraction"] - 10 / round(settled / 0.1)) < 1e-6  # type: ignore[operator]
