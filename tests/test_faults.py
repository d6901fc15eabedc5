"""Fault specs, scenario-file faults and what each fault does to readings and the vehicle."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from config.schema import ConfigError
from sim.faults import FaultedDisturbance, FaultSet, load_scenario_file, parse_spec
from sim.world import Disturbance


def test_spec_parses_kind_value_start_and_duration() -> None:
    f = parse_spec("depth-spike:50@30+0.5")
    assert (f.kind, f.value, f.start_s, f.duration_s) == ("depth-spike", 50.0, 30.0, 0.5)
    assert f.active(30.0) and f.active(30.49) and not f.active(30.5) and not f.active(29.9)
    stays = parse_spec("buoyancy:-3.5@60")
    assert stays.duration_s is None and stays.active(1e6) and stays.end_s == math.inf
    assert parse_spec("reboot@10").duration_s == 3.0  # default time down


@pytest.mark.parametrize("spec, needle", [
    ("depth-spike@3", "needs a value"),
    ("warp-drive@3", "unknown fault kind"),
    ("depth-nan", "expected KIND"),
    ("depth-nan@x", "must be numbers"),
    ("depth-nan@-1", "start must be"),
    ("depth-nan@1+0", "duration must be"),
    ("link-cut@5", "needs a duration"),
    ("thruster-stuck:nan@1", "finite"),
])
def test_bad_specs_fail_with_one_line_naming_the_spec(spec: str, needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_spec(spec)
    assert needle in str(info.value) and spec in str(info.value)


def test_freeze_repeats_the_last_reading_before_the_fault_then_releases() -> None:
    fs = FaultSet([parse_spec("depth-freeze@1+1")])
    assert fs.reading("depth", 0.5, 2.0) == 2.0
    assert fs.reading("depth", 1.0, 2.5) == 2.0
    assert fs.reading("depth", 1.5, 3.0) == 2.0
    assert fs.reading("depth", 2.0, 3.5) == 3.5


def test_spike_bias_and_nan_change_readings_only_in_their_window() -> None:
    fs = FaultSet([parse_spec("depth-spike:50@1+0.2"), parse_spec("depth-bias:0.3@0"),
                   parse_spec("altimeter-nan@2+1"), parse_spec("attitude-bias:0.1@0")])
    assert fs.reading("depth", 0.5, 1.0) == pytest.approx(1.3)
    assert fs.reading("depth", 1.1, 1.0) == pytest.approx(51.3)
    assert math.isnan(fs.reading("altimeter", 2.5, 4.0))  # type: ignore[arg-type]
    assert fs.reading("altimeter", 3.5, 4.0) == 4.0
    assert fs.reading("attitude", 0.0, (0.0, 0.02)) == pytest.approx((0.1, 0.12))


def test_vehicle_and_link_faults_report_their_windows() -> None:
    fs = FaultSet([parse_spec("thruster-stuck:40@1+1"), parse_spec("buoyancy:5@2"),
                   parse_spec("link-cut@3+1"), parse_spec("reboot@4+2"),
                   parse_spec("depth-dropout@5+1")])
    assert fs.stuck_rpm(0.5) is None and fs.stuck_rpm(1.5) == 40.0
    assert fs.extra_force(1.0) == 0.0 and fs.extra_force(9.0) == 5.0
    assert fs.link_cut(3.5) and not fs.link_cut(4.0)
    assert fs.new_reboot(3.9) is None
    assert fs.new_reboot(4.1) is not None and fs.new_reboot(4.2) is None  # reported once
    assert fs.rebooting(5.9) and not fs.rebooting(6.0)
    assert fs.silent("depth", 5.5) and not fs.silent("altimeter", 5.5)
    push = FaultedDisturbance(Disturbance(step_n=10.0, step_t=0.0), fs)
    assert push.force_at(3.0) == pytest.approx(15.0)
    assert len(fs.describe()) == 5


def test_scenario_file_carries_faults_and_the_sim_schema(tmp_path: Path) -> None:
    path = tmp_path / "rehearsal.toml"
    path.write_text("""
base = "step-noise"
duration_s = 60.0

[[faults]]
kind = "depth-freeze"
start_s = 20.0
duration_s = 15.0

[[faults]]
kind = "buoyancy"
start_s = 30.0
value = 4.0
""")
    scenario, faults = load_scenario_file(path)
    assert scenario.duration_s == 60.0 and scenario.depth_sensor.noise_m == 0.03
    assert [(f.kind, f.start_s, f.duration_s, f.value) for f in faults] == [
        ("depth-freeze", 20.0, 15.0, 0.0), ("buoyancy", 30.0, None, 4.0)]


def test_scenario_file_fault_errors_name_the_entry(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('[[faults]]\nkind = "depth-spike"\nstart_s = 1.0\nwhen = 3\n')
    with pytest.raises(ConfigError, match=r"faults\[0\]: unknown key 'when'"):
        load_scenario_file(path)
    path.write_text('[[faults]]\nkind = "depth-spike"\nstart_s = "soon"\nvalue = 1\n')
    with pytest.raises(ConfigError, match=r"faults\[0\].start_s"):
        load_scenario_file(path)
