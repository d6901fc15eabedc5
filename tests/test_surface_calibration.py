"""Surface calibration bounds (issue #12 item 9): the same plausible range when a surface
pressure is set — by command or by the autopilot's automatic calibration — and when a stored
one is loaded; a stored value outside it is reported, not dropped without a word."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from config.settings import MavlinkSettings
from protocol.mavlink.frames import new_mavlink
from protocol.mavlink.surface import (
    AUTO_SURFACE_HOLD_S,
    SURFACE_FILE,
    SURFACE_HPA_RANGE,
    SurfaceCalibration,
)
from service.runtime.inputs import Inputs

AP = new_mavlink(1, 1)
LO, HI = SURFACE_HPA_RANGE


def _inputs(tmp: Path) -> tuple[Inputs, SurfaceCalibration, list[tuple[str, int]]]:
    cal = SurfaceCalibration.load(tmp / SURFACE_FILE)
    notices: list[tuple[str, int]] = []
    inputs = Inputs(MavlinkSettings(), cal, lambda text, sev: notices.append((text, sev)),
                    lambda: None)
    return inputs, cal, notices


def _pressure(inputs: Inputs, t: float, hpa: float) -> None:
    msg: Any = AP.scaled_pressure2_encode(int(t * 1000), hpa, 0, 1500)
    msg.pack(AP)
    inputs.handle(msg, t)


@pytest.mark.parametrize("hpa", [300.0, 1500.0, math.nan, math.inf, 0.0])
def test_an_implausible_surface_is_refused_when_set_and_nothing_is_written(
        tmp_path: Path, hpa: float) -> None:
    cal = SurfaceCalibration.load(tmp_path / SURFACE_FILE)
    why = cal.set(hpa, "test")
    assert why is not None and f"{LO:g}..{HI:g}" in why and len(why) <= 50
    assert not cal.calibrated and cal.hpa == 1013.25
    assert not (tmp_path / SURFACE_FILE).exists()
    assert cal.set(1009.0, "test") is None and cal.calibrated


def test_the_calibrate_command_refuses_an_implausible_pressure_naming_it(tmp_path: Path) -> None:
    inputs, cal, _ = _inputs(tmp_path)
    for i in range(5):
        _pressure(inputs, 1.0 + i * 0.1, 300.0)  # a failing pressure sensor
    why = inputs.calibrate(1.5)
    assert why == "surface 300.0 hPa implausible: not in 500..1200"
    assert not cal.calibrated and not (tmp_path / SURFACE_FILE).exists()
    assert inputs.stats.calibrations == 0


def test_the_automatic_calibration_refuses_an_implausible_pressure(tmp_path: Path) -> None:
    inputs, cal, notices = _inputs(tmp_path)
    t = 100.0
    while t < 100.0 + AUTO_SURFACE_HOLD_S + 1.0:  # the autopilot says "surface", steadily
        _pressure(inputs, t, 1300.0)
        vfr: Any = AP.vfr_hud_encode(0, 0, 0, 0, 0.0, 0)
        vfr.pack(AP)
        inputs.handle(vfr, t)
        t += 0.1
    assert not cal.calibrated and not (tmp_path / SURFACE_FILE).exists()
    assert ("autopilot says surface: surface 1300.0 hPa implausible: not in 500..1200", 4) \
        in notices


@pytest.mark.parametrize("stored", ['{"surface_hpa": 300.0, "source": "command"}',
                                    '{"surface_hpa": 1e9}', '{"surface_hpa": "x"}', "{trunc"])
def test_a_stored_value_that_is_not_used_is_said(tmp_path: Path, stored: str) -> None:
    path = tmp_path / SURFACE_FILE
    path.write_text(stored)
    cal = SurfaceCalibration.load(path)
    assert not cal.calibrated and cal.hpa == 1013.25
    assert str(path) in cal.problem and "standard atmosphere" in cal.problem


def test_a_plausible_stored_value_loads_without_a_problem(tmp_path: Path) -> None:
    path = tmp_path / SURFACE_FILE
    path.write_text(json.dumps({"surface_hpa": 1009.5, "source": "command"}))
    cal = SurfaceCalibration.load(path)
    assert cal.calibrated and cal.hpa == 1009.5 and cal.problem == ""
    assert SurfaceCalibration.load(tmp_path / "missing.json").problem == ""
