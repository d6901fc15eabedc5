"""Settings loading: defaults, one-line errors naming key, value and what is allowed."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from config import docs
from config.load import (
    DEFAULT_CONFIG,
    atomic_write,
    digest,
    dumps,
    load,
    parse,
    with_overrides,
)
from config.schema import ConfigError, to_table
from config.settings import Settings
from service.offline.toml_edit import update_file

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_profile_is_the_thesis_vehicle() -> None:
    s = load()
    assert s == load(DEFAULT_CONFIG)
    assert s.vehicle.model.delta == -0.0222
    assert (s.controllers.simple.kp, s.controllers.simple.ki, s.controllers.simple.kd) == (
        17.1174, 3.3645, 48.2326)
    assert (s.controllers.precise.kp, s.controllers.precise.ki, s.controllers.precise.kd) == (
        0.3015, 0.0327, 1.2387)


def test_unknown_key_names_its_path() -> None:
    with pytest.raises(ConfigError) as err:
        parse("[vehicle.model]\nalpah = -0.1\n")
    msg = str(err.value)
    assert msg.startswith("vehicle.model.alpah: unknown key") and "alpha" in msg
    assert "\n" not in msg


def test_wrong_type_names_key_value_and_allowed() -> None:
    with pytest.raises(ConfigError) as err:
        parse('[vehicle.model]\nalpha = "x"\n')
    assert str(err.value) == ("vehicle.model.alpha: got 'x' (str); expected a number in "
                              "[-10.0, 0.0]")


@pytest.mark.parametrize(("text", "key"), [
    ("[reference]\nmax_speed_mps = 0.0\n", "reference.max_speed_mps"),
    ("[controllers]\ndefault = \"pid\"\n", "controllers.default"),
    ("[observer]\nmax_rejects = 2.5\n", "observer.max_rejects"),
    ("[observer]\nfusion = 1\n", "observer.fusion"),
    ("[safety]\nmax_depth_m = nan\n", "safety.max_depth_m"),
    ("vehicle = 3\n", "vehicle"),
])
def test_bad_values_are_refused(text: str, key: str) -> None:
    with pytest.raises(ConfigError, match=f"^{key}: got"):
        parse(text)


def test_invalid_toml_is_one_line() -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse("[vehicle\n")


def test_partial_file_takes_defaults() -> None:
    s = parse("[safety]\nmax_depth_m = 5.0\n")
    assert s.safety.max_depth_m == 5.0 and s.vehicle == Settings().vehicle


def test_round_trip_through_toml() -> None:
    s = with_overrides(Settings(), {"controllers.precise.kp": 0.5, "telemetry.listen":
                                    ["tcp/127.0.0.1:7447"]})
    assert parse(dumps(to_table(s))) == s
    assert digest(s) != digest(Settings())


def test_overrides_are_validated() -> None:
    with pytest.raises(ConfigError, match=r"reference\.max_speed_mps"):
        with_overrides(Settings(), {"reference.max_speed_mps": -1.0})
    with pytest.raises(ConfigError, match="unknown key"):
        with_overrides(Settings(), {"reference.nope": 1.0})


def test_update_file_is_validated_and_atomic(tmp_path: Path) -> None:
    path = tmp_path / "v.toml"
    path.write_text("[safety]\nmax_depth_m = 5.0\n")
    update_file(path, {"controllers.simple.kp": 10.0})
    assert load(path).controllers.simple.kp == 10.0 and load(path).safety.max_depth_m == 5.0
    before = path.read_text()
    with pytest.raises(ConfigError):
        update_file(path, {"controllers.simple.kp": -1.0})
    assert path.read_text() == before  # a refused update leaves the file alone
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".")]


def test_atomic_write_failure_keeps_old_content(tmp_path: Path) -> None:
    path = tmp_path / "f.txt"
    atomic_write(path, "old")


    with pytest.raises(TypeError):
        atomic_write(path, 42)  # type: ignore[arg-type]
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["f.txt"]


def test_configuration_reference_is_current() -> None:
    current = (ROOT / "docs" / "configuration.md").read_text(encoding="utf-8")
    assert current == docs.render(), "run: python -m config.docs > docs/configuration.md"


def test_every_settings_key_is_documented() -> None:
    text = docs.render()
    from config.schema import iter_fields

    for path, field, _hint in iter_fields(Settings):
        assert field.metadata.get("doc"), f"{path} has no doc"
        assert f"`{path.rsplit('.', 1)[1]}`" in text


def test_cli_reports_config_error_in_one_line_with_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle.model]\nalpha = \"x\"\n")
    proc = subprocess.run([sys.executable, "-m", "service", "gains", "--config", str(bad)],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "vehicle.model.alpha" in lines[0] and "'x'" in lines[0]
    assert "Traceback" not in proc.stderr
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[safety]\nmax_dept_m = 3\n")
    proc = subprocess.run([sys.executable, "-m", "service", "gains", "--config", str(unknown)],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and "safety.max_dept_m: unknown key" in proc.stderr


# -- rules across fields (issue #12 item 6) --------------------------------------------------
from config.settings import RULES, ConflictError, conflicts  # noqa: E402

BREAKS = [  # (overrides valid one by one, the keys the refusal must name)
    ({"safety.surface_margin_m": 25.0}, ("safety.surface_margin_m", "safety.max_depth_m")),
    ({"safety.surface_margin_m": 20.0}, ("safety.surface_margin_m", "safety.max_depth_m")),
    ({"safety.max_depth_m": 1.0}, ("safety.surface_margin_m", "safety.max_depth_m")),
    ({"safety.min_altitude_m": 999.0, "safety.altitude_hysteresis_m": 5.0},
     ("safety.min_altitude_m", "safety.altitude_hysteresis_m")),
    ({"safety.surface_speed_mps": 1.5}, ("safety.surface_speed_mps",
                                         "safety.max_vertical_speed_mps")),
    ({"reference.max_speed_mps": 0.9, "safety.max_vertical_speed_mps": 2.0},
     ("reference.max_speed_mps", "reference.max_accel_mps2")),
    ({"reference.max_accel_mps2": 3.0}, ("reference.max_speed_mps", "reference.max_accel_mps2")),
    ({"safety.depth_timeout_s": 0.1}, ("safety.depth_timeout_s", "mavlink.sensor_rate_hz")),
    ({"safety.altitude_timeout_s": 0.1}, ("safety.altitude_timeout_s",
                                          "mavlink.sensor_rate_hz")),
    ({"observer.max_coast_s": 0.1}, ("observer.max_coast_s", "mavlink.tick_hz")),
    ({"observer.max_altitude_coast_s": 1.0, "mavlink.tick_hz": 1.0},
     ("observer.max_altitude_coast_s", "mavlink.tick_hz")),
    ({"safety.depth_frozen_s": 3.0, "mavlink.sensor_rate_hz": 1.0},
     ("safety.depth_frozen_s", "mavlink.sensor_rate_hz")),
    ({"formation.leader": 3, "formation.fleet": ["a", "b"]},
     ("formation.leader", "formation.fleet")),
    ({"formation.leader": 1, "formation.fleet": ["medusa", "b"]},
     ("formation.leader", "formation.fleet")),
]


def test_the_shipped_profile_and_the_defaults_break_no_rule() -> None:
    assert conflicts(load()) == [] and conflicts(Settings()) == []


@pytest.mark.parametrize(("overrides", "keys"), BREAKS)
def test_fields_fatal_together_are_refused_naming_both_values_and_the_limits(
        overrides: dict[str, object], keys: tuple[str, str]) -> None:
    with pytest.raises(ConflictError) as err:
        with_overrides(Settings(), overrides)
    text = str(err.value)
    assert "\n" not in text
    for key in keys:
        assert key in text
    [conflict] = [c for c in err.value.conflicts if set(keys) <= set(c.keys)]
    assert all(conflict.allowed_for(k) for k in keys)  # what each may be, given the other


def test_every_rule_has_a_breaking_case_here() -> None:
    hit = {r.fields for r in RULES
           if any(r.check(_unchecked(o)) is not None for o, _ in BREAKS)}
    assert hit == {r.fields for r in RULES}


def _unchecked(overrides: dict[str, object]) -> Settings:
    """Settings with `overrides`, each field checked alone only (to test rules one by one)."""
    from config.schema import build
    table = to_table(Settings())
    for dotted, value in overrides.items():
        node: dict[str, object] = table
        *parents, leaf = dotted.split(".")
        for part in parents:
            child = node[part]
            assert isinstance(child, dict)
            node = child
        node[leaf] = value
    return build(Settings, table)


def test_the_surface_margin_case_of_the_issue_is_refused_at_load(tmp_path: Path) -> None:
    """FTH_SURF_MARGIN ≥ FTH_MAX_DEPTH was accepted: after a breach the climb never ended."""
    path = tmp_path / "v.toml"
    path.write_text("[safety]\nmax_depth_m = 20.0\nsurface_margin_m = 25.0\n")
    with pytest.raises(ConfigError, match=r"surface_margin_m = 25 and safety\.max_depth_m = 20"):
        load(path)
    ok = tmp_path / "ok.toml"
    ok.write_text("[safety]\nmax_depth_m = 5.0\n")
    before = ok.read_text()
    with pytest.raises(ConflictError):
        update_file(ok, {"safety.surface_margin_m": 4.8})
    assert ok.read_text() == before  # a refused update leaves the file alone


def test_a_pair_fixed_together_in_one_file_is_accepted() -> None:
    s = with_overrides(Settings(), {"safety.max_depth_m": 50.0, "safety.surface_margin_m": 30.0})
    assert s.safety.surface_margin_m == 30.0


def test_cli_reports_a_conflict_in_one_line_with_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[safety]\nsurface_margin_m = 25.0\n")
    proc = subprocess.run([sys.executable, "-m", "service", "gains", "--config", str(bad)],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    [line] = proc.stderr.strip().splitlines()
    assert "safety.surface_margin_m = 25" in line and "safety.max_depth_m = 20" in line
