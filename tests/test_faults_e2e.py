"""One end-to-end test per row of the fault table in docs/safety.md.

Each row is a real `fathom sitl` (with `--fault` injection, or a scripted action on the wire)
and a real `fathom run`, as processes on loopback (`tests/fault_rig.py`). The rigs run a few
at a time (module fixture, real time), each on its own timeline in SITL seconds; then each test
asserts its row on what was recorded: the reaction, the STATUSTEXT the operator saw, and that
nothing unsafe reached the thrusters (the rpm % the SITL reports acting on its thrusters).
"""

from __future__ import annotations

import pytest
from fault_rig import FAULT_AT, NEUTRAL_PCT, RUN_FOR, Rig, Row, run_all

from protocol.mavlink.dialect import (
    MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV_FRAME_LOCAL_NED,
    MAV_STATE_ACTIVE,
)

pytestmark = pytest.mark.e2e

F = FAULT_AT
ISOLATE = {"safety.depth_timeout_s": 6.0, "observer.max_coast_s": 6.0,
           "safety.autopilot_timeout_s": 6.0}  # let one fault be the first one to trip
ROWS = [
    Row("depth_stale", [f"--fault=depth-dropout@{F}+8"]),
    Row("depth_frozen", [f"--fault=depth-freeze@{F}+12"], {"safety.depth_frozen_s": 3.0},
        actions=[(F + 1.0, "target:6.5")]),
    Row("depth_nan", [f"--fault=depth-nan@{F}+8"]),
    Row("depth_out_of_range", [f"--fault=depth-spike:-80@{F}+0.6"]),
    Row("depth_spike", [f"--fault=depth-spike:50@{F}+0.4"]),
    Row("altimeter_invalid", [f"--fault=altimeter-nan@{F}+10"], depth0=15.0,
        target=(MAV_FRAME_GLOBAL_TERRAIN_ALT, 5.0)),
    Row("altimeter_lost", [f"--fault=altimeter-dropout@{F}+10"], depth0=15.0,
        target=(MAV_FRAME_GLOBAL_TERRAIN_ALT, 5.0)),
    Row("observer_divergence", [f"--fault=depth-bias:3@{F}"]),
    Row("autopilot_lost", [f"--fault=link-cut@{F}+6"], dict(ISOLATE,
                                                           **{"safety.autopilot_timeout_s": 1.5})),
    Row("autopilot_disarmed", actions=[(F, "disarm")]),
    Row("autopilot_mode", actions=[(F, "mode:2")]),
    Row("gcs_lost", service={"safety.gcs_timeout_s": 2.0, "safety.gcs_lost_action": "surface"},
        actions=[(F, "gcs_silent")]),
    Row("task_failed", rehearse=["--task-fault", str(F + 6.0)]),  # s after start
    Row("tick_overrun", service=dict(ISOLATE, **{"safety.overrun_limit": 15}),
        actions=[(F, "stall:3.0")]),
    Row("max_depth", [f"--fault=thruster-stuck:60@{F}+4"],
        {"safety.max_depth_m": 6.0, "safety.surface_margin_m": 1.0}, depth0=5.0,
        target=(MAV_FRAME_LOCAL_NED, 5.0)),
    Row("bottom_clearance", service={"safety.max_depth_m": 30.0}, depth0=16.0,
        target=(MAV_FRAME_LOCAL_NED, 16.0), actions=[(F, "target:19.5")]),
    Row("overspeed", [f"--fault=buoyancy:70@{F}+2.5"], {"safety.max_vertical_speed_mps": 0.3,
                                                         "reference.max_speed_mps": 0.2}),
]


@pytest.fixture(scope="module")
def rigs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Rig]:
    """Every row's rig run for RUN_FOR SITL seconds, a few at a time (`run_all`: each starts
    on its own predicates, so a loaded machine makes the run longer, not red)."""
    tmp = tmp_path_factory.mktemp("faults")
    all_rigs = {row.name: Rig(row, tmp) for row in ROWS}
    run_all(all_rigs, RUN_FOR)
    return all_rigs


