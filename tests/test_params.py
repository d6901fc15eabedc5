"""Parameter microservice: table, list/read/set with echo, refusals, persistence."""

from __future__ import annotations

import asyncio
import errno
import math
import os
from pathlib import Path
from typing import Any

import pytest
from gcs_fakes import FakeControl, Wire

from config.load import load
from protocol.mavlink.control_port import Refusal
from protocol.mavlink.params import (
    BY_NAME,
    PARAMS,
    ParamService,
    apply_persisted,
    markdown_table,
    read_persisted,
)


def _service(tmp_path: Path) -> tuple[ParamService, FakeControl, Wire]:
    control, wire = FakeControl(), Wire()
    svc = ParamService(wire.vehicle, wire.send, control, tmp_path / "params.json")
    return svc, control, wire


def _set(wire: Wire, svc: ParamService, name: str, value: float) -> None:
    assert svc.handle(wire.to_vehicle(wire.gcs.param_set_encode(1, 191, name.encode(), value, 9)))


def test_every_name_fits_sixteen_characters_and_names_a_settings_field() -> None:
    settings = load()
    assert len({p.name for p in PARAMS}) == len(PARAMS)
    for p in PARAMS:
        assert p.name.startswith("FTH_") and len(p.name) <= 16
        node: object = settings
        for part in p.key.split("."):
            node = getattr(node, part)
    keys = {p.key for p in PARAMS}
    for ctl in ("simple", "precise", "altitude"):
        for g in ("kp", "ki", "kd", "antiwindup"):
            assert f"controllers.{ctl}.{g}" in keys
    assert "FTH_MODE" in BY_NAME and "safety.max_depth_m" in keys
    assert "| `FTH_P_KP` |" in markdown_table()


def test_list_sends_every_parameter_as_real32_with_count_and_index(tmp_path: Path) -> None:
    svc, _, wire = _service(tmp_path)
    assert svc.handle(wire.to_vehicle(wire.gcs.param_request_list_encode(1, 191)))
    values = wire.of_type("PARAM_VALUE")
    assert [v.param_id for v in values] == [p.name for p in PARAMS]
    assert {v.param_count for v in values} == {len(PARAMS)}
    assert [v.param_index for v in values] == list(range(len(PARAMS)))
    assert {v.param_type for v in values} == {9}
    kp = values[PARAMS.index(BY_NAME["FTH_P_KP"])].param_value
    assert math.isclose(kp, load().controllers.precise.kp, rel_tol=1e-6)


def test_messages_for_another_component_are_not_answered(tmp_path: Path) -> None:
    svc, _, wire = _service(tmp_path)
    assert not svc.handle(wire.to_vehicle(wire.gcs.param_request_list_encode(1, 1)))
    assert wire.sent == []


def test_read_by_name_and_by_index(tmp_path: Path) -> None:
    svc, _, wire = _service(tmp_path)
    svc.handle(wire.to_vehicle(wire.gcs.param_request_read_encode(1, 191, b"FTH_MAX_DEPTH", -1)))
    svc.handle(wire.to_vehicle(wire.gcs.param_request_read_encode(1, 191, b"", 0)))
    got = wire.of_type("PARAM_VALUE")
    assert got[0].param_id == "FTH_MAX_DEPTH" and got[0].param_value == 20.0
    assert got[1].param_id == PARAMS[0].name and got[1].param_index == 0


def test_accepted_set_applies_echoes_and_persists_across_restart(tmp_path: Path) -> None:
    svc, control, wire = _service(tmp_path)
    _set(wire, svc, "FTH_P_KP", 0.5)
    echo = wire.of_type("PARAM_VALUE")[-1]
    assert echo.param_id == "FTH_P_KP" and math.isclose(echo.param_value, 0.5)
    assert control.current.controllers.precise.kp == 0.5
    restarted, kept, notes = apply_persisted(load(), tmp_path / "params.json")
    assert restarted.controllers.precise.kp == 0.5
    assert kept == {"controllers.precise.kp": 0.5} and notes == []


