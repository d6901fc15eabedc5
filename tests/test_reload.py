"""Reload planning: safe changes apply, link/identity/physics changes are refused with reasons."""

from __future__ import annotations

from pathlib import Path

import pytest

from config.load import DEFAULT_CONFIG, dumps, load, with_overrides
from config.schema import ConfigError, iter_fields, to_table
from config.settings import Settings
from protocol.mavlink import params
from service.runtime.reload import SAFE, diff, plan_reload, refusal, reload_file


def test_gains_limits_timeouts_rates_and_log_level_apply_in_flight() -> None:
    old = load()
    new = with_overrides(old, {
        "controllers.precise.kp": 0.5,
        "reference.max_speed_mps": 0.2,
        "safety.max_depth_m": 12.0,
        "safety.depth_timeout_s": 2.0,
        "observer.gate_sigma": 6.0,
        "mavlink.telemetry_hz": 4.0,
        "mavlink.setpoint_timeout_s": 2.5,
        "service.log_level": "debug",
    })
    planned, refused = plan_reload(old, new)
    assert refused == []
    assert planned == new


def test_links_identity_sink_and_physics_are_refused_and_keep_running_values() -> None:
    old = load()
    new = with_overrides(old, {
        "mavlink.autopilot_url": "udpin:0.0.0.0:14551",
        "mavlink.system_id": 7,
        "mavlink.sink": "manual_control",
        "mavlink.tick_hz": 20.0,
        "vehicle.model.alpha": old.vehicle.model.alpha * 1.1,
        "vehicle.name": "other",
        "telemetry.connect": ["tcp/10.0.0.1:7447"],
        "telemetry.rate_hz": 1.0,
        "recorder.enabled": False,
        "observer.fusion": not old.observer.fusion,
    })
    planned, refused = plan_reload(old, new)
    assert planned == old
    keys = sorted(line.split(":", 1)[0] for line in refused)
    assert keys == sorted(["mavlink.autopilot_url", "mavlink.system_id", "mavlink.sink",
                           "mavlink.tick_hz", "vehicle.model.alpha", "vehicle.name",
                           "telemetry.connect", "telemetry.rate_hz", "recorder.enabled",
                           "observer.fusion"])
    assert all("refused: " in line and "restart" in line for line in refused)
    assert any(line.startswith("mavlink.autopilot_url: 'tcp:") and "udpin:0.0.0.0:14551" in line
               for line in refused)


def test_a_mixed_file_applies_the_safe_part_only() -> None:
    old = load()
    new = with_overrides(old, {"controllers.simple.kd": 40.0, "mavlink.gcs_url": "udpin:x:1"})
    planned, refused = plan_reload(old, new)
    assert planned.controllers.simple.kd == 40.0
    assert planned.mavlink.gcs_url == old.mavlink.gcs_url
    assert [c.key for c in diff(old, planned)] == ["controllers.simple.kd"]
    assert len(refused) == 1 and refused[0].startswith("mavlink.gcs_url:")


def test_every_declared_key_is_classified_and_unknown_keys_are_refused() -> None:
    for key, _field, _hint in iter_fields(Settings):
        why = refusal(key)
        assert why is None or "restart" in why, key
    assert refusal("mavlink.some_future_field") == \
        "not known to be safe in flight; restart to apply"
    assert all(refusal(k) is None for k in SAFE)


def test_reload_file_reports_applied_and_refused(tmp_path: Path) -> None:
    running = load()
    text = DEFAULT_CONFIG.read_text(encoding="utf-8")
    path = tmp_path / "fathom.toml"
    path.write_text(text + "\n", encoding="utf-8")
    planned, applied, refused = reload_file(path, running)
    assert planned == running and applied == [] and refused == []
    changed = with_overrides(running, {"safety.max_depth_m": 9.0, "mavlink.system_id": 3})
    path.write_text(dumps(to_table(changed)) + "\n", encoding="utf-8")
    planned, applied, refused = reload_file(path, running)
    assert planned.safety.max_depth_m == 9.0
    assert planned.mavlink.system_id == running.mavlink.system_id
    assert applied == [f"safety.max_depth_m: {running.safety.max_depth_m!r} -> 9.0"]
    assert [r.split(":", 1)[0] for r in refused] == ["mavlink.system_id"]


@pytest.mark.parametrize("body", ["[safety\nmax_depth_m = 3", "[safety]\nmax_depth_m = -1",
                                  "[safety]\nno_such_key = 1"])
def test_a_bad_file_raises_config_error_so_the_running_config_stays(tmp_path: Path,
                                                                    body: str) -> None:
    path = tmp_path / "fathom.toml"
    path.write_text(body, encoding="utf-8")
    with pytest.raises(ConfigError):
        reload_file(path, load())


def test_every_ground_station_parameter_is_also_reload_safe() -> None:
    """PARAM_SET already changes these in flight; a reload must not be stricter or looser."""
    for p in params.PARAMS:
        assert refusal(p.key) is None, p.key


def test_a_file_whose_fields_are_fatal_together_is_refused(tmp_path: Path) -> None:
    """FTH_SURF_MARGIN ≥ FTH_MAX_DEPTH: each in range, together a climb that never ends."""
    path = tmp_path / "fathom.toml"
    path.write_text("[safety]\nsurface_margin_m = 25.0\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"safety\.surface_margin_m = 25 and "
                                          r"safety\.max_depth_m = 20"):
        reload_file(path, load())


def test_a_safe_change_that_only_fits_a_refused_one_refuses_the_reload() -> None:
    """The file is consistent (20 Hz sensors, a 0.1 s depth timeout), but the sensor rate
    needs a restart: applying the timeout alone would make every sample gap stale."""
    running = load()
    new = with_overrides(running, {"mavlink.sensor_rate_hz": 20.0,
                                   "safety.depth_timeout_s": 0.1})
    with pytest.raises(ConfigError, match=r"safety\.depth_timeout_s = 0\.1 and "
                                          r"mavlink\.sensor_rate_hz = 10"):
        plan_reload(running, new)
