"""End to end (issue #13): `fathom identify --manoeuvre` flies through the core's governor, so
the envelope's floor rule holds — against `fathom sitl` over a flat sea floor close under a
band that reaches past it, the SITL's own truth shows the vehicle never went closer to the
floor than `safety.min_altitude_m` (the governor's floor guard stops the descent above it,
the run ends, the core flies on until the vehicle stops sinking), and the tool says why."""

from __future__ import annotations

import csv
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import wait_for
from test_tick import Loop

from config.load import DEFAULT_CONFIG, with_overrides
from config.settings import Settings
from config.types import Setpoint
from service.core.excitation import ExcitationPlan
from service.offline.toml_edit import update_file

SPEED = 5.0  # SITL seconds per wall second
FLOOR_M = 6.0  # flat sea floor; the band's bottom (5.8 m) is 0.2 m above it
MIN_ALTITUDE_M = 1.0  # the shipped profile's safety.min_altitude_m

SCENARIO = f"""
name = "floor-close"
description = "a flat sea floor {FLOOR_M} m down, under the manoeuvre's band"
duration_s = 900.0
z0 = 3.0

[floor]
kind = "flat"
depth = {FLOOR_M}

[depth_sensor]
rate_hz = 5.0
noise_m = 0.03

[altimeter]
noise_m = 0.02
"""


@pytest.mark.e2e
def test_the_manoeuvre_keeps_the_floor_clearance(tmp_path: Path) -> None:
    cfg = tmp_path / "vehicle.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text())
    update_file(cfg, {"safety.min_altitude_m": MIN_ALTITUDE_M,
                      # at 5× the wall jitter of a loaded machine is 5× longer in vehicle time
                      "safety.depth_timeout_s": 10.0, "safety.autopilot_timeout_s": 15.0})
    scenario = tmp_path / "floor-close.toml"
    scenario.write_text(SCENARIO)
    truth = tmp_path / "truth.csv"
    sitl = subprocess.Popen(
        [sys.executable, "-m", "service", "sitl", "--config", str(cfg), "--endpoint",
         "tcpin:127.0.0.1:0", "--scenario-file", str(scenario), "--speed", str(SPEED),
         "--seed", "3", "--failsafe-timeout", "0", "--truth-file", str(truth)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ident = None
    try:
        assert sitl.stdout is not None
        ready = str(wait_for(lambda: _ready_line(sitl), 120, "fathom sitl's 'ready on' line"))
        port = re.search(r"ready on \S+:(\d+)", ready).group(1)  # type: ignore[union-attr]
        ident = subprocess.Popen(
            [sys.executable, "-m", "service", "identify", str(tmp_path / "trial.tlog"),
             "--config", str(cfg), "--manoeuvre", f"tcp:127.0.0.1:{port}", "--arm",
             "--band", "2", str(FLOOR_M - 0.2), "--duration", "600", "--seed", "4",
             "--time-scale", str(SPEED), "--depth-rate", "50"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        text, _ = ident.communicate(timeout=600 / SPEED + 120)
    finally:
        for proc in (ident, sitl):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    ended = [line for line in text.splitlines() if line.startswith("manoeuvre: ")
             and " after " in line]
    assert ended, text
    assert "aborted: envelope holds clearance" in ended[-1], text  # the core ended it
    assert "min_altitude_breach" not in text, text  # stopped above it, not climbing back
    with truth.open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["altitude_m"]]
    assert rows
    lowest = min(rows, key=lambda r: float(r["altitude_m"]))
    deepest = max(float(r["depth_m"]) for r in rows)
    assert deepest > FLOOR_M - MIN_ALTITUDE_M - 0.5, "the band took it near the floor"
    assert float(lowest["altitude_m"]) >= MIN_ALTITUDE_M, (
        f"true altitude {float(lowest['altitude_m']):.3f} m at t={lowest['t_s']} s, below "
        f"safety.min_altitude_m {MIN_ALTITUDE_M} m\n{text}")


def _ready_line(proc: subprocess.Popen[str]) -> str | None:
    """The SITL's 'ready on …' line once printed (it says the port it bound)."""
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line or proc.poll() is None, "fathom sitl exited before it was ready"
    return line.strip() if "ready on" in line else None


def _loop(floor: float, z0: float) -> Loop:
    loop = Loop(with_overrides(Settings(), {"safety.min_altitude_m": MIN_ALTITUDE_M}),
                z0=z0, floor=floor)
    loop.run(0.5)
    assert loop.core.engage(loop.t) is None
    assert loop.core.set_setpoint(loop.t, Setpoint("depth", z0)) is None
    loop.run(5.0)
    return loop


def test_in_process_the_floor_guard_stops_an_open_loop_dive_and_ends_the_run() -> None:
    """The same through the core alone: the manoeuvre's PRBS (open loop, up to 90 %) dives
    toward a floor 3 m below; the governor's floor guard brakes it to a stop above min
    altitude, the run ends, and the core holds on, engaged."""
    loop = _loop(FLOOR_M, 3.0)
    plan = ExcitationPlan(duration_s=200.0, band_top_m=2.0, band_bottom_m=FLOOR_M - 0.2, seed=4)
    assert loop.core.start_manoeuvre(loop.t, plan) is None
    lowest = FLOOR_M - loop.z
    for _ in range(300):
        loop.run(0.1)
        lowest = min(lowest, FLOOR_M - loop.z)
    texts = [e.text for o in loop.outputs for e in o.events]
    assert any(t.startswith("manoeuvre aborted: envelope holds clearance") for t in texts)
    assert loop.core.engaged and not loop.core.manoeuvre_active
    assert lowest >= MIN_ALTITUDE_M, lowest
    assert not any("climbing" in t for t in texts), texts  # stopped above: no breach


def test_in_process_a_slow_hold_below_the_stop_altitude_is_left_alone() -> None:
    """An altitude target between min altitude and the guard's stop altitude (1.1 m: the stop
    is 1.25 m) is reached and held: the guard stops descents at the target there, and a
    gentle approach never needs it."""
    loop = _loop(FLOOR_M, 3.0)
    assert loop.core.set_setpoint(loop.t, Setpoint("altitude", 1.1)) is None
    loop.run(150.0)
    assert abs((FLOOR_M - loop.z) - 1.1) < 0.05, FLOOR_M - loop.z
    texts = [e.text for o in loop.outputs for e in o.events]
    assert not any("climbing" in t or "clearance" in t for t in texts), texts
