"""Mission-protocol server: uploads (incl. failed ones), download, clear, current, commands."""

from __future__ import annotations

import errno
import json
from pathlib import Path
from typing import Any

import pytest
from gcs_fakes import FakeControl, Wire

from config.load import with_overrides
from config.types import Severity
from protocol.mavlink import dialect, params
from protocol.mavlink import mission as m
from protocol.mavlink.mission import MissionServer
from protocol.mavlink.params import Persister
from service.core.profile import ProfileRunner, RunState


def _server() -> tuple[MissionServer, ProfileRunner, FakeControl, Wire]:
    control, wire, runner = FakeControl(), Wire(), ProfileRunner()
    return MissionServer(wire.vehicle, wire.send, control, runner), runner, control, wire


def _item(wire: Wire, seq: int, z: float, hold: float = 1.0,
          frame: int = dialect.MAV_FRAME_LOCAL_NED, command: int = dialect.MAV_CMD_NAV_LOITER_TIME,
          comp: int = 191) -> Any:
    return wire.to_vehicle(wire.gcs.mission_item_int_encode(
        1, comp, seq, frame, command, 0, 1, hold, 0, 0, 0, 0, 0, z, 0))


def _home(wire: Wire) -> Any:
    return wire.to_vehicle(wire.gcs.mission_item_int_encode(
        1, 191, 0, dialect.MAV_FRAME_GLOBAL, dialect.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
        387000000, -91000000, 0.0, 0))


def _upload(srv: MissionServer, wire: Wire, items: list[Any], now: float = 0.0) -> None:
    srv.handle(wire.to_vehicle(wire.gcs.mission_count_encode(1, 191, len(items), 0)), now)
    for it in items:
        assert wire.sent[-1].get_type() == "MISSION_REQUEST_INT"
        assert wire.sent[-1].seq == it.seq
        srv.handle(it, now)


def test_upload_with_home_item_loads_the_profile_in_each_items_frame() -> None:
    srv, runner, control, wire = _server()
    _upload(srv, wire, [
        _home(wire),
        _item(wire, 1, 2.0, 3.0),
        _item(wire, 2, -4.0, 1.0, dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
              dialect.MAV_CMD_NAV_WAYPOINT),
        _item(wire, 3, 5.0, 0.5, dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT),
    ])
    ack = wire.sent[-1]
    assert ack.get_type() == "MISSION_ACK" and ack.type == dialect.MAV_MISSION_ACCEPTED
    assert ack.target_system == 255 and ack.target_component == 190
    assert [(i.frame, i.value, i.hold_s) for i in runner.items] == [
        ("depth", 2.0, 3.0), ("depth", 4.0, 1.0), ("altitude", 5.0, 0.5)]
    assert srv.offset == 1
    assert control.texts[-1][0] == "profile of 3 items loaded (home at seq 0 ignored)"


def test_download_returns_what_was_uploaded() -> None:
    srv, _, _, wire = _server()
    _upload(srv, wire, [_home(wire), _item(wire, 1, 2.0, 3.0)])
    srv.handle(wire.to_vehicle(wire.gcs.mission_request_list_encode(1, 191, 0)), 1.0)
    assert wire.sent[-1].get_type() == "MISSION_COUNT" and wire.sent[-1].count == 2
    srv.handle(wire.to_vehicle(wire.gcs.mission_request_int_encode(1, 191, 0, 0)), 1.0)
    home = wire.sent[-1]
    assert home.frame == dialect.MAV_FRAME_GLOBAL and home.x == 387000000
    srv.handle(wire.to_vehicle(wire.gcs.mission_request_int_encode(1, 191, 1, 0)), 1.0)
    item = wire.sent[-1]
    assert (item.seq, item.frame, item.z, item.param1) == (1, dialect.MAV_FRAME_LOCAL_NED, 2.0, 3.0)
    srv.handle(wire.to_vehicle(wire.gcs.mission_request_encode(1, 191, 1, 0)), 1.0)
    assert wire.sent[-1].get_type() == "MISSION_ITEM" and wire.sent[-1].z == 2.0


