"""Offline identification (`fathom identify`): kernels, readers, accuracy and warnings."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import savgol_coeffs

from config.load import DEFAULT_CONFIG, load
from config.settings import MavlinkSettings
from config.vehicle import HeaveModel, ThrusterCurve
from service.cli import main
from service.core.excitation import Excitation, ExcitationPlan
from service.core.ident.kernels import kernels
from service.core.ident.regression import least_squares, regression_rows
from service.offline.logs import TlogOptions, read_csv, read_tlog
from service.offline.synthetic import TrialSetup, simulate_trial
from service.offline.trial import Options, Trial, identify_trial

CURVE = ThrusterCurve()
# A vehicle that is not the configured one, so nothing can pass by echoing the config.
TRUE = HeaveModel().scaled(alpha=1.2, beta=0.8, gamma=0.9, delta=-1.5)


@pytest.fixture(scope="module")
def trial() -> Trial:
    """Ten minutes of PRBS at 5 Hz depth with noise, quantisation, spikes and dropouts."""
    return simulate_trial(TrialSetup(model=TRUE, plan=ExcitationPlan(duration_s=600.0)))


def write_csv(path: Path, trial: Trial) -> None:
    """The trial as `time_s,depth_m,rpm_pct` (commands on every row, depth where sampled)."""
    depth = dict(zip(np.round(trial.t, 3), trial.depth, strict=True))
    lines = ["time_s,depth_m,rpm_pct"]
    for t, u in zip(trial.cmd_t, trial.cmd_pct, strict=True):
        d = depth.get(round(float(t), 3))
        lines.append(f"{t:.3f},{'' if d is None else f'{d:.4f}'},{u:.3f}")
    path.write_text("\n".join(lines) + "\n")


def test_kernels_are_savitzky_golay_and_consistent() -> None:
    k = kernels(11, 2, 0.2)
    assert np.allclose(k.accel, savgol_coeffs(11, 2, deriv=2, delta=0.2, use="dot"))
    assert k.smooth.sum() == pytest.approx(1.0)
    t = np.arange(11) * 0.2
    z = 0.3 * t**2 + 0.5 * t + 1.0
    assert k.accel @ z == pytest.approx(0.6)
    assert k.velocity @ z == pytest.approx(0.6 * t[5] + 0.5)


def test_noiseless_rows_fit_the_model_exactly_through_thrust_steps() -> None:
    setup = TrialSetup(model=TRUE, plan=ExcitationPlan(duration_s=200.0), noise_m=0.0,
                       quantum_m=0.0, spike_prob=0.0, dropout_prob=0.0, command_hz=5.0)
    tr = simulate_trial(setup)
    from service.core.ident.regression import interval_means
    thrust = interval_means(tr.cmd_t, np.array([CURVE.thrust(u) for u in tr.cmd_pct]),
                            tr.t, 0.2)
    rows = regression_rows(tr.depth, thrust, kernels(11, 2, 0.2))
    fit = least_squares(rows.h, rows.y)
    truth = np.array([TRUE.alpha, TRUE.beta, TRUE.gamma, TRUE.delta])
    assert np.allclose(fit.theta[:3], truth[:3], rtol=0.05)
    assert fit.theta[3] == pytest.approx(TRUE.delta, abs=0.002)


def test_identify_recovers_plant_from_noisy_5hz_trial(trial: Trial) -> None:
    ident = identify_trial(trial, CURVE, Options())
    a, b, g, d = ident.fit.theta
    assert a == pytest.approx(TRUE.alpha, rel=0.10)
    assert b == pytest.approx(TRUE.beta, rel=0.10)
    assert g == pytest.approx(TRUE.gamma, rel=0.10)
    assert abs(d - TRUE.delta) < 0.01
    assert ident.warnings == ()
    assert np.all(ident.fit.stderr > 0) and ident.fit.condition < 100


def test_poorly_excited_trial_gets_the_warnings() -> None:
    """A hold with small downward-only thrust changes: no sign change, tiny speed range."""
    hold = ExcitationPlan(duration_s=120.0, bias_pct=12.0, level_min_pct=3.0,
                          level_max_pct=6.0, band_top_m=0.5, band_bottom_m=30.0)
    tr = simulate_trial(TrialSetup(model=TRUE, plan=hold, z0=4.0), Excitation(hold))
    ident = identify_trial(tr, CURVE, Options())
    text = " ".join(ident.warnings)
    assert "thrust never changes sign" in text
    assert "speed range too small" in text


def test_too_few_samples_is_refused_or_warned() -> None:
    short = ExcitationPlan(duration_s=12.0)
    tr = simulate_trial(TrialSetup(model=TRUE, plan=short))
    ident = identify_trial(tr, CURVE, Options())
    assert any("too few samples" in w for w in ident.warnings)
    with pytest.raises(ValueError, match="too few samples"):
        identify_trial(Trial(tr.t[:8], tr.depth[:8], tr.cmd_t, tr.cmd_pct), CURVE, Options())


def test_cli_identifies_a_csv_and_writes_json_plot_and_config(trial: Trial,
                                                               tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]
                                                               ) -> None:
    log = tmp_path / "trial.csv"
    write_csv(log, trial)
    back = read_csv(log)
    assert back.t.size == trial.t.size and back.cmd_t.size == trial.cmd_t.size
    cfg = tmp_path / "vehicle.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text())
    out = tmp_path / "fit.json"
    png = tmp_path / "fit.png"
    rc = main(["identify", str(log), "--json", str(out), "--plot", str(png),
               "--write-config", str(cfg)])
    assert rc == 0
    text = capsys.readouterr().out
    for word in ("α", "β", "γ", "δ", "m + Ma", "Zw|w|", "W + B", "residual RMS",
                 "condition number"):
        assert word in text
    doc = json.loads(out.read_text())
    assert doc["parameters"]["gamma"]["value"] == pytest.approx(TRUE.gamma, rel=0.1)
    assert doc["derived"]["total_mass_kg"] == pytest.approx(1 / TRUE.gamma, rel=0.1)
    assert png.stat().st_size > 10_000
    written = load(cfg).vehicle.model
    assert written.beta == pytest.approx(doc["parameters"]["beta"]["value"])
    assert written.mass == 30.0


def test_cli_strict_fails_on_a_poor_trial(tmp_path: Path) -> None:
    hold = ExcitationPlan(duration_s=60.0, bias_pct=12.0, level_min_pct=3.0,
                          level_max_pct=6.0, band_top_m=0.5, band_bottom_m=30.0)
    log = tmp_path / "hold.csv"
    write_csv(log, simulate_trial(TrialSetup(model=TRUE, plan=hold, z0=4.0)))
    assert main(["identify", str(log)]) == 0
    assert main(["identify", str(log), "--strict"]) == 1


def test_csv_without_the_columns_is_a_clear_error(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "bad.csv"
    log.write_text("a,b\n1,2\n")
    assert main(["identify", str(log)]) == 1
    assert "time_s" in capsys.readouterr().err


def write_tlog(path: Path, trial: Trial, mav: MavlinkSettings, surface_hpa: float) -> None:
    """A tlog as the recorder writes it: 8-byte big-endian µs timestamp, then the frame."""
    from protocol.mavlink.dialect import mavlink2 as mavlink
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
    events: list[tuple[float, bytes]] = []
    rho_g = mav.water_density * mav.gravity
    for t, d in zip(trial.t, trial.depth, strict=True):
        press = surface_hpa + d * rho_g / 100.0
        msg = enc.scaled_pressure2_encode(int(t * 1000), press, 0.0, 1500)
        events.append((t, msg.pack(enc)))
    for t, u in zip(trial.cmd_t, trial.cmd_pct, strict=True):
        pwm = round(mav.pwm_neutral - u * mav.pwm_span / 100.0)
        chans = [65535] * 18
        chans[mav.throttle_channel - 1] = pwm
        msg = gcs.rc_channels_override_encode(1, 1, *chans)
        events.append((t, msg.pack(gcs)))
    events.sort(key=lambda e: e[0])
    t0 = 1.7e9
    with path.open("wb") as fh:
        for t, frame in events:
            fh.write(struct.pack(">Q", int((t0 + t) * 1e6)) + frame)


def test_tlog_reader_gives_the_same_identification(trial: Trial, tmp_path: Path) -> None:
    mav = MavlinkSettings()
    log = tmp_path / "trial.tlog"
    write_tlog(log, trial, mav, surface_hpa=1013.0)
    back = read_tlog(log, mav, TlogOptions())
    # a repeated reading is a held one, not a sample (1 mm quantisation repeats a few,
    # mostly in the slow drifts of the low PRBS levels): under 1 % are lost
    assert 0.99 * trial.t.size <= back.t.size <= trial.t.size
    idx = np.searchsorted(trial.t, back.t - 1e-4)
    assert np.allclose(trial.t[idx], back.t, atol=1e-3)
    # the lowest pressure is taken as the surface: depths come back shifted by the minimum
    assert np.allclose(back.depth, trial.depth[idx] - trial.depth.min(), atol=0.002)
    ident = identify_trial(back, CURVE, Options())
    assert ident.fit.theta[2] == pytest.approx(TRUE.gamma, rel=0.1)
    assert ident.fit.theta[1] == pytest.approx(TRUE.beta, rel=0.1)
    # the CLI path reads it too (pressure, rc_override as configured)
    assert main(["identify", str(log), "--surface-hpa", "1013"]) == 0


def test_known_thruster_delay_and_lag_are_modelled() -> None:
    """The Medusa stack's thrusters (0.35 s delay, 0.3 s lag, 8.6 % dead zone): ignoring them
    biases the fit badly; giving them back recovers the plant."""
    from service.core.excitation import Excitation
    from sim.world import DepthSensor, Plant
    rng = np.random.default_rng(0)
    plant = Plant(TRUE, CURVE, z0=3.0, delay_s=0.35, lag_s=0.3, dead_zone_pct=8.6)
    sensor = DepthSensor(rate_hz=5.0, noise_m=0.02, quantum_m=0.001)
    ex = Excitation(ExcitationPlan(duration_s=600.0))
    ts, zs, us, last = [], [], [], None
    for k in range(6000):
        t = k * 0.1
        y = sensor.sample(t, plant, rng)
        if y is not None:
            ts.append(t)
            zs.append(y)
            last = y
        us.append(ex.command(t, last))
        plant.step(0.1, us[-1])
    tr = Trial(np.array(ts), np.array(zs), np.arange(6000) * 0.1, np.array(us))
    naive = identify_trial(tr, CURVE, Options()).fit
    assert abs(naive.theta[2] / TRUE.gamma - 1) > 0.2
    fit = identify_trial(tr, CURVE, Options(thrust_delay_s=0.35, thrust_lag_s=0.3,
                                            dead_zone_pct=8.6)).fit
    assert fit.theta[1] == pytest.approx(TRUE.beta, rel=0.10)
    assert fit.theta[2] == pytest.approx(TRUE.gamma, rel=0.10)
    assert abs(fit.theta[3] - TRUE.delta) < 0.01
    assert fit.theta[0] == pytest.approx(TRUE.alpha, rel=0.25)


def test_rotated_tlogs_read_as_one_flight(trial: Trial, tmp_path: Path) -> None:
    """The recorder rotates by size: two consecutive files are one trial."""
    mav = MavlinkSettings()
    whole = tmp_path / "whole.tlog"
    write_tlog(whole, trial, mav, surface_hpa=1013.0)
    data = whole.read_bytes()
    from protocol.recorder import read_tlog as split_records
    records = split_records(whole)
    half = sum(8 + len(frame) for _, frame in records[: len(records) // 2])
    a, b = tmp_path / "f.000.tlog", tmp_path / "f.001.tlog"
    a.write_bytes(data[:half])
    b.write_bytes(data[half:])
    from service.offline.logs import read_log
    one = read_log(str(whole), mav, TlogOptions())
    two = read_log([str(a), str(b)], mav, TlogOptions())
    assert np.array_equal(one.t, two.t) and np.array_equal(one.depth, two.depth)
    assert np.array_equal(one.cmd_pct, two.cmd_pct)
    assert main(["identify", str(a), str(b)]) == 0


def test_a_reversed_thrust_sign_is_called_unphysical(trial: Trial) -> None:
    flipped = Trial(trial.t, trial.depth, trial.cmd_t, -trial.cmd_pct)
    ident = identify_trial(flipped, CURVE, Options())
    assert any("unphysical" in w for w in ident.warnings)


def test_an_option_out_of_its_settings_range_is_one_clear_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`--shoot`, `--window`, … stand for `[identification]` settings and are checked like
    them: exit 2, one line naming the setting, the value and the allowed range."""
    log = tmp_path / "t.csv"
    log.write_text("time_s,depth_m,rpm_pct\n0,1,0\n")
    assert main(["identify", str(log), "--shoot", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["fathom identify: config error: identification.shoot_s: got -1.0 (float); "
                   "expected a number in [2.0, 600.0]"]