def test_choice_and_integer_parameters_map_to_their_settings(tmp_path: Path) -> None:
    svc, control, wire = _service(tmp_path)
    _set(wire, svc, "FTH_MODE", 1)
    _set(wire, svc, "FTH_GCS_LOST", 2)
    _set(wire, svc, "FTH_OVERRUN", 7)
    assert control.current.controllers.default == "simple"
    assert control.modes == [1]
    assert control.current.safety.gcs_lost_action == "surface"
    assert control.current.safety.overrun_limit == 7
    _set(wire, svc, "FTH_OVERRUN", 7.5)
    assert control.current.safety.overrun_limit == 7


def test_out_of_range_set_echoes_old_value_and_says_why(tmp_path: Path) -> None:
    svc, control, wire = _service(tmp_path)
    _set(wire, svc, "FTH_MAX_DEPTH", 9000.0)
    echo = wire.of_type("PARAM_VALUE")[-1]
    assert echo.param_id == "FTH_MAX_DEPTH" and echo.param_value == 20.0
    assert control.current.safety.max_depth_m == 20.0
    assert control.texts[-1][0] == "FTH_MAX_DEPTH=9000 refused: 0.1..6000"
    assert not (tmp_path / "params.json").exists()


def test_a_refused_set_retried_is_echoed_each_time_and_said_once(tmp_path: Path) -> None:
    control, wire, now = FakeControl(), Wire(), [0.0]
    svc = ParamService(wire.vehicle, wire.send, control, tmp_path / "params.json",
                       clock=lambda: now[0])
    for _ in range(3):  # MAVProxy: three tries, 1 s apart
        _set(wire, svc, "FTH_MAX_DEPTH", 9000.0)
        now[0] += 1.0
    assert [e.param_value for e in wire.of_type("PARAM_VALUE")] == [20.0, 20.0, 20.0]
    assert [t for t, _ in control.texts] == ["FTH_MAX_DEPTH=9000 refused: 0.1..6000"]
    assert svc.refused == 3
    _set(wire, svc, "FTH_MAX_DEPTH", 8000.0)  # another value: its own reason, said
    now[0] += 5.0
    _set(wire, svc, "FTH_MAX_DEPTH", 9000.0)  # the same again, later: said again
    assert [t for t, _ in control.texts] == ["FTH_MAX_DEPTH=9000 refused: 0.1..6000",
                                             "FTH_MAX_DEPTH=8000 refused: 0.1..6000",
                                             "FTH_MAX_DEPTH=9000 refused: 0.1..6000"]


def test_nan_and_unknown_names_are_refused(tmp_path: Path) -> None:
    svc, control, wire = _service(tmp_path)
    _set(wire, svc, "FTH_P_KD", math.nan)
    assert math.isclose(wire.of_type("PARAM_VALUE")[-1].param_value,
                        control.current.controllers.precise.kd, rel_tol=1e-6)
    assert control.texts[-1][0] == "FTH_P_KD refused: not a number"
    before = len(wire.sent)
    _set(wire, svc, "FTH_NOPE", 1.0)
    assert len(wire.sent) == before  # no value to echo for a name that does not exist
    assert control.texts[-1][0] == "unknown parameter FTH_NOPE"
    assert svc.refused == 2


def test_vehicle_refusal_keeps_old_value(tmp_path: Path) -> None:
    svc, control, wire = _service(tmp_path)
    _set(wire, svc, "FTH_P_KP", 0.5)
    control.refuse_settings = Refusal("temporarily_rejected", "busy")
    _set(wire, svc, "FTH_S_KP", 10.0)
    assert math.isclose(wire.of_type("PARAM_VALUE")[-1].param_value,
                        control.current.controllers.simple.kp, rel_tol=1e-6)
    assert control.texts[-1][0] == "FTH_S_KP: busy"
    # written before the vehicle was asked, then put back: a restart does not take it
    assert read_persisted(tmp_path / "params.json")[0] == {"controllers.precise.kp": 0.5}


