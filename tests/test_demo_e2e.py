"""`fathom demo` (the README's main job) end to end: both processes, engage, profile, plot."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from config.load import DEFAULT_CONFIG
from service.offline.toml_edit import update_file

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.e2e
def test_demo_flies_the_profile_and_writes_summary_and_plot(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    cfg = tmp_path / "vehicle.toml"  # a short GCS timeout: the demo must keep its heartbeat
    cfg.write_text(DEFAULT_CONFIG.read_text())
    update_file(cfg, {"safety.gcs_timeout_s": 3.0})
    proc = subprocess.run([sys.executable, "-m", "service", "demo", "--duration", "20",
                           "--config", str(cfg), "--out", str(out), "--quiet"], cwd=ROOT,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    text = proc.stdout
    assert "engage: accepted" in text
    _told_in_order(text.splitlines())
    for step in ("depth 2 m → accepted", "depth 4 m → accepted", "altitude 3 m → accepted"):
        assert step in text
    table = [line for line in text.splitlines() if line.startswith("| depth")
             or line.startswith("| altitude")]
    assert len(table) == 4 and "no data" not in text
    png = out / "demo.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert list((out / "recordings").glob("*.tlog"))
    log = (out / "service.log").read_text()
    assert "thrusters released" in log
    assert "ground station lost" not in log  # the demo's ground station keeps its heartbeat


def _told_in_order(lines: list[str]) -> None:
    """What the vehicle said comes as lines of its own before the step it explains: no
    refusal after the engage it preceded, no engage on a disarmed autopilot without the
    re-arm told in between (issue #15)."""
    engage = lines.index("  engage: accepted")
    zero = next(i for i, line in enumerate(lines) if "zero depth at the surface" in line)
    assert zero < engage
    assert any(line.startswith("  service: ") for line in lines[:engage])  # e.g. "ready"
    assert not any("cannot engage" in line for line in lines[engage:])
    disarmed = [i for i, line in enumerate(lines[:engage]) if line.startswith(
        "  autopilot: disarmed")]
    if disarmed:
        assert any(line.startswith("  arm the autopilot") for line in
                   lines[disarmed[-1]:engage]), lines[:engage + 1]
    assert not any("| " in line for line in lines if line.startswith("t "))  # no stale text


def test_demo_rejects_a_bad_duration() -> None:
    proc = subprocess.run([sys.executable, "-m", "service", "demo", "--duration", "5"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--duration" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
