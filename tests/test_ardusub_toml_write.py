"""`--write` keeps the profile's comments and layout (issue #16, item 5): `fathom identify
--write-config` and `fathom gains --write` change only the keys they own (a tomlkit round
trip, `service/offline/toml_edit.py`), and `identify` says when the derived masses rest on the
shipped default dry mass instead of the configured vehicle's."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from config.schema import ConfigError
from config.vehicle import HeaveModel
from service.offline.identify import mass_note, write_model
from service.offline.toml_edit import update_file

PROFILE = """\
# A vehicle profile with its reasons written beside the numbers.
[vehicle]
name = "rov"   # the shore console's name

[vehicle.model]
# from the first dive
alpha = 0.0
beta = -6.0    # quadratic drag
gamma = 0.09
delta = -0.05
mass = 10.5    # dry mass, kg

[mavlink]
depth_source = "vfr_hud"  # ArduSub's EKF depth
"""


def test_write_model_changes_the_numbers_and_keeps_every_comment(tmp_path: Path) -> None:
    path = tmp_path / "rov.toml"
    path.write_text(PROFILE)
    write_model(str(path), HeaveModel(alpha=-0.01, beta=-6.57, gamma=0.0952, delta=-0.06,
                                      mass=10.5))
    text = path.read_text()
    for line in PROFILE.splitlines():
        if "#" in line and "=" not in line:
            assert line in text  # whole-line comments, where they were
    assert "# quadratic drag" in text and "# ArduSub's EKF depth" in text
    table = tomllib.loads(text)
    assert table["vehicle"]["model"]["beta"] == -6.57
    assert table["vehicle"]["model"]["mass"] == 10.5  # not written: the configured one
    assert table["mavlink"]["depth_source"] == "vfr_hud"
    assert text.index("[vehicle.model]") < text.index("[mavlink]")  # the order stays


def test_gains_go_into_a_table_the_file_did_not_have(tmp_path: Path) -> None:
    path = tmp_path / "rov.toml"
    path.write_text(PROFILE)
    update_file(path, {"controllers.precise.kp": 1.5, "controllers.precise.kd": 2.5})
    text = path.read_text()
    assert text.startswith(PROFILE.splitlines()[0])
    assert tomllib.loads(text)["controllers"]["precise"] == {"kp": 1.5, "kd": 2.5}


def test_an_invalid_result_is_refused_and_the_file_is_untouched(tmp_path: Path) -> None:
    path = tmp_path / "rov.toml"
    path.write_text(PROFILE)
    with pytest.raises(ConfigError):
        update_file(path, {"vehicle.model.gamma": -1.0})
    assert path.read_text() == PROFILE


def test_the_mass_note_names_the_missing_key(tmp_path: Path) -> None:
    with_mass = tmp_path / "with.toml"
    with_mass.write_text(PROFILE)
    assert mass_note(str(with_mass)) is None
    without = tmp_path / "without.toml"
    without.write_text("[vehicle.model]\nbeta = -6.0\n")
    note = mass_note(str(without))
    assert note is not None and "[vehicle.model].mass" in note and "30" in note
    assert mass_note(None) is None  # the shipped profile: Medusa's own mass