def test_uploads_to_another_component_are_ignored() -> None:
    srv, runner, _, wire = _server()
    count = wire.to_vehicle(wire.gcs.mission_count_encode(1, 1, 2, 0))
    assert not srv.handle(count, 0.0)
    assert not srv.handle(_item(wire, 0, 2.0, comp=1), 0.0)
    assert wire.sent == [] and runner.state is RunState.EMPTY


def _loaded() -> tuple[MissionServer, ProfileRunner, FakeControl, Wire]:
    srv, runner, control, wire = _server()
    _upload(srv, wire, [_home(wire), _item(wire, 1, 2.0), _item(wire, 2, 3.0)])
    return srv, runner, control, wire


def test_a_bad_item_fails_the_upload_and_keeps_the_previous_profile() -> None:
    srv, runner, control, wire = _loaded()
    before = runner.items
    _upload(srv, wire, [_home(wire), _item(wire, 1, 1.0), _item(wire, 2, 500.0)])
    ack = wire.sent[-1]
    assert ack.get_type() == "MISSION_ACK" and ack.type == dialect.MAV_MISSION_INVALID_PARAM7
    assert runner.items == before and len(srv.items) == 3
    assert control.texts[-1][0] == "upload refused: item 2: depth 500.00 m outside [0, 20] m"
    for bad, result in ((_item(wire, 0, 1.0, command=22), dialect.MAV_MISSION_UNSUPPORTED),
                        (_item(wire, 0, 1.0, frame=8), dialect.MAV_MISSION_UNSUPPORTED_FRAME),
                        (_item(wire, 0, 1.0, hold=-2.0), dialect.MAV_MISSION_INVALID_PARAM1),
                        (_item(wire, 0, 0.5, frame=dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT),
                         dialect.MAV_MISSION_INVALID_PARAM7)):
        _upload(srv, wire, [bad])
        assert wire.sent[-1].type == result
        assert runner.items == before
    assert srv.failed_uploads == 5


def test_a_wrong_sequence_number_fails_the_upload_and_keeps_the_previous_profile() -> None:
    srv, runner, _, wire = _loaded()
    before = runner.items
    srv.handle(wire.to_vehicle(wire.gcs.mission_count_encode(1, 191, 3, 0)), 0.0)
    srv.handle(_home(wire), 0.0)
    srv.handle(_item(wire, 2, 1.0), 0.0)
    assert wire.sent[-1].get_type() == "MISSION_ACK"
    assert wire.sent[-1].type == dialect.MAV_MISSION_INVALID_SEQUENCE
    assert runner.items == before and srv.upload is None


def test_a_duplicate_item_is_asked_for_again_not_failed() -> None:
    srv, runner, _, wire = _server()
    srv.handle(wire.to_vehicle(wire.gcs.mission_count_encode(1, 191, 2, 0)), 0.0)
    srv.handle(_item(wire, 0, 1.0), 0.0)
    srv.handle(_item(wire, 0, 1.0), 0.0)
    assert wire.sent[-1].get_type() == "MISSION_REQUEST_INT" and wire.sent[-1].seq == 1
    srv.handle(_item(wire, 1, 2.0), 0.0)
    assert wire.sent[-1].type == dialect.MAV_MISSION_ACCEPTED and len(runner.items) == 2


def test_a_silent_gcs_is_asked_again_then_the_upload_times_out_keeping_the_profile() -> None:
    srv, runner, control, wire = _loaded()
    before = runner.items
    wire.sent.clear()
    srv.handle(wire.to_vehicle(wire.gcs.mission_count_encode(1, 191, 3, 0)), 10.0)
    srv.handle(_home(wire), 10.0)
    t = 10.0
    while srv.upload is not None and t < 30.0:
        t += 0.1
        srv.poll(t)
    requests = [x for x in wire.of_type("MISSION_REQUEST_INT") if x.seq == 1]
    assert len(requests) == m.ITEM_RETRIES
    assert wire.of_type("MISSION_ACK")[-1].type == dialect.MAV_MISSION_OPERATION_CANCELLED
    assert runner.items == before
    assert any("timed out" in text for text, _ in control.texts)


