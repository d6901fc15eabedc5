"""LQR design (`fathom gains`): thesis poles, margins, designed gains, writing a config."""

import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np

from config.load import load, with_overrides
from config.settings import Settings
from service.offline.design import bryson, design

ROOT = Path(__file__).resolve().parents[1]


def test_thesis_precise_gains_give_the_thesis_poles() -> None:
    """The thesis's law leaves δ to the integral (no δ̂, so no leak): its poles."""
    thesis = with_overrides(Settings(), {"controllers.precise.use_delta_estimate": False})
    poles = design(thesis, "precise").configured_poles
    assert any(abs(p - (-0.96)) < 0.01 for p in poles)
    assert any(abs(p - complex(-0.14, 0.12)) < 0.01 for p in poles)
    assert any(abs(p - complex(-0.14, -0.12)) < 0.01 for p in poles)


def test_poles_include_the_configured_integral_leak() -> None:
    """Shipped: δ̂ cancelled and the integral leaking at 0.1/s, (s + λ)(s² + kd s + kp) + ki."""
    poles = design(Settings(), "precise").configured_poles
    assert np.allclose(poles, [-0.96558, complex(-0.18656, -0.17403),
                               complex(-0.18656, 0.17403)], atol=1e-4)
    g = Settings().controllers.precise
    char = np.polyadd(np.polymul([1.0, g.integral_leak], [1.0, g.kd, g.kp]), [g.ki])
    assert np.allclose(sorted(np.roots(char), key=lambda p: (p.real, p.imag)), poles)
    no_leak = with_overrides(Settings(), {"controllers.precise.integral_leak": 0.0})
    assert any(abs(p - (-0.9602)) < 1e-4 for p in design(no_leak, "precise").configured_poles)


def test_designed_gains_solve_the_riccati_problem() -> None:
    import control

    d = design(Settings(), "simple")
    a = np.array([[0, 1, 0], [0, 0, 1], [0, 0, -0.13]])
    b = np.array([[0], [0], [0.0202]])
    q, r = bryson(Settings().controllers.simple.lqr)
    k, _, _ = control.lqr(a, b, q, r)
    assert np.allclose([d.designed["ki"], d.designed["kp"], d.designed["kd"]], k[0])
    assert all(p.real < 0 for p in d.designed_poles + d.configured_poles)


def test_simple_controller_reports_margins() -> None:
    m = design(Settings(), "simple").configured_margins
    assert m is not None and m.phase_margin_deg > 30.0 and m.gain_margins


def test_cli_prints_and_writes_designed_gains(tmp_path: Path) -> None:
    cfg = tmp_path / "v.toml"
    cfg.write_text("[safety]\nmax_depth_m = 5.0\n")
    proc = subprocess.run([sys.executable, "-m", "service", "gains", "--controller",
                           "precise", "--write", str(cfg)], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "-0.9656" in proc.stdout and "-0.1866" in proc.stdout
    written = load(cfg)
    d = design(Settings(), "precise")
    assert written.controllers.precise.kp == d.designed["kp"]
    assert written.safety.max_depth_m == 5.0


def test_predicted_hold_noise_agrees_with_the_closed_loop() -> None:
    """hold_noise's linear prediction against the real core and world: 5 Hz depth with 2 cm
    noise, a 400 s hold (the depth error is slow: shorter holds scatter its σ by 20 %) —
    depth σ within 25 %, command σ within 40 % (the thruster curve is linearised at the
    hold)."""
    from service.offline import closed_loop
    from service.offline.hold_noise import hold_noise
    from sim.scenarios import Scenario
    from sim.world import DepthSensor

    settings = with_overrides(Settings(), {"mavlink.sensor_rate_hz": 5.0,
                                           "observer.depth_noise_m": 0.02})
    sc = Scenario("hold", duration_s=420.0, z0=2.0, points=((0.0, 2.0),),
                  depth_sensor=DepthSensor(rate_hz=5.0, noise_m=0.02))
    for controller in ("precise", "simple"):
        run = closed_loop.run(sc, controller, settings)
        held = run["t"] >= 20.0
        depth_std = float(np.std(run["value"][held]))
        command_std = float(np.std(run["rpm_pct"][held]))
        p = hold_noise(settings, controller)
        assert abs(p.depth_std_m - depth_std) <= 0.25 * depth_std
        assert abs(p.command_std_pct - command_std) <= 0.4 * command_std


def test_the_quiet_hold_trade_is_printed() -> None:
    """Less process noise in the observer: quieter thrusters, a larger error under a force."""
    d = design(Settings(), "precise")
    assert d.hold is not None and len(d.quieter) == 2
    quiet = [d.hold, *(h for _f, h in d.quieter)]
    assert all(a.command_std_n > b.command_std_n for a, b in itertools.pairwise(quiet))
    assert quiet[-1].force_peak_m > quiet[0].force_peak_m


def test_gains_report_the_capability_and_the_reference_limits_it_gives() -> None:
    """fathom gains' capability block: the vehicle's figures, and the [reference] fractions
    turned into limits per direction (absolute limits both ways when no fraction is set)."""
    from service.offline.design import capability_report, render_capability

    shipped = capability_report(Settings())
    assert round(shipped["speed_down_mps"], 3) == 0.816
    assert round(shipped["rest_to_rest_4m_down_s"], 2) == 5.43
    assert shipped["reference_speed_up_mps"] == shipped["reference_speed_down_mps"] == 0.4
    frac = capability_report(with_overrides(Settings(), {"reference.speed_fraction": 0.9,
                                                         "reference.accel_fraction": 0.9}))
    assert abs(frac["reference_speed_down_mps"] - 0.9 * frac["speed_down_mps"]) < 1e-12
    assert abs(frac["reference_accel_up_mps2"] - 0.9 * frac["accel_up_mps2"]) < 1e-12
    text = render_capability(frac)
    assert "terminal speed" in text and "bang-bang down" in text and "0.734" in text
