"""End to end: `fathom identify --manoeuvre` flies the PRBS on the `fathom sitl` vehicle over
MAVLink, records the tlog and identifies the SITL plant from it: α, β, γ within 10 %, δ within
0.01 m/s² (the issue's bar), from 5 Hz depth with 3 cm noise and the thrusters' output as the
autopilot reports it (SERVO_OUTPUT_RAW)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import stop_process

from config.load import DEFAULT_CONFIG
from config.vehicle import HeaveModel
from service.offline.toml_edit import update_file

SPEED = 10.0  # SITL seconds per wall second (the SITL keeps its own fixed-step clock)
TRIAL_S = 600.0


@pytest.mark.e2e
def test_manoeuvre_on_sitl_identifies_the_plant(tmp_path: Path) -> None:
    cfg = tmp_path / "vehicle.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text())
    # at 10× the wall jitter of a loaded CI machine is 10× longer in vehicle time
    update_file(cfg, {"safety.depth_timeout_s": 20.0, "safety.autopilot_timeout_s": 30.0})
    sitl = subprocess.Popen(
        [sys.executable, "-m", "service", "sitl", "--config", str(cfg), "--endpoint",
         "tcpin:127.0.0.1:0", "--scenario", "step-noise", "--depth", "3", "--speed",
         str(SPEED), "--seed", "5", "--failsafe-timeout", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ident = None
    try:
        assert sitl.stdout is not None
        deadline = time.monotonic() + 60
        ready = None
        while ready is None and time.monotonic() < deadline:
            line = sitl.stdout.readline()
            ready = re.search(r"ready on tcpin:127\.0\.0\.1:(\d+)", line)
            if not line:
                break
        assert sitl.poll() is None and ready is not None, "fathom sitl did not start"
        port = int(ready.group(1))  # the port the OS picked for its port 0
        log, out = tmp_path / "trial.tlog", tmp_path / "fit.json"
        ident = subprocess.Popen(
            [sys.executable, "-m", "service", "identify", str(log), "--config", str(cfg),
             "--manoeuvre", f"tcp:127.0.0.1:{port}", "--arm", "--duration", str(TRIAL_S),
             "--time-scale", str(SPEED), "--depth-rate", "50", "--thrust-source", "servo",
             "--json", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        text, _ = ident.communicate(timeout=TRIAL_S / SPEED + 120)
        assert ident.returncode == 0, text
        assert "manoeuvre: completed" in text, text
        doc = json.loads(out.read_text())
        assert doc["method"] == "output-error", text
        p = {k: v["value"] for k, v in doc["parameters"].items()}
        true = HeaveModel()  # step-noise: the shipped Medusa plant, 3 cm noise at 5 Hz
        assert p["alpha"] == pytest.approx(true.alpha, rel=0.10), text
        assert p["beta"] == pytest.approx(true.beta, rel=0.10), text
        assert p["gamma"] == pytest.approx(true.gamma, rel=0.10), text
        assert abs(p["delta"] - true.delta) < 0.01, text
        # the thrust-to-depth timing is fitted, not assumed: the SITL's is within a step
        assert abs(doc["output_error"]["timing_s"]) < 0.03, text
    finally:
        for proc in (ident, sitl):
            if proc is not None:
                stop_process(proc)
