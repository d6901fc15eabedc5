"""`fathom demo --fleet 2` end to end: a router, two SITLs and two services behind their radios,
the follower's formation in the console view, the true offset errors and the plot."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.e2e
def test_demo_fleet_flies_a_formation_and_reports_its_offset_error(tmp_path: Path) -> None:
    out = tmp_path / "fleet"
    proc = subprocess.run([sys.executable, "-m", "service", "demo", "--fleet", "2",
                           "--duration", "40", "--out", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr
    text = proc.stdout
    assert "auv2: engaged (formation: 1 m below auv1)" in text
    assert "formation: leader auv1" in text  # the console's formation line
    [row] = [line for line in text.splitlines() if line.startswith("| auv2 | auv1 |")]
    assert "never" not in row, row
    rms = float(re.findall(r"([0-9.]+) cm", row)[0])
    assert rms < 20.0, row  # judged on the SITLs' truth, through the emulated radios
    assert (out / "fleet.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "formation: following auv1" in (out / "auv2" / "service.log").read_text()


def test_a_fleet_of_one_is_refused_in_one_line(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "service", "demo", "--fleet", "1",
                           "--out", str(tmp_path / "x")], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "fathom demo: --fleet 1: expected 2..8 vehicles"
