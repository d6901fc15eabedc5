"""The thesis's findings (SPEC §8) as behaviour of the real core against the simulated world.

Shipped config, catalog scenarios, noise on where the thesis had it. Where our design beats
the thesis (time-optimal reference limits, the observer's δ estimate) the better figure is
asserted.
"""

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from config.types import Mode
from service.core.tick import ControlCore, TickInputs, TickOutput
from service.offline import closed_loop, metrics
from service.offline.closed_loop import Trace
from sim import scenarios


@cache
def trace(name: str, controller: str, duration: float | None = None) -> Trace:
    sc = scenarios.get(name)
    if duration is not None:
        sc = replace(sc, duration_s=duration)
    return closed_loop.run(sc, controller)


@cache
def m(name: str, controller: str) -> dict[str, object]:
    return metrics.compute(trace(name, controller))


def num(name: str, controller: str, key: str) -> float:
    v = m(name, controller)[key]
    assert isinstance(v, float), f"{name}/{controller}: {key} = {v!r}"
    return v


def test_runs_are_deterministic_for_a_seed() -> None:
    sc = replace(scenarios.get("step-noise"), duration_s=20.0)
    a, b = closed_loop.run(sc, "precise", seed=7), closed_loop.run(sc, "precise", seed=7)
    c = closed_loop.run(sc, "precise", seed=8)
    assert np.array_equal(a["value"], b["value"])
    assert not np.array_equal(a["value"], c["value"])


def test_the_core_is_engaged_through_its_api_and_sees_only_sensor_samples() -> None:
    tr = trace("step", "precise")
    assert any(e.code == "engaged" for e in tr.events)
    assert tr["engaged"][0] == 0.0 and np.all(tr["engaged"][1:] == 1.0)
    assert tr["estimate"][-1] != tr["value"][-1]  # the estimate is the observer's, not truth
    assert abs(tr["estimate"][-1] - tr["value"][-1]) < 0.01


def test_every_thruster_command_is_the_real_core_ticks_output(
        monkeypatch: pytest.MonkeyPatch) -> None:
    commands: list[float] = []
    real_tick = ControlCore.tick

    def spy(self: ControlCore, inputs: TickInputs) -> TickOutput:
        out = real_tick(self, inputs)
        commands.append(out.command.rpm_pct if out.command.active else 0.0)
        return out

    monkeypatch.setattr(ControlCore, "tick", spy)
    tr = closed_loop.run(replace(scenarios.get("step-noise"), duration_s=15.0), "precise")
    assert commands == list(tr["rpm_pct"])


def test_simple_controller_overshoots_a_1m_step_by_15_to_40_pct() -> None:
    for name in ("step", "step-noise"):
        assert 15.0 <= num(name, "simple", "overshoot_pct") <= 40.0


def test_precise_controller_settles_in_at_most_0_6_of_the_simple_time() -> None:
    for name in ("step", "step-noise"):
        assert num(name, "precise", "settling_time_s") <= 0.6 * num(name, "simple",
                                                                   "settling_time_s")


def test_precise_step_approaches_the_time_optimal_bound_of_the_reference_limits() -> None:
    # Beyond the thesis: with |r̈| ≤ a and |ṙ| ≤ v a 1 m step cannot settle faster than the
    # bang-bang profile; the precise controller reaches the 5 % band within 15 % of it.
    ref = trace("step", "precise").settings.reference
    a, v = ref.max_accel_mps2, ref.max_speed_mps
    bound = 2.0 * math.sqrt(1.0 / a) if math.sqrt(a * 1.0) <= v else 1.0 / v + v / a
    assert num("step", "precise", "settling_time_s") <= 1.15 * bound
    assert num("step", "precise", "overshoot_pct") < 2.0


def test_precise_controller_tracks_the_filtered_reference_within_2cm() -> None:
    tr = trace("step", "precise")
    after_engage = tr["t"] > 5.0
    err = np.abs(tr["value"] - tr["filtered_reference"])[after_engage]
    assert float(np.max(err)) < 0.02


