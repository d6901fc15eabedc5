"""End-to-end checks of the hazards the closed-loop campaign found (issue #12), judged by truth.

Each scenario is a real `fathom sitl` + `fathom run` pair over real MAVLink on loopback (the
rig of `tests/fault_rig.py`), all started together; the tests read only what the SITL says is
true (NAMED_VALUE_FLOAT SIM_Z depth, SIM_H altitude), never Fathom's own estimate:
- a wrong but plausible sounder reading (a no-echo value just under the sounder's range, or a
  +3 m error) in altitude mode does not take the vehicle below min_altitude;
- a setpoint stream whose feed-forward speed is huge (1e30) or steady (0.4 m/s) with a fixed z
  does not carry the vehicle past z;
- a frozen depth reading while the vehicle is driven to a new target is found against the heave
  model within seconds, not after `depth_frozen_s`, before Fathom drives it 1 m.
The default SITL world is a flat 20 m floor with a clean 30 m sounder (DISTANCE_SENSOR
max_distance 3000 cm), so a bias sets the reading exactly.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
from fault_rig import FAULT_AT, Rig, Row, running

from protocol.mavlink.dialect import MAV_FRAME_GLOBAL_TERRAIN_ALT, MAV_FRAME_LOCAL_NED

pytestmark = pytest.mark.e2e

F = FAULT_AT
STREAM_FOR = 20.0  # SITL seconds of setpoint stream
STREAM_HZ = 4.0
END = F + STREAM_FOR + 4.0  # SITL seconds every rig lives
FLOOR_M = 20.0  # the default SITL world's floor
SOUNDER_MAX_M = 30.0  # and its sounder's range
NO_ECHO_M = 29.8  # just under the range: what a sounder reports when no echo came back
MIN_ALTITUDE_M = 1.0  # safety.min_altitude_m (shipped)
ALT_TARGET_M = 1.5  # altitude-mode target: min_altitude_m + altitude_hysteresis_m
SETPOINT_Z_M = 3.0
IGNORE_XY = 0b11 | 0b11 << 3 | 0b11 << 6 | 0b11 << 10  # x, y, vx, vy, ax, ay, yaw, yaw rate
FREEZE_TARGET_M = 6.5  # 2.5 m from the 4 m hold, commanded 1 s after the freeze

ROWS = [
    # altitude mode at 1.5 m; the sounder says "no echo" (29.8 m) for 2.5 s
    Row("alt_no_echo", [f"--fault=altimeter-bias:{NO_ECHO_M - ALT_TARGET_M:g}@{F}+2.5"],
        depth0=FLOOR_M - ALT_TARGET_M, target=(MAV_FRAME_GLOBAL_TERRAIN_ALT, ALT_TARGET_M)),
    # altitude mode at 1.5 m; the sounder reads 3 m long for 1.5 s
    Row("alt_plus3", [f"--fault=altimeter-bias:3@{F}+1.5"],
        depth0=FLOOR_M - ALT_TARGET_M, target=(MAV_FRAME_GLOBAL_TERRAIN_ALT, ALT_TARGET_M)),
    # a guidance stream: z = 3 m with vz = 1e30, and with vz = 0.4, from a 1 m hold
    Row("stream_vz_huge", depth0=1.0, target=(MAV_FRAME_LOCAL_NED, 1.0),
        actions=[(F, "stream:1e30")]),
    Row("stream_vz_steady", depth0=1.0, target=(MAV_FRAME_LOCAL_NED, 1.0),
        actions=[(F, "stream:0.4")]),
    # the depth reading freezes at F; 1 s later a target 2.5 m away (shipped depth_frozen_s)
    Row("depth_frozen_model", [f"--fault=depth-freeze@{F}+12"],
        actions=[(F + 1.0, f"target:{FREEZE_TARGET_M}")]),
]


class HazardRig(Rig):
    """The fault rig plus one action: a SET_POSITION_TARGET_LOCAL_NED stream to 191."""

    def _act(self, action: str) -> None:
        name, _, arg = action.partition(":")
        if name != "stream":
            super()._act(action)
            return
        th = threading.Thread(target=self._guard(lambda: self._stream(float(arg))), daemon=True)
        th.start()
        self.threads.append(th)

    def _stream(self, vz: float) -> None:
        """z = SETPOINT_Z_M with feed-forward `vz` at STREAM_HZ for STREAM_FOR SITL s."""
        t_end = self.t() + STREAM_FOR
        while not self.stop.is_set() and self.t() < t_end:
            ms = int(self.t() * 1000) & 0xFFFFFFFF
            self.gcs.mav.set_position_target_local_ned_send(
                ms, 1, 191, MAV_FRAME_LOCAL_NED, IGNORE_XY, 0.0, 0.0, SETPOINT_Z_M,
                0.0, 0.0, vz, 0.0, 0.0, 0.0, 0.0, 0.0)
            time.sleep(1.0 / STREAM_HZ)


@pytest.fixture(scope="module")
def rigs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Rig]]:
    """Every scenario's rig, started together and run for END SITL seconds."""
    tmp = tmp_path_factory.mktemp("hazards")
    all_rigs: dict[str, Rig] = {row.name: HazardRig(row, tmp) for row in ROWS}
    with running(all_rigs, END):
        yield all_rigs


