"""Reference-profile runner: items reached through the reference generator, held, in order."""

from __future__ import annotations

import pytest

from config.load import load
from config.types import Estimate, ReferenceState, Setpoint, TelemetryRecord
from service.core.profile import ProfileItem, ProfileRunner, RunState
from service.core.reference import ReferenceGenerator

DT = 0.1


class _Loop:
    """A vehicle that follows the reference perfectly, driven by the runner's setpoints."""

    def __init__(self, lag: float = 0.0) -> None:
        self.ref = ReferenceGenerator(load().reference)
        self.target = 0.0
        self.z = 0.0
        self.lag = lag  # the estimate trails the reference by this much (m)
        self.t = 0.0
        self.setpoints: list[Setpoint] = []

    def record(self) -> TelemetryRecord:
        est = Estimate(z=self.z, w=self.ref.r_dot, delta=0.0, z_std=0.01, healthy=True)
        ref = ReferenceState("depth", self.target, self.ref.r, self.ref.r_dot, self.ref.r_ddot)
        return TelemetryRecord(self.t, 2, True, self.z, None, est, ref, 0.0, 0.0, 0)

    def run(self, runner: ProfileRunner, seconds: float) -> None:
        for _ in range(int(seconds / DT)):
            sp = runner.step(self.t, self.record())
            if sp is not None:
                self.setpoints.append(sp)
                self.target = sp.value
            self.ref.step(DT, self.target)
            self.z = self.ref.r - self.lag
            self.t += DT


def test_items_are_reached_within_the_speed_limit_and_held_in_order() -> None:
    runner = ProfileRunner(tolerance_m=0.1)
    runner.load([("depth", 2.0, 3.0), ("depth", 1.0, 2.0), ProfileItem("depth", 3.0, 0.0)])
    assert runner.start() is None
    loop = _Loop()
    speeds: list[float] = []
    reached_at: dict[int, float] = {}
    while runner.state is RunState.RUNNING and loop.t < 120:
        loop.run(runner, DT)
        speeds.append(abs(loop.ref.r_dot))
        for i in runner.progress().reached:
            reached_at.setdefault(i, loop.t)
    assert runner.state is RunState.DONE
    assert [s.value for s in loop.setpoints] == [2.0, 1.0, 3.0]
    assert runner.progress().reached == (0, 1, 2)
    assert max(speeds) <= load().reference.max_speed_mps + 1e-9
    # 2 m at ≤ 0.4 m/s takes ≥ 5 s before the 3 s hold starts
    assert reached_at[0] >= 8.0
    assert reached_at[1] - reached_at[0] >= 2.0 + 2.5


def test_an_item_is_not_reached_while_the_estimate_is_outside_the_tolerance() -> None:
    runner = ProfileRunner(tolerance_m=0.1)
    runner.load([("depth", 1.0, 0.5)])
    runner.start()
    loop = _Loop(lag=0.3)
    loop.run(runner, 40.0)
    assert runner.state is RunState.RUNNING and runner.progress().reached == ()
    loop.lag = 0.05
    loop.run(runner, 2.0)
    assert runner.state is RunState.DONE


def test_pause_holds_the_reference_and_resume_keeps_served_hold_time() -> None:
    runner = ProfileRunner()
    runner.load([("depth", 4.0, 0.0), ("depth", 4.0, 10.0), ("depth", 5.0, 0.0)])
    runner.start()
    loop = _Loop()
    loop.run(runner, 4.0)  # on the way down to 4 m
    assert runner.pause() is None
    loop.run(runner, 0.2)
    held = loop.setpoints[-1]
    assert 0.0 < held.value < 4.0 and runner.state is RunState.PAUSED
    loop.run(runner, 30.0)
    assert loop.target == held.value and runner.progress().reached == ()
    assert runner.resume() is None
    loop.run(runner, 20.0)  # reach 4 m, hold the second item 6 of its 10 s
    assert runner.progress().reached == (0,)
    served = runner.progress().holding_s
    assert served > 0.0
    runner.pause()
    loop.run(runner, 50.0)
    assert runner.progress().holding_s == pytest.approx(served, abs=DT)
    runner.resume()
    loop.run(runner, 10.0 - served + 8.0)
    assert runner.state is RunState.DONE


def test_a_pause_at_the_surface_holds_depth_0_not_a_hair_above_it() -> None:
    # paused right after MISSION_START at the surface: the reference starts from an estimate
    # a few mm above 0, and holding that was refused ('depth -0.00 m outside [0, 20] m')
    runner = ProfileRunner()
    runner.load([("depth", 2.0, 0.0)])
    runner.start()
    est = Estimate(z=-0.004, w=0.0, delta=0.0, z_std=0.01, healthy=True)
    record = TelemetryRecord(0.0, 2, True, -0.004, None, est,
                             ReferenceState("depth", 2.0, -0.004, 0.0, 0.0), 0.0, 0.0, 0)
    runner.step(0.0, record)
    runner.pause()
    assert runner.step(0.1, record) == Setpoint("depth", 0.0)


def test_start_pause_resume_and_set_current_refuse_what_makes_no_sense() -> None:
    runner = ProfileRunner()
    assert runner.start() == "no profile loaded"
    runner.load([("altitude", 3.0, 1.0), ("depth", 2.0, 1.0)])
    assert runner.state is RunState.READY
    assert runner.pause() is not None and runner.resume() is not None
    assert runner.start(5) is not None
    assert runner.set_current(1) is None
    assert runner.set_current(2) is not None
    assert runner.start(1) is None
    assert runner.step(0.0, None) == Setpoint("depth", 2.0)
    with pytest.raises(ValueError):
        runner.load([("sideways", 1.0, 1.0)])
    with pytest.raises(ValueError):
        runner.load([("depth", 1.0, -1.0)])


def test_set_current_jumps_to_an_item_and_restarts_a_finished_run() -> None:
    runner = ProfileRunner()
    runner.load([("depth", 1.0, 0.0), ("depth", 2.0, 0.0)])
    runner.start()
    loop = _Loop()
    loop.run(runner, 30.0)
    assert runner.state is RunState.DONE
    assert runner.set_current(0) is None and runner.state is RunState.RUNNING
    loop.run(runner, 0.1)
    assert loop.setpoints[-1] == Setpoint("depth", 1.0)


def test_a_target_set_by_someone_else_pauses_the_profile_and_says_why() -> None:
    runner = ProfileRunner()
    runner.load([("depth", 2.0, 5.0), ("depth", 1.0, 0.0)])
    runner.start()
    loop = _Loop()
    loop.run(runner, 3.0)
    loop.target = 3.3  # an operator's depth command (or a refused / clamped setpoint)
    loop.run(runner, 0.2)
    assert runner.state is RunState.RUNNING
    loop.run(runner, 0.2)
    progress = runner.progress()
    assert progress.state is RunState.PAUSED
    assert progress.note == "target changed"
    assert runner.resume() is None and runner.progress().note == ""
    loop.run(runner, 0.1)
    assert loop.target == 2.0