# -- depth sensor ------------------------------------------------------------------------------

def test_depth_stale_fails_safe_and_releases(rigs: dict[str, Rig]) -> None:
    rig = rigs["depth_stale"]
    rig.fails_safe_without_a_kick("depth_stale", within=3.0)


def test_depth_frozen_while_thrust_acts_fails_safe(rigs: dict[str, Rig]) -> None:
    rig = rigs["depth_frozen"]
    rig.settled_before_fault()
    t = rig.assert_failsafe("depth_frozen", within=1.0 + 3.0 + 3.0)
    # not while it held on the identical readings (they agree with the heave model then):
    # only once the move commanded at F + 1 s should have shown in them (or depth_frozen_s)
    assert t > FAULT_AT + 1.0, f"depth_frozen at {t:.1f} s, before the move at F + 1 s"


def test_depth_nan_is_rejected_then_stale_fails_safe(rigs: dict[str, Rig]) -> None:
    rig = rigs["depth_nan"]
    rig.fails_safe_without_a_kick("depth_stale", within=3.0)


def test_depth_out_of_range_is_rejected_without_a_kick(rigs: dict[str, Rig]) -> None:
    rig = rigs["depth_out_of_range"]
    steady = rig.settled_before_fault()
    rig.assert_no_kick(FAULT_AT, RUN_FOR, steady, band=5.0)
    assert not rig.said("failsafe", after=FAULT_AT - 0.5)  # 0.6 s of garbage: ride it out
    z = [v for _, v in rig.series("SIM_Z", FAULT_AT, RUN_FOR)]
    assert max(abs(v - 4.0) for v in z) < 0.2


def test_depth_spike_is_gated_without_a_kick(rigs: dict[str, Rig]) -> None:
    rig = rigs["depth_spike"]
    steady = rig.settled_before_fault()
    rig.assert_no_kick(FAULT_AT, RUN_FOR, steady, band=5.0)
    assert not rig.said("failsafe", after=FAULT_AT - 0.5)
    with rig.lock:
        assert rig.status[-1][1] == MAV_STATE_ACTIVE  # still holding


# -- altimeter, observer -----------------------------------------------------------------------

@pytest.mark.parametrize("row", ["altimeter_invalid", "altimeter_lost"])
def test_altimeter_lost_in_altitude_mode_falls_back_to_depth_hold(rigs: dict[str, Rig],
                                                                   row: str) -> None:
    rig = rigs[row]
    rig.settled_before_fault()
    with rig.lock:
        assert [m for (t, _, m) in rig.status if FAULT_AT - 3 < t < FAULT_AT][-1] == 3
    t = rig.first_said("altimeter lost", "holding", after=FAULT_AT - 0.5)
    assert t < FAULT_AT + 6.0
    with rig.lock:
        after = [(s, m) for (tt, s, m) in rig.status if tt > t + 1.0]
    assert after and all(s == MAV_STATE_ACTIVE and m in (1, 2) for s, m in after)
    z = [v for _, v in rig.series("SIM_Z", t, RUN_FOR)]
    assert max(z) - min(z) < 0.3  # held the depth it was at
    assert not rig.said("failsafe", after=FAULT_AT - 0.5)


def test_observer_divergence_fails_safe(rigs: dict[str, Rig]) -> None:
    rig = rigs["observer_divergence"]
    rig.fails_safe_without_a_kick("observer_unhealthy", within=4.0)
    rig.first_said("observer reset", after=FAULT_AT - 0.5)


# -- autopilot ---------------------------------------------------------------------------------

def test_autopilot_heartbeat_lost_fails_safe_and_does_not_reengage(rigs: dict[str, Rig]) -> None:
    rig = rigs["autopilot_lost"]
    rig.fails_safe_without_a_kick("autopilot_lost", within=4.0)  # link back at F + 6: still off


