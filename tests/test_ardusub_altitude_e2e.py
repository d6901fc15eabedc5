"""Fathom's altitude mode on the real ArduSub (issue #16, "altitude steps"): engage on ArduSub,
hold 5 m above its sea floor, step to 4 m, disengage — judged from SIM_STATE truth (true
altitude = floor − true depth), the floor taken from what ArduSub's own rangefinder reads
(DISTANCE_SENSOR) beside the truth. Skipped with the reason without `FATHOM_ARDUSUB`.

ArduSub's SITL floor is 50 m down and its rangefinder (RNGFND1_MAX 30 m) reads nothing above
20 m depth, so the dive is ~45 m: max depth is raised with `--set`, not in the profile.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from ardusub_rig import EKF_ORIGIN_S, ArduSub, Watch, launcher, running
from conftest import wait_for
from runtime_harness import Gcs, Proc
from test_ardusub_e2e import Dive, _service_args

from protocol.mavlink.dialect import MAV_CMD_DO_CHANGE_ALTITUDE, MAV_FRAME_LOCAL_NED

pytestmark = pytest.mark.e2e
FLOOR_M = 50.0  # ../shared/ardusub/README.md; confirmed below against DISTANCE_SENSOR
MIN_ALTITUDE_M = 1.0  # the shipped safety.min_altitude_m, set explicitly to judge against
MAX_DEPTH_M = 60.0  # the floor is 50 m down: the envelope must reach past it
SOUNDED_DEPTH_M = 30.0  # 20 m above the floor: inside the rangefinder's 30 m
TERRAIN_ALT = 10  # MAV_FRAME_GLOBAL_TERRAIN_ALT: DO_CHANGE_ALTITUDE's altitude frame
DO_SET_MODE = 176
ALTITUDE_MODE = 3
HOLD_BAND_M = 0.10  # each hold within 10 cm of the commanded altitude (by the truth)
ARRIVE_S = 90.0  # wall s for the ~45 m dive on a loaded machine


class SounderWatch(Watch):
    """The rig's watch, also keeping ArduSub's rangefinder (DISTANCE_SENSOR, m)."""

    def __init__(self, ardusub: ArduSub) -> None:
        self.ranges: list[tuple[float, float]] = []  # before the reader thread starts
        super().__init__(ardusub)

    def received(self) -> Iterator[Any]:
        for m in super().received():
            if m.get_type() == "DISTANCE_SENSOR":
                with self.lock:
                    self.ranges.append((time.monotonic(), m.current_distance / 100.0))
            yield m

    def ranges_since(self, t0: float) -> list[float]:
        """Rangefinder readings (m) since monotonic t0."""
        with self.lock:
            return [r for t, r in self.ranges if t >= t0]


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[Dive, SounderWatch]]:
    launcher()  # skip, saying why, without FATHOM_ARDUSUB
    sets = [f"safety.max_depth_m={MAX_DEPTH_M}", f"safety.min_altitude_m={MIN_ALTITUDE_M}"]
    with running(tmp_path) as ardusub:
        gcs = Gcs()
        args = _service_args(ardusub, gcs, tmp_path / "state")
        service = Proc(args + [x for s in sets for x in ("--set", s)], tmp_path / "service.log")
        watch = SounderWatch(ardusub)  # SERIAL1 opens once Fathom is on SERIAL0
        try:
            yield Dive(ardusub, watch, service, gcs), watch
        finally:
            watch.close()
            service.stop()
            gcs.close()


def _fathom_altitude(d: Dive, since: float) -> bool:
    """Fathom reports an altitude (it sends FTH_H only with an altimeter fix)."""
    return any(m.name == "FTH_H" for m in d.gcs.got("NAMED_VALUE_FLOAT", since))


def _altitudes(d: Dive, floor: float, t0: float, t1: float = float("inf")) -> list[float]:
    return [floor - z for z in d.watch.depths(t0, t1)]


def _hold(d: Dive, floor: float, target: float) -> None:
    """Command an altitude; wait until the truth has stayed within the band for 3 s."""
    assert d.command(MAV_CMD_DO_CHANGE_ALTITUDE, target, TERRAIN_ALT) == 0, d.texts()[-3:]

    def settled() -> bool:
        recent = _altitudes(d, floor, time.monotonic() - 3.0)
        return len(recent) > 10 and all(abs(h - target) <= HOLD_BAND_M for h in recent)
    wait_for(settled, ARRIVE_S, f"true altitude held at {target} m "
             f"(depth {d.watch.depth()}, said {d.texts()[-3:]})")


def test_altitude_steps_over_ardusubs_floor_held_by_the_truth(
        rig: tuple[Dive, SounderWatch]) -> None:
    dive, watch = rig
    wait_for(lambda: any("depth valid: EKF origin set" in t for t in dive.texts()),
             EKF_ORIGIN_S, "ArduSub's EKF origin")
    dive.engage_armed()
    started = time.monotonic()
    # at the surface the floor is beyond the sounder (altitude mode refused: no altimeter
    # fix); dive in depth mode until Fathom has an altitude, then hand over to altitude mode
    assert dive.command(MAV_CMD_DO_CHANGE_ALTITUDE, SOUNDED_DEPTH_M, MAV_FRAME_LOCAL_NED) == 0
    wait_for(lambda: _fathom_altitude(dive, started), ARRIVE_S,
             f"Fathom's altitude (FTH_H) once the sounder reaches (depth {dive.watch.depth()})")
    assert dive.command(DO_SET_MODE, 1, ALTITUDE_MODE) == 0, dive.texts()[-3:]
    _hold(dive, FLOOR_M, 5.0)
    sounded = watch.ranges_since(time.monotonic() - 3.0)
    truth = dive.watch.depths(time.monotonic() - 3.0)
    assert sounded and truth
    floor = statistics.fmean(sounded) + statistics.fmean(truth)
    assert abs(floor - FLOOR_M) <= 0.2, (floor, sounded[-5:], truth[-5:])
    for target in (5.0, 4.0):
        if target != 5.0:
            _hold(dive, floor, target)
        t0 = time.monotonic()
        time.sleep(5.0)  # a hold to measure, not a wait for a condition
        held = _altitudes(dive, floor, t0)
        assert held and max(abs(h - target) for h in held) <= HOLD_BAND_M, (target, held)
    lowest = min(_altitudes(dive, floor, started))
    assert lowest >= MIN_ALTITUDE_M, lowest
    assert dive.command(400, 0) == 0
    wait_for(lambda: not dive.active(), 5.0, "Fathom disengaged")
    dive.assert_neutral_after(time.monotonic())