def test_a_retried_request_completes_the_upload() -> None:
    srv, runner, _, wire = _server()
    srv.handle(wire.to_vehicle(wire.gcs.mission_count_encode(1, 191, 1, 0)), 0.0)
    srv.poll(m.ITEM_TIMEOUT_S + 0.01)  # the first request was lost: asked again
    assert len(wire.of_type("MISSION_REQUEST_INT")) == 2
    srv.handle(_item(wire, 0, 1.0), 2.0)
    assert wire.of_type("MISSION_ACK")[-1].type == dialect.MAV_MISSION_ACCEPTED
    assert len(runner.items) == 1


def test_other_mission_types_are_refused() -> None:
    srv, _, _, wire = _server()
    srv.handle(wire.to_vehicle(wire.gcs.mission_count_encode(1, 191, 2, 1)), 0.0)
    ack = wire.sent[-1]
    assert ack.type == dialect.MAV_MISSION_UNSUPPORTED and ack.mission_type == 1
    assert srv.upload is None


def test_clear_empties_the_profile() -> None:
    srv, runner, _, wire = _loaded()
    srv.handle(wire.to_vehicle(wire.gcs.mission_clear_all_encode(1, 191, 0)), 0.0)
    assert wire.sent[-1].type == dialect.MAV_MISSION_ACCEPTED
    assert runner.state is RunState.EMPTY and srv.items == []


def test_start_pause_continue_through_commands_and_progress_messages() -> None:
    srv, runner, _, wire = _loaded()
    refusal = srv.command(dialect.MAV_CMD_DO_PAUSE_CONTINUE, (0.0,), 0.0)
    assert refusal is not None and refusal.kind == "temporarily_rejected"
    assert srv.command(dialect.MAV_CMD_MISSION_START, (0.0, 0.0), 0.0) is None
    assert runner.state is RunState.RUNNING
    assert wire.sent[-1].get_type() == "MISSION_CURRENT" and wire.sent[-1].seq == 1
    assert srv.command(dialect.MAV_CMD_DO_PAUSE_CONTINUE, (0.0,), 0.0) is None
    assert runner.state is RunState.PAUSED and wire.sent[-1].mission_state == 4
    assert srv.command(dialect.MAV_CMD_DO_PAUSE_CONTINUE, (1.0,), 0.0) is None
    bad = srv.command(dialect.MAV_CMD_DO_PAUSE_CONTINUE, (7.0,), 0.0)
    assert bad is not None and bad.kind == "denied"
    runner.reached.append(0)
    runner.current = 1
    srv.poll(1.0)
    reached = wire.of_type("MISSION_ITEM_REACHED")
    assert [r.seq for r in reached] == [1]
    assert wire.sent[-1].get_type() == "MISSION_CURRENT" and wire.sent[-1].seq == 2
    srv.poll(1.1)
    assert len(wire.of_type("MISSION_ITEM_REACHED")) == 1


def test_set_current_selects_an_item_by_mission_seq() -> None:
    srv, runner, _, wire = _loaded()
    srv.handle(wire.to_vehicle(wire.gcs.mission_set_current_encode(1, 191, 2)), 0.0)
    assert runner.current == 1
    assert wire.sent[-1].get_type() == "MISSION_CURRENT" and wire.sent[-1].seq == 2