def test_truncated_file_falls_back_to_the_last_good_copy(tmp_path: Path) -> None:
    svc, _, wire = _service(tmp_path)
    _set(wire, svc, "FTH_P_KP", 0.5)
    _set(wire, svc, "FTH_P_KI", 0.04)
    path = tmp_path / "params.json"
    full = path.read_bytes()
    path.write_bytes(full[: len(full) // 2])  # a torn write
    values, source = read_persisted(path)
    assert values == {"controllers.precise.kp": 0.5, "controllers.precise.ki": 0.04}
    assert source.endswith(".last-good")
    settings, _, notes = apply_persisted(load(), path)
    assert settings.controllers.precise.ki == 0.04
    assert "restored" in notes[0]


def test_persisted_value_out_of_range_for_the_current_config_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    path.write_text('{"version": 1, "values": {"safety.max_depth_m": -3, '
                    '"controllers.simple.kp": 12.0, "vehicle.name": "x"}}')
    settings, kept, notes = apply_persisted(load(), path)
    assert settings.controllers.simple.kp == 12.0
    assert settings.safety.max_depth_m == 20.0
    assert kept == {"controllers.simple.kp": 12.0}
    assert len(notes) == 2


def test_the_ground_station_guide_holds_the_current_parameter_table() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "ground-station.md").read_text()
    assert markdown_table() in doc, "regenerate: python -m protocol.mavlink.params"


def test_a_failed_write_refuses_the_set_and_keeps_the_old_value(tmp_path: Path) -> None:
    """Durable before acknowledged: a set that cannot be written is not a set."""
    blocker = tmp_path / "file"
    blocker.write_text("")
    control, wire = FakeControl(), Wire()
    svc = ParamService(wire.vehicle, wire.send, control, blocker / "params.json")
    old = control.current.controllers.precise.kp
    _set(wire, svc, "FTH_P_KP", 0.5)
    echo = wire.of_type("PARAM_VALUE")[-1]
    assert echo.param_id == "FTH_P_KP" and math.isclose(echo.param_value, old, rel_tol=1e-6)
    assert control.current.controllers.precise.kp == old
    assert control.texts[-1][0].startswith("FTH_P_KP refused: not saved (")
    assert svc.refused == 1 and svc.accepted == 0 and svc.persisted == {}


def test_a_failed_write_leaves_the_file_as_it_was(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    svc, control, wire = _service(tmp_path)
    _set(wire, svc, "FTH_P_KP", 0.5)
    path = tmp_path / "params.json"
    before = path.read_bytes()

    def failing(fd: int) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(os, "fsync", failing)  # the card fails under the write
    _set(wire, svc, "FTH_P_KI", 0.04)
    monkeypatch.undo()
    assert control.current.controllers.precise.ki != 0.04
    assert control.texts[-1][0] == "FTH_P_KI refused: not saved (Input/output error)"
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.json",
                                                          "params.json.last-good"]


def _echo_sees_the_file(wire: Wire, path: Path) -> list[dict[str, object]]:
    """Wrap the vehicle's send: at each PARAM_VALUE, note what the file on disk holds."""
    seen: list[dict[str, object]] = []
    send = wire.send

    def checking(msg: Any) -> None:
        if msg.get_type() == "PARAM_VALUE":
            seen.append(read_persisted(path)[0])
        send(msg)

    wire.send = checking  # type: ignore[method-assign]
    return seen


def test_the_echo_goes_out_only_once_the_set_is_on_disk(tmp_path: Path) -> None:
    control, wire = FakeControl(), Wire()
    path = tmp_path / "params.json"
    seen = _echo_sees_the_file(wire, path)
    svc = ParamService(wire.vehicle, wire.send, control, path)
    _set(wire, svc, "FTH_P_KP", 0.5)
    assert seen == [{"controllers.precise.kp": 0.5}]


def test_in_the_event_loop_the_write_is_off_the_loop_and_still_before_the_echo(
        tmp_path: Path) -> None:
    """In the service the write runs on a worker thread; the set applies and the echo goes
    out only when it is done, and a second set waits for the first (its checks see it)."""
    control, wire = FakeControl(), Wire()
    path = tmp_path / "params.json"
    seen = _echo_sees_the_file(wire, path)
    svc = ParamService(wire.vehicle, wire.send, control, path)

    async def scenario() -> None:
        _set(wire, svc, "FTH_MAX_DEPTH", 50.0)
        _set(wire, svc, "FTH_SURF_MARGIN", 30.0)  # fits only the new max depth
        assert wire.of_type("PARAM_VALUE") == []  # nothing acknowledged before the write
        assert control.current.safety.max_depth_m == 20.0
        for _ in range(500):
            if len(wire.of_type("PARAM_VALUE")) == 2:
                break
            await asyncio.sleep(0.01)

    asyncio.run(scenario())
    echoes = [(m.param_id, m.param_value) for m in wire.of_type("PARAM_VALUE")]
    assert echoes == [("FTH_MAX_DEPTH", 50.0), ("FTH_SURF_MARGIN", 30.0)]
    assert seen == [{"safety.max_depth_m": 50.0},
                    {"safety.max_depth_m": 50.0, "safety.surface_margin_m": 30.0}]
    assert control.current.safety.surface_margin_m == 30.0


def test_a_set_fatal_with_another_parameter_is_refused_naming_both(tmp_path: Path) -> None:
    """Issue #12: FTH_SURF_MARGIN ≥ FTH_MAX_DEPTH was accepted, and after a breach the
    vehicle pushed up at the surface for ever."""
    svc, control, wire = _service(tmp_path)
    _set(wire, svc, "FTH_SURF_MARGIN", 25.0)
    echo = wire.of_type("PARAM_VALUE")[-1]
    assert (echo.param_id, echo.param_value) == ("FTH_SURF_MARGIN", 1.0)
    assert control.current.safety.surface_margin_m == 1.0
    assert control.texts[-1] == ("FTH_SURF_MARGIN=25: need <=19.5, FTH_MAX_DEPTH=20", 4)
    assert not (tmp_path / "params.json").exists()
    _set(wire, svc, "FTH_MAX_DEPTH", 50.0)
    _set(wire, svc, "FTH_SURF_MARGIN", 30.0)
    assert control.current.safety.surface_margin_m == 30.0
    _set(wire, svc, "FTH_MAX_DEPTH", 20.0)  # would now leave the margin fatal
    assert control.current.safety.max_depth_m == 50.0
    assert control.texts[-1][0] == "FTH_MAX_DEPTH=20: need >=30.5, FTH_SURF_MARGIN=30"
    restarted, _, notes = apply_persisted(load(), tmp_path / "params.json")
    assert (restarted.safety.max_depth_m, restarted.safety.surface_margin_m) == (50.0, 30.0)
    assert notes == []


def test_a_persisted_value_that_no_longer_fits_the_config_is_skipped_loudly(
        tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    path.write_text('{"version": 1, "values": {"safety.surface_margin_m": 30.0, '
                    '"controllers.simple.kp": 12.0}}')
    settings, kept, notes = apply_persisted(load(), path)  # max depth back at 20 in the file
    assert settings.safety.surface_margin_m == 1.0 and settings.controllers.simple.kp == 12.0
    assert kept == {"controllers.simple.kp": 12.0}
    assert len(notes) == 1 and "safety.surface_margin_m = 30" in notes[0]


def test_fth_mode_reads_the_mode_in_force_not_only_the_default(tmp_path: Path) -> None:
    """DO_SET_MODE (or a setpoint, or the altimeter fallback) changes the mode: FTH_MODE
    says so; the configured default stays what the operator last set."""
    svc, control, wire = _service(tmp_path)
    control.set_mode(3)  # e.g. MAV_CMD_DO_SET_MODE altitude
    svc.handle(wire.to_vehicle(wire.gcs.param_request_read_encode(1, 191, b"FTH_MODE", -1)))
    [value] = wire.of_type("PARAM_VALUE")
    assert (value.param_id, value.param_value) == ("FTH_MODE", 3.0)
    assert control.current.controllers.default == "precise"
