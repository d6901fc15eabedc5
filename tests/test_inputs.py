"""Autopilot messages → measurements: pressure depth with a persisted surface calibration that
a restart never re-zeroes, altitude validity and tilt, heartbeat view, reboot detection."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from config.settings import MavlinkSettings
from protocol.mavlink.frames import new_mavlink
from protocol.mavlink.messages import depth_to_pressure
from protocol.mavlink.surface import AUTO_SURFACE_HOLD_S, SURFACE_FILE, SurfaceCalibration
from service.runtime.inputs import Inputs

AP = new_mavlink(1, 1)
OTHER = new_mavlink(1, 42)
S = MavlinkSettings()


def _m(msg: Any, mav: Any = AP) -> Any:
    msg.pack(mav)
    return msg


class Rig:
    """Inputs with recorded notices and reboot callbacks."""

    def __init__(self, tmp: Path, settings: MavlinkSettings = S) -> None:
        self.cal = SurfaceCalibration.load(tmp / SURFACE_FILE)
        self.notices: list[str] = []
        self.reboots = 0
        self.inputs = Inputs(settings, self.cal, lambda text, sev: self.notices.append(text),
                             self._reboot)

    def _reboot(self) -> None:
        self.reboots += 1

    def pressure(self, t: float, depth: float, surface: float = 1013.25,
                 boot_ms: int | None = None) -> None:
        p = depth_to_pressure(depth, surface, S.water_density, S.gravity)
        self.inputs.handle(_m(AP.scaled_pressure2_encode(
            int(t * 1000) if boot_ms is None else boot_ms, p, 0, 1500)), t)

    def vfr(self, t: float, depth: float) -> None:
        self.inputs.handle(_m(AP.vfr_hud_encode(0, 0, 0, 0, -depth, 0)), t)


def test_pressure_depth_and_calibration_survive_a_restart(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    assert not rig.cal.calibrated
    rig.pressure(1.0, 0.0, surface=1009.0)  # at the surface on a low-pressure day
    assert rig.inputs.calibrate(1.2) is None
    assert abs(rig.cal.hpa - 1009.0) < 1e-6
    rig.pressure(2.0, 3.0, surface=1009.0)
    [_, m] = rig.inputs.buffer.take()
    assert m.kind == "depth" and abs(m.value - 3.0) < 1e-3
    # a restart mid-dive: the new process loads the calibration, depth is still 3 m
    again = Rig(tmp_path)
    assert again.cal.calibrated and abs(again.cal.hpa - 1009.0) < 1e-6
    again.pressure(10.0, 3.0, surface=1009.0)
    assert abs(again.inputs.buffer.take()[0].value - 3.0) < 1e-3


def test_autopilot_surface_claim_at_depth_does_not_rezero(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    rig.cal.set(1013.25, "test")
    t = 100.0
    while t < 100.0 + AUTO_SURFACE_HOLD_S + 2.0:  # rebooted ArduSub: "0 m" at 8 m
        rig.pressure(t, 8.0)
        rig.vfr(t, 0.0)
        t += 0.1
    assert rig.cal.hpa == 1013.25
    assert any("kept" in n for n in rig.notices)


def test_autopilot_surface_calibrates_first_time_and_small_drift(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    t = 100.0
    while t < 100.0 + AUTO_SURFACE_HOLD_S + 1.0:
        rig.pressure(t, 0.0, surface=1020.0)
        rig.vfr(t, 0.02)
        t += 0.1
    assert rig.cal.calibrated and abs(rig.cal.hpa - 1020.0) < 1e-3
    assert rig.cal.source == "autopilot at surface"
    rig.inputs.engaged = lambda: True  # never while engaged
    assert rig.inputs.calibrate(t) is not None


def test_calibration_refused_without_pressure(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    assert rig.inputs.calibrate(5.0) == "no fresh pressure sample to zero depth"
    assert not (tmp_path / SURFACE_FILE).exists()


def test_nan_pressure_is_an_invalid_measurement(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    rig.inputs.handle(_m(AP.scaled_pressure2_encode(1, math.nan, 0, 0)), 1.0)
    [m] = rig.inputs.buffer.take()
    assert not m.valid and m.kind == "depth"


def test_rangefinder_validity_and_tilt(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    rig.inputs.handle(_m(AP.attitude_encode(0, math.radians(20), 0.0, 0, 0, 0, 0)), 1.0)
    rig.inputs.handle(_m(AP.distance_sensor_encode(0, 20, 5000, 400, 0, 1, 25, 0)), 1.05)
    rig.inputs.handle(_m(AP.distance_sensor_encode(0, 20, 5000, 9000, 0, 1, 25, 0)), 1.1)
    rig.inputs.handle(_m(AP.distance_sensor_encode(0, 20, 5000, 400, 0, 1, 0, 0)), 1.1)
    a, bad = rig.inputs.buffer.take()  # the forward-looking one (orientation 0) is not ours
    assert abs(a.value - 4.0 * math.cos(math.radians(20))) < 1e-6
    assert not bad.valid


def test_heartbeat_view_and_reboot_detection(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    hb = AP.heartbeat_encode(12, 3, 81 | 128, 19, 4)
    rig.inputs.handle(_m(hb), 10.0)
    assert rig.reboots == 1  # first sight of the autopilot: ask for rates
    view = rig.inputs.autopilot()
    assert view.armed and view.last_heartbeat_t == 10.0 and view.mode == 19
    rig.inputs.handle(_m(AP.heartbeat_encode(12, 3, 81, 19, 4)), 11.0)
    assert not rig.inputs.autopilot().armed and rig.reboots == 1
    rig.inputs.handle(_m(AP.heartbeat_encode(12, 3, 81, 19, 4)), 16.0)  # 5 s gap
    assert rig.reboots == 2
    rig.pressure(20.0, 1.0, boot_ms=600_000)
    rig.pressure(20.1, 1.0, boot_ms=2_000)  # boot time went back: restarted
    assert rig.reboots == 3
    # other components' sensors and heartbeats are not the autopilot's
    rig.inputs.handle(_m(OTHER.heartbeat_encode(12, 3, 81 | 128, 19, 4), OTHER), 30.0)
    assert rig.inputs.autopilot().last_heartbeat_t == 16.0