def test_set_current_by_command_and_bad_sequence_numbers() -> None:
    srv, runner, _, wire = _loaded()
    assert srv.command(dialect.MAV_CMD_DO_SET_MISSION_CURRENT, (2.0,), 0.0) is None
    assert runner.current == 1 and wire.sent[-1].seq == 2
    refusal = srv.command(dialect.MAV_CMD_DO_SET_MISSION_CURRENT, (9.0,), 0.0)
    assert refusal is not None and refusal.kind == "denied"
    assert refusal.text == "set current: item 8 not in 0..1"
    refusal = srv.command(dialect.MAV_CMD_DO_SET_MISSION_CURRENT, (1.5,), 0.0)
    assert refusal is not None and refusal.kind == "denied"


def test_a_profile_that_paused_itself_is_reported_once() -> None:
    srv, runner, control, _ = _loaded()
    srv.command(dialect.MAV_CMD_MISSION_START, (0.0,), 0.0)
    runner.pause()
    runner.note = "target changed"
    srv.poll(0.1)
    srv.poll(0.2)
    said = [t for t, _ in control.texts if "target changed" in t]
    assert said == ["profile paused at item 1: target changed"]


def test_a_second_ground_station_cannot_interleave_an_upload() -> None:
    srv, runner, _, wire = _server()
    other = Wire()
    other.gcs.srcSystem, other.gcs.srcComponent = 254, 1
    srv.handle(wire.to_vehicle(wire.gcs.mission_count_encode(1, 191, 2, 0)), 0.0)
    srv.handle(other.to_vehicle(other.gcs.mission_count_encode(1, 191, 1, 0)), 0.1)
    denied = wire.sent[-1]
    assert denied.get_type() == "MISSION_ACK" and denied.type == dialect.MAV_MISSION_DENIED
    assert (denied.target_system, denied.target_component) == (254, 1)
    srv.handle(other.to_vehicle(other.gcs.mission_item_int_encode(
        1, 191, 0, 1, 19, 0, 1, 1.0, 0, 0, 0, 0, 0, 5.0, 0)), 0.2)  # not its upload
    srv.handle(_item(wire, 0, 1.0), 0.3)
    srv.handle(_item(wire, 1, 2.0), 0.4)
    assert wire.sent[-1].type == dialect.MAV_MISSION_ACCEPTED
    assert [i.value for i in runner.items] == [1.0, 2.0]


def test_an_item_gets_the_bounds_the_same_target_commanded_gets() -> None:
    """Issue #12: an altitude of 3.4e38 m uploaded (the command refuses it) and the run then
    paused with "target changed". One set of bounds: `service.core.governor.target_allowed`."""
    from config.types import MAX_ALTITUDE_M
    from service.core.governor import target_allowed

    srv, runner, control, wire = _loaded()
    before = runner.items
    _upload(srv, wire, [_home(wire), _item(wire, 1, 2.0),
                        _item(wire, 2, 3.4e38, frame=dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)])
    ack = wire.sent[-1]
    assert ack.get_type() == "MISSION_ACK" and ack.type == dialect.MAV_MISSION_INVALID_PARAM7
    assert runner.items == before
    text, severity = control.texts[-1]
    assert severity == Severity.WARNING
    assert text.startswith("upload refused: item 2: altitude 3.4e+38 m")
    assert f"{MAX_ALTITUDE_M:g} m" in text
    safety = control.current.safety
    for frame, z, value in ((dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT, 1000.5, 1000.5),
                            (dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT, 0.5, 0.5),
                            (dialect.MAV_FRAME_LOCAL_NED, -0.5, -0.5),
                            (dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT, -25.0, 25.0),
                            (dialect.MAV_FRAME_LOCAL_NED, float("inf"), float("inf"))):
        _upload(srv, wire, [_item(wire, 0, z, frame=frame)])
        kind = "altitude" if frame == dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT else "depth"
        assert wire.sent[-1].type == dialect.MAV_MISSION_INVALID_PARAM7, (frame, z)
        assert control.texts[-1][0] == f"upload refused: item 0: " \
            f"{target_allowed(safety, kind, value)}"  # type: ignore[arg-type]
    assert runner.items == before


