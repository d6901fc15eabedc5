"""The onboard identification manoeuvre end to end: `fathom gcs manoeuvre start` to the real
service flying the real SITL vehicle, then `fathom identify` on the recorder's tick logs.

The manoeuvre runs in the service (not streamed from shore), so a radio link that cuts out
cannot stall it; the envelope stays above it and the vehicle holds where it ended.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from runtime_harness import ROOT, truth, wait_for
from test_gcs_e2e import _close, _rig

from config.vehicle import HeaveModel

pytestmark = pytest.mark.e2e
DURATION_S = 60.0


def test_gcs_starts_the_onboard_manoeuvre_and_its_log_identifies_the_plant(
        tmp_path: Path) -> None:
    # a behaviour test, not a failsafe test: a loaded machine that starves the SITL of a
    # second must not end the run through depth_stale (tests/test_faults_e2e.py does that)
    rig = _rig(tmp_path, "safety.max_vertical_speed_mps=2.0", "safety.depth_timeout_s=3.0",
               "observer.max_coast_s=3.0")
    try:
        r = rig.gcs("manoeuvre", "start", "--duration", "30")
        assert r.returncode == 1
        assert r.stdout.strip() == ("manoeuvre prbs 30 s: TEMPORARILY_REJECTED: engage first: "
                                    "the manoeuvre flies engaged")
        r = rig.gcs("manoeuvre", "start", "--band", "5", "19.5")
        assert r.returncode == 1 and "DENIED: band bottom 19.5 m beyond max depth" in r.stdout
        wait_for(lambda: rig.gcs("engage").stdout.strip() == "engage: ACCEPTED", 60,
                 what="engage to be accepted (the service hears the autopilot and depth)")
        assert rig.gcs("depth", "4").returncode == 0
        wait_for(lambda: abs(truth(rig.tmp / "sitl-truth.csv")[-1]["depth_m"] - 4.0) < 0.2,
                 60, step=0.5, what="the vehicle to reach 4 m")
        t0 = truth(rig.tmp / "sitl-truth.csv")[-1]["t_s"]
        r = rig.gcs("manoeuvre", "start", "--duration", f"{DURATION_S:g}", "--band", "2.5",
                    "6", "--seed", "3")
        assert r.stdout.strip() == f"manoeuvre prbs {DURATION_S:g} s: ACCEPTED", r.stdout
        wait_for(lambda: f"manoeuvre complete after {DURATION_S:.0f} s" in rig.service.text(),
                 DURATION_S + 60, step=1.0, what="the manoeuvre to complete")
        rows = [row for row in truth(rig.tmp / "sitl-truth.csv") if row["t_s"] > t0 + 1.0]
        flown = [row for row in rows if row["t_s"] < t0 + DURATION_S]
        rpm = np.array([row["rpm_pct"] for row in flown])
        z = np.array([row["depth_m"] for row in flown])
        assert rpm.min() < -10.0 and rpm.max() > 10.0
        assert np.count_nonzero(np.diff(np.sign(rpm[np.abs(rpm) > 1.0]))) >= 4
        assert z.min() > 1.5 and z.max() < 7.0  # the band guard (and the envelope) held it
        # then back under the controller, holding where it ended, still engaged
        wait_for(lambda: "engaged (ACTIVE)" in rig.gcs("--backend", "pymavlink", "status",
                                                       "--listen", "1").stdout, 30)
        r = rig.gcs("manoeuvre", "stop")
        assert r.stdout.strip() == "manoeuvre stop: TEMPORARILY_REJECTED: no manoeuvre is flying"

        logs = sorted(str(p) for p in (rig.state / "recordings").glob("*.ticks.csv"))
        out = tmp_path / "fit.json"
        r = subprocess.run([sys.executable, "-m", "service", "identify", *logs, "--json",
                            str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stdout + r.stderr
        p = {k: v["value"] for k, v in json.loads(out.read_text())["parameters"].items()}
        true = HeaveModel()  # the SITL's default world: the shipped Medusa plant, a depth
        # cell with millimetres of noise, so one minute of PRBS is already a good trial
        # (measured: α +2 %, β −0.4 %, γ −0.3 %); α, the weak one, gets more room
        assert p["alpha"] == pytest.approx(true.alpha, rel=0.15), r.stdout
        assert p["beta"] == pytest.approx(true.beta, rel=0.10), r.stdout
        assert p["gamma"] == pytest.approx(true.gamma, rel=0.10), r.stdout
        assert abs(p["delta"] - true.delta) < 0.01, r.stdout
    finally:
        _close(rig)
