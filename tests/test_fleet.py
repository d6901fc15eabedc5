"""The in-process fleet (service/offline/fleet.py): a chain of three real cores against their
own worlds through a lossy radio keeps its offsets with prediction, not without; and the
formation states' schedule (every period, and at once on a new plan)."""

from __future__ import annotations

from service.core.formation import Schedule
from service.offline.fleet import FleetSpec, Radio, fly
from sim.scenarios import QUICK

POINTS = QUICK[:6]  # five quick steps


def test_a_chain_keeps_its_offsets_through_a_lossy_radio_with_prediction() -> None:
    spec = FleetSpec(points=POINTS, duration_s=60.0, radio=Radio(1.0, 0.2, 0.2))
    rms, worst = fly(spec).rms_max(15.0)
    rms_np, _ = fly(FleetSpec(points=POINTS, duration_s=60.0, radio=Radio(1.0, 0.2, 0.2),
                              prediction=False)).rms_max(15.0)
    assert rms < 0.05 and worst < 0.35, (rms, worst)
    assert rms_np > 3 * rms


def test_the_followers_join_from_where_they_are_and_say_so() -> None:
    run = fly(FleetSpec(points=POINTS, duration_s=30.0))
    assert "formation: following v0" in run.events[1]
    assert "formation: following v1" in run.events[2]
    assert abs(run.errors[-1]).max() < 0.05


def test_schedule_publishes_each_period_and_at_once_on_a_new_target() -> None:
    s = Schedule(1.0)
    sent = [t / 20 for t in range(60) if s.now_due(t / 20, 2.0 if t < 30 else 3.0)]
    assert sent == [0.0, 1.0, 1.5, 1.75, 2.75]
    quiet = Schedule(1.0, on_change=False)
    sent = [t / 20 for t in range(60) if quiet.now_due(t / 20, 2.0 if t < 30 else 3.0)]
    assert sent == [0.0, 1.0, 2.0]


def test_an_altitude_formation_keeps_its_altitude_over_its_own_floor() -> None:
    # v0 in depth mode over a 12 m floor; v1 flies 1 m higher above its 15 m floor than v0
    # is above its own, v2 1 m higher again above an 18 m floor: the depth plan mirrored
    spec = FleetSpec(points=POINTS, duration_s=60.0, radio=Radio(1.0, 0.2, 0.2),
                     floors=(12.0, 15.0, 18.0))
    run = fly(spec)
    rms, worst = run.rms_max(15.0)
    assert rms < 0.05 and worst < 0.35, (rms, worst)
    assert "formation: following v0" in run.events[1]
