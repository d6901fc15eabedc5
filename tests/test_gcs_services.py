"""The bundle the runtime plugs in: routing, counters, signing key handling, telemetry."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest
from gcs_fakes import FakeControl, Wire

from config.load import load, with_overrides
from config.settings import Settings
from config.types import Estimate, ReferenceState, TelemetryRecord
from protocol.mavlink.gcs_services import GcsServices, load_parameters, signing_guard
from service.core.profile import ProfileRunner


def _settings(tmp_path: Path, key: str = "") -> Settings:
    return with_overrides(load(), {"service.state_dir": str(tmp_path),
                                   "mavlink.signing_key_file": key})


def test_signing_is_off_without_a_key_file_and_a_readable_key_is_warned_about(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    assert signing_guard(_settings(tmp_path)) is None
    key = tmp_path / "k"
    key.write_text(os.urandom(32).hex())
    key.chmod(0o644)
    with caplog.at_level(logging.WARNING, logger="fathom.gcs"):
        guard = signing_guard(_settings(tmp_path, str(key)))
    assert guard is not None and "chmod 600" in caplog.text
    key.chmod(0o600)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="fathom.gcs"):
        signing_guard(_settings(tmp_path, str(key)))
    assert caplog.text == ""


def test_messages_are_routed_to_their_service_and_counted(tmp_path: Path) -> None:
    key = tmp_path / "k"
    key.write_bytes(os.urandom(32))
    settings = _settings(tmp_path, str(key))
    settings, persisted, notes = load_parameters(settings)
    assert persisted == {} and notes == []
    control, wire = FakeControl(current=settings), Wire()
    guard = signing_guard(settings)
    svc = GcsServices(wire.vehicle, wire.send, control, ProfileRunner(), persisted, guard)
    assert svc.handle(wire.to_vehicle(wire.gcs.param_request_list_encode(1, 191)), 0.0)
    assert svc.handle(wire.to_vehicle(wire.gcs.mission_count_encode(1, 191, 2, 0)), 0.0)
    assert svc.handle(wire.to_vehicle(wire.gcs.set_position_target_local_ned_encode(
        0, 1, 191, 1, 0b110111111011, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0, 0)), 0.0)
    assert not svc.handle(wire.to_vehicle(wire.gcs.heartbeat_encode(6, 8, 0, 0, 4)), 0.0)
    assert control.targets == [("depth", 2.0, None)]
    assert guard is not None
    guard.allow_unsigned(76)
    est = Estimate(z=2.0, w=0.0, delta=0.0, z_std=0.01, healthy=True)
    record = TelemetryRecord(0.0, 2, True, 2.0, None, est,
                             ReferenceState("depth", 2.0, 2.0, 0.0, 0.0), 0.0, 0.0, 0)
    svc.poll(0.0, record)
    names = {m.name: m.value for m in wire.of_type("NAMED_VALUE_FLOAT")}
    assert names["FTH_SIGDRP"] == 1.0 and names["FTH_Z"] == 2.0
    counters = svc.counters()
    assert counters["signing_unsigned"] == 1 and counters["param_refused"] == 0
    assert svc.COMMANDS == (300, 193, 224)