def _stored(path: Path) -> tuple[MissionServer, ProfileRunner, FakeControl, Wire]:
    control, wire, runner = FakeControl(), Wire(), ProfileRunner()
    srv = MissionServer(wire.vehicle, wire.send, control, runner, store=Persister(path))
    srv.restore()
    return srv, runner, control, wire


def test_an_upload_without_home_says_so_plainly() -> None:
    srv, _, control, wire = _server()
    _upload(srv, wire, [_item(wire, 0, 2.0), _item(wire, 1, 3.0)])
    assert control.texts[-1][0] == "profile of 2 items loaded"


def test_an_upload_is_on_disk_before_its_ack_and_comes_back_after_a_restart(
        tmp_path: Path) -> None:
    path = tmp_path / "profile.json"
    srv, _, _, wire = _stored(path)
    on_disk_at_ack: list[bool] = []
    send = wire.send

    def watching(msg: Any) -> None:
        if msg.get_type() == "MISSION_ACK":
            on_disk_at_ack.append(path.exists() and "items" in path.read_text())
        send(msg)

    srv.send = watching
    _upload(srv, wire, [_home(wire), _item(wire, 1, 2.0, 3.0), _item(wire, 2, 4.0)])
    assert wire.sent[-1].type == dialect.MAV_MISSION_ACCEPTED and on_disk_at_ack == [True]
    again, runner, _, wire2 = _stored(path)  # the service restarted
    assert [(i.frame, i.value, i.hold_s) for i in runner.items] == [
        ("depth", 2.0, 3.0), ("depth", 4.0, 1.0)]
    assert runner.state is RunState.READY and again.offset == 1
    again.handle(wire2.to_vehicle(wire2.gcs.mission_request_list_encode(1, 191, 0)), 0.0)
    assert wire2.sent[-1].count == 3  # the home item is kept for download too


def test_a_failed_write_is_an_error_ack_and_leaves_the_old_profile_in_force_and_on_disk(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "profile.json"
    srv, runner, control, wire = _stored(path)
    _upload(srv, wire, [_item(wire, 0, 2.0)])
    before = path.read_text()

    def broken(p: Any, data: str) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(params, "atomic_write", broken)
    _upload(srv, wire, [_item(wire, 0, 5.0), _item(wire, 1, 6.0)])
    ack = wire.sent[-1]
    assert ack.get_type() == "MISSION_ACK" and ack.type == dialect.MAV_MISSION_ERROR
    assert control.texts[-1][0] == "upload refused: not saved (Input/output error)"
    assert [i.value for i in runner.items] == [2.0] and srv.failed_uploads == 1
    assert path.read_text() == before
    srv.handle(wire.to_vehicle(wire.gcs.mission_clear_all_encode(1, 191, 0)), 0.0)
    assert wire.sent[-1].type == dialect.MAV_MISSION_ERROR and runner.items  # not cleared
    monkeypatch.undo()
    srv.handle(wire.to_vehicle(wire.gcs.mission_clear_all_encode(1, 191, 0)), 0.0)
    assert wire.sent[-1].type == dialect.MAV_MISSION_ACCEPTED
    assert json.loads(path.read_text())["values"] == {"items": []}
    _, cleared, _, _ = _stored(path)
    assert cleared.state is RunState.EMPTY  # a clear survives the restart too


def test_a_stored_profile_outside_the_limits_now_in_force_is_not_loaded(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "profile.json"
    srv, _, _, wire = _stored(path)
    _upload(srv, wire, [_item(wire, 0, 2.0), _item(wire, 1, 15.0)])
    control, wire2, runner = FakeControl(), Wire(), ProfileRunner()
    control.current = with_overrides(control.current, {"safety.max_depth_m": 10.0,
                                                       "safety.surface_margin_m": 2.0})
    restarted = MissionServer(wire2.vehicle, wire2.send, control, runner,
                              store=Persister(path))
    restarted.restore()
    assert runner.state is RunState.EMPTY and restarted.items == []
    assert "stored profile not loaded: item 1: depth 15" in caplog.text