def test_simple_controller_falls_behind_quick_steps() -> None:
    assert num("quick-steps-noise", "simple", "max_tracking_error_m") > 0.5
    assert num("quick-steps-noise", "simple", "rms_error_m") > 1.25 * num(
        "quick-steps-noise", "precise", "rms_error_m")
    assert num("quick-steps", "simple", "overshoot_pct") > 100.0  # overruns the next step


def test_precise_controller_follows_quick_steps_with_oscillation_under_10cm() -> None:
    for name in ("quick-steps", "quick-steps-noise"):
        assert num(name, "precise", "max_tracking_error_m") < 0.10
        assert num(name, "precise", "steady_pp_m") < 0.20  # amplitude < 10 cm
        assert m(name, "precise")["diverged"] is False


def test_precise_controller_recovers_from_step_and_pulse_disturbances() -> None:
    quick = m("step-disturbance", "precise")["recovery_time_s"]
    slow = m("step-disturbance", "simple")["recovery_time_s"]
    assert isinstance(quick, float) and isinstance(slow, float) and quick < 0.8 * slow
    for name in ("step-disturbance", "pulse-disturbance"):
        rec = m(name, "precise")["recovery_time_s"]
        assert isinstance(rec, float) and rec < 50.0, (name, rec)
        assert num(name, "precise", "disturbance_peak_m") < 0.35
        tr = trace(name, "precise")
        assert abs(tr["value"][-1] - tr["reference"][-1]) < 0.05


def test_the_bias_estimate_finds_the_true_buoyancy() -> None:
    for name in ("buoyancy-bias", "heavy-bias"):
        tr = trace(name, "precise")
        tail = tr["t"] > 0.8 * tr["t"][-1]
        assert abs(float(np.mean(tr["delta_hat"][tail])) - tr.delta_true) < 0.01


def test_heavy_bias_is_held_by_both_depth_controllers() -> None:
    for controller in ("simple", "precise"):
        tr = trace("heavy-bias", controller)
        tail = tr["t"] > 0.8 * tr["t"][-1]
        assert float(np.max(np.abs(tr["value"][tail] - 2.0))) < 0.05
        assert m("heavy-bias", controller)["diverged"] is False
        assert float(np.mean(tr["rpm_pct"][tail])) > 70.0  # ~80 % down holds the float


def test_altitude_controller_holds_altitude_over_terrain_steps() -> None:
    tr = trace("terrain-steps", "altitude")
    assert tr.controller == "altitude" and int(Mode.ALTITUDE) == 3
    # beyond the thesis: the fused observer's floor-rate state follows the ramps
    assert num("terrain-steps", "altitude", "max_abs_error_m") < 0.25
    assert num("terrain-steps", "altitude", "rms_error_m") < 0.10
    assert num("terrain-steps", "altitude", "steady_pp_m") < 0.25
    assert tr.floor_contacts == 0
    floor_moves = float(np.ptp(tr["floor"]))
    assert floor_moves > 2.0 and float(np.ptp(tr["depth"])) > 0.8 * floor_moves


def test_mismatch_50_stays_stable_with_at_most_2_5x_the_nominal_oscillation() -> None:
    assert m("mismatch-50", "precise")["diverged"] is False
    assert num("mismatch-50", "precise", "steady_pp_m") <= 2.5 * num(
        "quick-steps-noise", "precise", "steady_pp_m")
    assert num("mismatch-50", "precise", "max_tracking_error_m") < 0.5


def test_sea_trial_two_dives_hold_1m_with_a_surfacing_pause() -> None:
    tr = trace("sea-trial", "simple")
    t, z = tr["t"], tr["depth"]
    for end in (60.0, 150.0):  # the end of each dive
        hold = (t > end - 10.0) & (t <= end)
        assert float(np.max(np.abs(z[hold] - 1.0))) < 0.1
    pause = (t > 80.0) & (t < 85.0)
    assert np.all(tr["engaged"][pause] == 0.0) and float(np.max(z[pause])) < 0.1
    assert num("sea-trial", "simple", "overshoot_m") > 0.1  # the thesis saw ~20 cm
