"""MAVSDK's role: a plain MAVSDK program (tests/mavsdk_gcs.py, no project code) commands
Fathom's component 191 — parameters listed, set, read back and refused, a COMMAND_LONG
acknowledged — so any MAVSDK-based ground station works with it. `fathom gcs` itself is the
project's one client (service/gcs/client.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from test_gcs_cli import vehicle  # noqa: F401  (the stand-in 191 fixture)

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.e2e


def test_a_plain_mavsdk_program_sets_parameters_and_commands_191(vehicle: int) -> None:  # noqa: F811
    r = subprocess.run([sys.executable, str(ROOT / "tests" / "mavsdk_gcs.py"),
                        f"udpout://127.0.0.1:{vehicle}"], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("params ") and int(lines[0].split()[1]) >= 30
    assert lines[1:] == ["FTH_P_KP 0.5", "FTH_MAX_DEPTH refused, still 20", "mode result 0"]
