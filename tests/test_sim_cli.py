"""`fathom sim`: metrics table, JSON of INTERFACES §1, CSV trace, plots, compare, Monte-Carlo."""

import csv
import json
from dataclasses import replace
from pathlib import Path

import pytest

from config.settings import Settings
from service.cli import main
from service.offline import montecarlo
from sim import scenarios


def test_json_csv_and_plot_of_one_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.json"
    png = tmp_path / "run.png"
    assert main(["sim", "step", "--controller", "simple", "--duration", "40", "--json",
                 str(out), "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert "overshoot_pct" in text and "simple" in text
    doc = json.loads(out.read_text())
    assert doc["scenario"] == "step" and doc["controller"] == "simple"
    assert doc["duration_s"] == 40.0
    for key in ("rms_error_m", "max_abs_error_m", "overshoot_m", "overshoot_pct",
                "settling_time_s", "steady_pp_m", "u_rms_pct", "saturation_fraction",
                "diverged"):
        assert key in doc["metrics"]
    rows = list(csv.reader(Path(doc["trace"]).read_text().splitlines()))
    assert rows[0][:8] == ["t", "reference", "filtered_reference", "value", "estimate",
                           "velocity", "thrust_n", "rpm_pct"]
    assert len(rows) == 402
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_compare_writes_one_figure_and_both_runs(tmp_path: Path) -> None:
    out, png = tmp_path / "c.json", tmp_path / "c.png"
    assert main(["sim", "quick-steps", "--compare", "simple,precise", "--duration", "30",
                 "--json", str(out), "--plot", str(png)]) == 0
    doc = json.loads(out.read_text())
    assert [d["controller"] for d in doc["compare"]] == ["simple", "precise"]
    assert all(Path(d["trace"]).exists() for d in doc["compare"])
    assert png.exists()


def test_scenario_file_and_altitude_plot(tmp_path: Path) -> None:
    sc = tmp_path / "alt.toml"
    sc.write_text('base = "terrain-steps"\nduration_s = 40\n')
    png = tmp_path / "alt.png"
    assert main(["sim", "--scenario-file", str(sc), "--plot", str(png)]) == 0
    assert png.exists()


@pytest.mark.parametrize("argv", [
    ["sim", "nope"],
    ["sim", "step", "--controller", "altitude"],
    ["sim", "terrain-steps", "--compare", "simple,precise"],
    ["sim"],
    ["sim", "step", "--duration", "-1"],
    ["sim", "step", "--montecarlo", "2", "--map", "alpha,zeta"],
    ["sim", "step", "--montecarlo", "2", "--compare", "simple,precise"],
])
def test_usage_errors_exit_2_with_one_line(argv: list[str],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err


def test_list_names_the_catalog(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--list"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in scenarios.CATALOG)


def test_montecarlo_uses_a_pool_and_reports_stability(tmp_path: Path) -> None:
    out, png = tmp_path / "mc.json", tmp_path / "map.png"
    assert main(["sim", "step", "--montecarlo", "6", "--duration", "30", "--workers", "2",
                 "--no-progress", "--json", str(out), "--plot", str(png),
                 "--map", "gamma,delta"]) == 0
    doc = json.loads(out.read_text())
    assert doc["runs"] == 6 and 0.0 <= doc["stable_fraction"] <= 1.0
    assert len(doc["samples"]) == 6 and "steady_pp_m" in doc["worst"]
    gammas = [s["draw"]["gamma"] for s in doc["samples"]]
    assert all(0.5 <= g <= 1.5 for g in gammas) and len(set(gammas)) == 6
    assert png.exists()


def test_montecarlo_is_reproducible_and_pool_equals_serial() -> None:
    sc = scenarios.get("step-noise")
    short = replace(sc, duration_s=20.0)
    a = montecarlo.run(short, "precise", Settings(), 4, seed=3, workers=2, progress=False)
    b = montecarlo.run(short, "precise", Settings(), 4, seed=3, workers=1, progress=False)
    assert [r.metrics for r in a.runs] == [r.metrics for r in b.runs]
    drawn = montecarlo.perturbed(sc, a.runs[0].draw)
    assert drawn.plant.alpha_scale == a.runs[0].draw.alpha


def test_an_output_into_a_missing_folder_is_one_line_and_exit_2(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "step", "--duration", "5", "--json", "/proc/nope/run.json"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fathom sim: ") and "\n" not in err
