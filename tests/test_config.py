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
    update_file,
    with_overrides,
)
from config.schema import ConfigError, to_table
from config.settings import Settings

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
