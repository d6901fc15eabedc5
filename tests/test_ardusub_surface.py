"""A command surface calibration is never overwritten by the automatic one (issue #16, item 4):
against ArduSub the operator's `surface 1028.4 hPa (command…)` was replaced 0.19 s later by
`surface 1029.7 hPa (autopilot…)`, because the autopilot said "at the surface" meanwhile."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from config.settings import MavlinkSettings
from protocol.mavlink.frames import new_mavlink
from protocol.mavlink.surface import AUTO_SURFACE_HOLD_S, SURFACE_FILE, SurfaceCalibration
from service.runtime.inputs import Inputs

AP = new_mavlink(1, 1)


def _inputs(tmp: Path) -> tuple[Inputs, SurfaceCalibration, list[str]]:
    cal = SurfaceCalibration.load(tmp / SURFACE_FILE)
    notices: list[str] = []
    return Inputs(MavlinkSettings(), cal, lambda text, sev: notices.append(text),
                  lambda: None), cal, notices


def _send(inputs: Inputs, msg: Any, t: float) -> None:
    msg.pack(AP)
    inputs.handle(msg, t)


def _autopilot_says_surface(inputs: Inputs, t0: float, hpa: float) -> float:
    """Steady pressure `hpa` and VFR_HUD 0 m for longer than the automatic hold; the end."""
    t = t0
    while t < t0 + AUTO_SURFACE_HOLD_S + 1.0:
        _send(inputs, AP.scaled_pressure2_encode(int(t * 1000), hpa, 0, 1500), t)
        _send(inputs, AP.vfr_hud_encode(0, 0, 0, 0, 0.0, 0), t)
        t += 0.1
    return t


def test_the_automatic_calibration_never_overwrites_a_command_one(tmp_path: Path) -> None:
    inputs, cal, notices = _inputs(tmp_path)
    for k in range(10):
        _send(inputs, AP.scaled_pressure2_encode(100 + k, 1028.4, 0, 1500), 100.0 + 0.1 * k)
    assert inputs.calibrate(101.0) is None
    assert cal.source == "command" and cal.hpa == pytest.approx(1028.4)
    _autopilot_says_surface(inputs, 101.19, 1029.7)
    assert cal.source == "command" and cal.hpa == pytest.approx(1028.4), notices
    assert SurfaceCalibration.load(tmp_path / SURFACE_FILE).hpa == pytest.approx(1028.4)
    assert not any("autopilot, was" in n for n in notices)


def test_a_stored_command_calibration_stands_after_a_restart(tmp_path: Path) -> None:
    first, cal, _ = _inputs(tmp_path)
    for k in range(10):
        _send(first, AP.scaled_pressure2_encode(100 + k, 1010.0, 0, 1500), 100.0 + 0.1 * k)
    assert first.calibrate(101.0) is None
    restarted, cal, _ = _inputs(tmp_path)
    _autopilot_says_surface(restarted, 200.0, 1011.0)
    assert cal.source == "command" and cal.hpa == pytest.approx(1010.0)


def test_without_a_command_calibration_the_automatic_one_still_sets_the_surface(
        tmp_path: Path) -> None:
    inputs, cal, notices = _inputs(tmp_path)
    end = _autopilot_says_surface(inputs, 100.0, 1029.7)
    assert cal.calibrated and cal.hpa == pytest.approx(1029.7)
    assert cal.source == "autopilot at surface"
    assert "surface 1029.7 hPa (autopilot, was 1013.2)" in notices
    assert inputs.calibrate(end) is None  # and a command afterwards replaces it
    assert cal.source == "command"
