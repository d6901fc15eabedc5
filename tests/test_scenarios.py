"""The scenario catalog and user scenario files."""

import re
from pathlib import Path

import pytest

from config.schema import ConfigError
from config.settings import Settings
from config.vehicle import HeaveModel
from service.offline import closed_loop, metrics
from sim import scenarios

ISSUE_NAMES = ("step", "quick-steps", "step-noise", "quick-steps-noise", "step-disturbance",
               "pulse-disturbance", "buoyancy-bias", "heavy-bias", "terrain-steps",
               "mismatch-50", "sea-trial")
EXAMPLE = Path(__file__).resolve().parent.parent / "sim" / "scenarios" / "survey-dive.toml"


def test_catalog_has_every_scenario_of_the_issue() -> None:
    assert tuple(scenarios.CATALOG) == ISSUE_NAMES
    for sc in scenarios.CATALOG.values():
        assert sc.description and sc.duration_s > 0 and sc.controller in sc.controllers()


def test_catalog_worlds_match_their_names() -> None:
    believed = HeaveModel()
    assert scenarios.get("heavy-bias").plant.model(believed).delta == -1.1173
    half = scenarios.get("mismatch-50").plant.model(believed)
    assert (half.alpha, half.beta, half.gamma, half.delta) == pytest.approx(
        (believed.alpha / 2, believed.beta / 2, believed.gamma / 2, believed.delta / 2))
    assert scenarios.get("terrain-steps").frame == "altitude"
    assert scenarios.get("step-noise").depth_sensor.noise_m > 0.0
    assert scenarios.get("step").depth_sensor.noise_m == 0.0
    assert scenarios.get("step").depth_sensor.rate_hz == 5.0  # the thesis's depth rate
    assert None in (v for _, v in scenarios.get("sea-trial").points)  # the surfacing pause


def test_unknown_scenario_names_the_choices() -> None:
    with pytest.raises(ConfigError, match="quick-steps"):
        scenarios.get("nope")


def test_example_file_parses_and_runs() -> None:
    sc = scenarios.load_file(EXAMPLE)
    assert sc.name == "survey-dive" and sc.z0 == 0.0
    assert sc.points[-1] == (140.0, None)
    assert sc.depth_sensor.outages == ((100.0, 100.8),)
    assert dict(sc.settings) == {"reference.max_speed_mps": 0.3}
    tr = closed_loop.run(sc)
    assert tr.settings.reference.max_speed_mps == 0.3
    assert Settings().reference.max_speed_mps != 0.3
    # spikes, dropouts, a short outage, latency, lag, delay, dead zone and mismatch: held
    m = metrics.compute(tr)
    assert m["diverged"] is False and m["failsafes"] == 0
    assert m["max_tracking_error_m"] < 0.5  # type: ignore[operator]
    assert tr["engaged"][-1] == 0.0  # released at the "off" point
    assert tr["depth"][-1] > tr["depth"][-101]  # and the current, stronger than buoyancy, sinks it


def test_scenario_file_can_start_from_a_catalog_scenario(tmp_path: Path) -> None:
    p = tmp_path / "mine.toml"
    p.write_text('base = "terrain-steps"\nduration_s = 30\n[floor]\nkind = "rough"\n'
                 'roughness_m = 0.4\n')
    sc = scenarios.load_file(p)
    assert sc.frame == "altitude" and sc.duration_s == 30.0
    assert sc.floor is not None and sc.floor.kind == "rough"


@pytest.mark.parametrize(("text", "needle"), [
    ("bogus = 1\n", "bogus: unknown key"),
    ("[plant]\nalpha_scal = 0.5\n", "plant.alpha_scal: unknown key"),
    ('[depth_sensor]\nnoise_m = "x"\n', "depth_sensor.noise_m"),
    ("[depth_sensor]\nnoise_m = -1\n", "≥ 0"),
    ('[reference]\npoints = [[10, 1.0], [5, 2.0]]\n', "must not decrease"),
    ('frame = "altitude"\n', "needs a [floor]"),
    ('controller = "altitude"\n', "does not run"),
    ('[floor]\nkind = "wavy"\n', "floor.kind"),
    ("duration_s = 0\n", "duration_s"),
])
def test_bad_scenario_files_fail_with_one_line_naming_the_key(tmp_path: Path, text: str,
                                                               needle: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=re.escape(needle)) as err:
        scenarios.load_file(p)
    assert "\n" not in str(err.value)


def test_a_file_with_wire_faults_is_refused_with_the_reason(tmp_path: Path) -> None:
    path = tmp_path / "faulty.toml"
    path.write_text('base = "step"\n[[faults]]\nkind = "nan"\nstart_s = 10\n')
    with pytest.raises(ConfigError, match=r"faults: .*fathom sitl"):
        scenarios.load_file(path)
