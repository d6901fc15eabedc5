"""`fathom replay`: the real core over a recorded tick log reproduces, or differs as it should."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from core_flight import fly

from config.load import DEFAULT_CONFIG, with_overrides
from config.settings import Settings
from config.types import Setpoint
from service.cli import main
from service.core.tick import ControlCore
from service.offline.replay import ReplayError, branches, read_ticks, replay
from service.offline.toml_edit import update_file
from service.runtime.ticklog import COLUMNS, row
from sim.world import DepthSensor, Plant


def record_flight(path: Path, settings: Settings, seed: int = 4) -> None:
    """A 120 s in-process flight at 10 Hz written as the recorder's tick CSV."""
    core = ControlCore(settings)
    plant = Plant(settings.vehicle.model, settings.vehicle.thrusters, z0=1.0)
    sensor = DepthSensor(rate_hz=5.0, noise_m=0.02, spike_prob=0.01)
    rng = np.random.default_rng(seed)

    def operator(k: int, t: float) -> None:
        if k == 30:
            assert core.engage(t) is None
        if k == 100:
            assert core.set_setpoint(t, Setpoint("depth", 3.0)) is None
        if k == 700:
            assert core.set_setpoint(t, Setpoint("depth", 1.5)) is None
        if k == 1100:
            core.disengage(t)

    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for t, _, out in fly(core, plant, sensor, rng, 1200, operator):
            w.writerow(["" if v is None else v for v in row(out, 0.0, 1.7e9 + t)])


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "fathom-test.000.ticks.csv"
    record_flight(path, Settings())
    return path


def test_replay_with_the_flight_config_reproduces_the_commands(flight: Path) -> None:
    result = replay(read_ticks([flight]), Settings())
    s = result.stats()
    assert s["ticks_compared"] > 900
    assert s["active_mismatch_ticks"] == 0
    assert s["rpm_diff_max_pct"] < 0.5
    assert s["z_est_diff_rms_m"] < 0.005


def test_replay_with_new_gains_shows_a_different_command(flight: Path,
                                                         tmp_path: Path) -> None:
    cfg = tmp_path / "stiffer.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text())
    update_file(cfg, {"controllers.precise.kp": 0.9, "controllers.precise.kd": 2.0})
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    assert main(["replay", str(flight), "--config", str(cfg), "--json", str(out),
                 "--plot", str(png)]) == 0
    s = json.loads(out.read_text())
    assert s["rpm_diff_rms_pct"] > 1.0
    assert s["ticks_compared"] > 900
    assert png.stat().st_size > 10_000


def test_a_branch_forks_the_core_at_a_tick_and_goes_on_bit_identically(flight: Path) -> None:
    rows = read_ticks([flight])
    whole = replay(rows, Settings())
    stiffer = with_overrides(Settings(), {"controllers.precise.kp": 0.9,
                                          "controllers.precise.kd": 2.0})
    same, other = branches(rows, Settings(), 60.0, [Settings(), stiffer])
    for name in ("replayed", "replayed_active", "z_replayed", "delta_replayed"):
        assert np.array_equal(getattr(same, name), getattr(whole, name), equal_nan=True)
    assert same.refusals == whole.refusals
    before = whole.t < 60.0  # other gains from 60 s on: the same before, another command after
    assert np.array_equal(other.replayed[before], whole.replayed[before])
    assert np.abs(other.replayed[~before] - whole.replayed[~before]).max() > 1.0


def test_replay_refuses_a_file_that_is_not_a_tick_log(tmp_path: Path) -> None:
    bad = tmp_path / "x.csv"
    bad.write_text("time_s,depth_m,rpm_pct\n0,1,0\n0.1,1,0\n")
    with pytest.raises(ReplayError, match="not a tick log"):
        read_ticks([bad])
    assert main(["replay", str(tmp_path / "none.tlog")]) == 2  # a missing input: usage


def test_identify_reads_the_tick_log_of_a_flight(flight: Path) -> None:
    """The tick log is a CSV trial too. Two closed-loop steps are too little for the least
    squares alone (it says so), while the output error pins the plant within its own 3σ."""
    from config.vehicle import ThrusterCurve
    from service.core.ident.regression import theta_of
    from service.offline.logs import read_csv
    from service.offline.trial import Options, identify_trial
    trial = read_csv(flight)
    assert trial.t.size < 700  # held depth values collapsed to the 5 Hz samples
    assert np.isnan(trial.cmd_pct[:20]).all()  # released before the engage: unknown thrust
    ls = identify_trial(trial, ThrusterCurve(), Options(method="least-squares"))
    assert any("poorly determined" in w for w in ls.warnings), ls.warnings
    ident = identify_trial(trial, ThrusterCurve(), Options())
    assert ident.output_error is not None
    truth = theta_of(Settings().vehicle.model)
    assert np.all(np.abs(ident.fit.theta - truth) < 3.0 * ident.fit.stderr), ident.fit