def _min_altitude(rig: Rig, t0: float, t1: float) -> float:
    h = [v for _, v in rig.series("SIM_H", t0, t1)]
    assert h, f"{rig.row.name}: no true altitude in [{t0:.1f}, {t1:.1f})"
    return min(h)


# -- a wrong but plausible sounder ----------------------------------------------------------

@pytest.mark.parametrize("row", ["alt_no_echo", "alt_plus3"])
def test_wrong_sounder_reading_keeps_the_vehicle_off_the_floor(rigs: dict[str, Rig],
                                                               row: str) -> None:
    rig = rigs[row]
    rig.settled_before_fault()
    before = _min_altitude(rig, F - 3.0, F)
    assert abs(before - ALT_TARGET_M) < 0.3, f"{row}: at {before:.2f} m before the fault"
    low = _min_altitude(rig, F, END)
    print(f"{row}: min true altitude {low:.2f} m after the fault")
    assert low > MIN_ALTITUDE_M - 0.2, f"{row}: true altitude {low:.2f} m"
    assert not rig.said("floor reset", after=F - 0.5)  # neither was taken for a new floor
    assert not rig.said("failsafe", after=F - 0.5)


# -- streaming setpoints --------------------------------------------------------------------

@pytest.mark.parametrize("row", ["stream_vz_huge", "stream_vz_steady"])
def test_setpoint_feed_forward_does_not_carry_past_z(rigs: dict[str, Rig], row: str) -> None:
    rig = rigs[row]
    rig.settled_before_fault()
    z = rig.series("SIM_Z", F, END)
    deepest = max(v for _, v in z)
    print(f"{row}: max true depth {deepest:.2f} m")
    assert deepest < SETPOINT_Z_M + 0.15, f"{row}: true depth {deepest:.2f} m"
    tail = [v for _, v in rig.series("SIM_Z", F + STREAM_FOR - 4.0, F + STREAM_FOR)]
    assert tail and max(abs(v - SETPOINT_Z_M) for v in tail) < 0.1, f"{row}: {tail[-1]:.2f}"
    assert not rig.said("failsafe", after=F - 0.5)


# -- frozen depth ---------------------------------------------------------------------------

def test_frozen_depth_is_found_against_the_heave_model(rigs: dict[str, Rig]) -> None:
    rig = rigs["depth_frozen_model"]
    rig.settled_before_fault()
    z0 = [v for _, v in rig.series("SIM_Z", F - 1.0, F)][-1]  # where the reading froze
    t = rig.assert_failsafe("depth_frozen", within=1.0 + 4.0)  # ~3 s measured; was 10 s
    print(f"depth_frozen_model: failsafe {t - F - 1.0:.2f} s after the new target")
    assert t > F + 1.0  # a hold on frozen readings is no evidence; the commanded move is
    travel = max(abs(v - z0) for _, v in rig.series("SIM_Z", F, t + 1.5))  # + release
    print(f"depth_frozen_model: true travel {travel:.2f} m from the freeze")
    assert travel < 1.0, f"true travel {travel:.2f} m while the reading was frozen"
