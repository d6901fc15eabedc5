"""The formation item and command (issue #17): MAV_CMD_USER_2 in a profile (param1 hold s,
param2 the leader's position in the fleet, z the offset) and as a command (param1 leader,
param2 offset), through the mission server, the profile runner and the command service."""

from __future__ import annotations

import math
from typing import Any

from gcs_fakes import FakeControl, Wire
from test_commands import Control, _long, _serve
from test_mission import _home, _item, _upload

from config.types import Mode, Reason, Setpoint, TelemetryRecord
from protocol.mavlink import dialect
from protocol.mavlink.commands import CommandService
from protocol.mavlink.control_port import Refusal
from protocol.mavlink.mission import MissionServer
from service.core.profile import FormationJoin, ProfileRunner, RunState


def _formation_item(wire: Wire, seq: int, offset: float, leader: float, hold: float) -> Any:
    return wire.to_vehicle(wire.gcs.mission_item_int_encode(
        1, 191, seq, dialect.MAV_FRAME_LOCAL_NED, dialect.MAV_CMD_USER_2, 0, 1, hold, leader,
        0, 0, 0, 0, offset, 0))


def test_a_profile_holds_a_depth_then_joins_a_formation() -> None:
    control, wire, runner = FakeControl(), Wire(), ProfileRunner()
    srv = MissionServer(wire.vehicle, wire.send, control, runner)
    _upload(srv, wire, [_home(wire), _item(wire, 1, 2.0, 0.0),
                        _formation_item(wire, 2, 1.5, 2, 10.0)])
    assert wire.sent[-1].type == dialect.MAV_MISSION_ACCEPTED
    join = runner.items[1].join
    assert join == FormationJoin(2, 1.5) and runner.items[1].hold_s == 10.0
    srv.handle(wire.to_vehicle(wire.gcs.mission_request_int_encode(1, 191, 2, 0)), 0.0)
    down = wire.sent[-1]
    assert (down.command, down.param1, down.param2, down.z) == (dialect.MAV_CMD_USER_2, 10.0,
                                                                2.0, 1.5)


def test_a_bad_formation_item_is_refused_with_its_parameter() -> None:
    control, wire, runner = FakeControl(), Wire(), ProfileRunner()
    srv = MissionServer(wire.vehicle, wire.send, control, runner)
    _upload(srv, wire, [_formation_item(wire, 0, 1.0, 1.5, 0.0)])
    assert wire.sent[-1].type == dialect.MAV_MISSION_INVALID_PARAM2
    _upload(srv, wire, [_formation_item(wire, 0, 5000.0, 1, 0.0)])
    assert wire.sent[-1].type == dialect.MAV_MISSION_INVALID_PARAM7
    assert runner.state is RunState.EMPTY


def record(mode: Mode, reasons: int = 0, engaged: bool = True) -> TelemetryRecord:
    from config.types import ReferenceState
    return TelemetryRecord(0.0, int(mode), engaged, 2.0, None, None,
                           ReferenceState("depth", 2.0, 2.0, 0.0, 0.0), 0.0, 0.0, reasons)


def test_the_runner_joins_waits_for_the_leader_holds_then_goes_on() -> None:
    runner = ProfileRunner()
    runner.load([("formation", 1.0, 5.0, 0), ("depth", 3.0, 0.0)])
    runner.start()
    assert runner.step(0.0, None) == FormationJoin(None, 1.0)
    assert runner.step(1.0, record(Mode.FORMATION, Reason.LEADER_LOST)) is None  # not yet
    assert runner.progress().holding_s == 0.0
    assert runner.step(2.0, record(Mode.FORMATION)) is None  # following: the hold starts
    assert runner.step(7.5, record(Mode.FORMATION)) == Setpoint("depth", 3.0)
    assert runner.progress().reached == (0,)


def test_a_mode_change_pauses_a_formation_item() -> None:
    runner = ProfileRunner()
    runner.load([("formation", 1.0, 5.0, 2)])
    runner.start()
    runner.step(0.0, None)
    for k in range(3):
        runner.step(0.1 * (k + 1), record(Mode.DEPTH_PRECISE))
    assert runner.state is RunState.PAUSED and runner.note == "target changed"


class FormationControl(Control):
    def join_formation(self, leader: int | None, offset_m: float | None) -> Refusal | None:
        self.calls.append(("formation", leader, offset_m))
        return self.refuse


def test_the_formation_command_keeps_what_it_is_not_given() -> None:
    c = FormationControl()
    svc = CommandService(c)
    assert _serve(svc, _long(dialect.MAV_CMD_USER_2, 2, 1.5)) == dialect.MAV_RESULT_ACCEPTED
    assert _serve(svc, _long(dialect.MAV_CMD_USER_2, 0, math.nan)) == \
        dialect.MAV_RESULT_ACCEPTED
    assert _serve(svc, _long(dialect.MAV_CMD_USER_2, 1.5, 1.0)) == dialect.MAV_RESULT_DENIED
    assert _serve(svc, _long(dialect.MAV_CMD_USER_2, 1, 2000.0)) == dialect.MAV_RESULT_DENIED
    assert c.calls == [("formation", 2, 1.5), ("formation", None, None)]