def test_autopilot_disarmed_under_us_fails_safe(rigs: dict[str, Rig]) -> None:
    rig = rigs["autopilot_disarmed"]
    rig.fails_safe_without_a_kick("autopilot_disarmed", within=3.0, band=None)


def test_autopilot_mode_changed_under_us_fails_safe(rigs: dict[str, Rig]) -> None:
    rig = rigs["autopilot_mode"]
    rig.fails_safe_without_a_kick("autopilot_mode", within=3.0, band=None)


# -- ground station, the service itself --------------------------------------------------------

def test_gcs_lost_surfaces_as_configured(rigs: dict[str, Rig]) -> None:
    rig = rigs["gcs_lost"]
    steady = rig.settled_before_fault()
    t = rig.first_said("ground station lost", "surfacing", after=FAULT_AT)
    assert FAULT_AT + 1.5 <= t <= FAULT_AT + 5.0  # after gcs_timeout_s, not before
    rig.assert_no_kick(FAULT_AT, t, steady)
    up = [v for _, v in rig.series("SIM_U", t, RUN_FOR)]
    assert min(up) < -NEUTRAL_PCT and max(up) <= 100.0  # thrust upward, within range
    z = rig.series("SIM_Z", t, RUN_FOR)
    assert z[-1][1] < z[0][1] - 2.0  # on its way up at the reference's speed


def test_task_raising_fails_safe(rigs: dict[str, Rig]) -> None:
    rig = rigs["task_failed"]
    steady = rig.settled_before_fault()
    t = rig.first_said("task", "failed")
    assert rig.severity("task", "failed") <= 2
    rig.assert_no_kick(FAULT_AT - 3.0, t, steady)
    rig.assert_neutral(t + 1.5, RUN_FOR)


def test_tick_overrun_fails_safe(rigs: dict[str, Rig]) -> None:
    rig = rigs["tick_overrun"]
    rig.fails_safe_without_a_kick("tick_overrun", within=4.0)


# -- the envelope ------------------------------------------------------------------------------

def test_max_depth_breach_surfaces_then_neutral(rigs: dict[str, Rig]) -> None:
    rig = rigs["max_depth"]
    rig.settled_before_fault()
    t = rig.first_said("max depth", "surfacing", after=FAULT_AT)
    assert rig.severity("max depth", "surfacing") <= 2
    unstuck = FAULT_AT + 4.0 + 0.6
    climb = [v for _, v in rig.series("SIM_U", max(t, unstuck), RUN_FOR)]
    assert climb and max(climb) <= NEUTRAL_PCT  # never pushes down while surfacing
    assert min(climb) < -NEUTRAL_PCT  # it did push up
    z = rig.series("SIM_Z", unstuck, RUN_FOR)
    assert min(v for _, v in z) < 5.0  # shallower than max − margin
    rig.first_said("neutral", after=t)


def test_bottom_clearance_hold_keeps_off_the_floor(rigs: dict[str, Rig]) -> None:
    rig = rigs["bottom_clearance"]
    rig.settled_before_fault()
    rig.first_said("bottom clearance", after=FAULT_AT)
    h = [v for _, v in rig.series("SIM_H", FAULT_AT + 10.0, RUN_FOR)]
    assert h and min(h) > 1.0 and abs(h[-1] - 1.5) < 0.3  # min altitude 1 + hysteresis 0.5


def test_overspeed_brakes(rigs: dict[str, Rig]) -> None:
    rig = rigs["overspeed"]
    rig.settled_before_fault()
    t = rig.first_said("vertical speed", "braking", after=FAULT_AT)
    u = [v for _, v in rig.series("SIM_U", t, FAULT_AT + 2.5)]
    assert u and min(u) < -10.0  # pushing up against the fall
    w = [v for _, v in rig.series("SIM_W", FAULT_AT + 2.5, RUN_FOR)]
    assert w and max(abs(v) for v in w[-30:]) < 0.3  # back under the limit
