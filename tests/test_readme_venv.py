"""The README's commands, verbatim, from a fresh clone in a fresh virtualenv (issue #15): the
venv line, the test command (restricted through PYTEST_ADDOPTS to the smoke test and an
end-to-end test: the whole suite inside the suite would double CI's time), and the main job
(`fathom demo`, briefly). The commands are read from README.md's "Two commands" section, so a
change of the README is what gets tested — not the CI interpreter, which already has
everything installed."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
# what the README's test command runs here: the smoke test and one end-to-end test
SELECTION = ("tests/test_smoke_core.py "
             "tests/test_sitl_e2e.py::test_sitl_bad_options_exit_2_with_one_line")
DEMO_ARGS = " --duration 20 --quiet --no-telemetry"  # the main job, briefly


def two_commands(readme: str) -> tuple[str, str, str]:
    """(make the venv, the main job, the tests): the indented command blocks of the README's
    "Two commands" section, in order."""
    section = readme.split("\n## Two commands\n", 1)[1].split("\n## ", 1)[0]
    blocks = [m.group(1).strip() for m in re.finditer(r"(?m)^ {4}(\S.*)$", section)]
    venv = next(b for b in blocks if "-m venv" in b)
    main = next(b for b in blocks if "fathom demo" in b)
    tests = next(b for b in blocks if "pytest" in b)
    return venv, main, tests


def test_the_section_is_read_as_the_readme_writes_it() -> None:
    venv, main, tests = two_commands(README.read_text(encoding="utf-8"))
    assert venv.startswith("python3 -m venv ") and "activate" in venv
    assert main.endswith("fathom demo") and "constraints.txt" in main
    assert tests.endswith("python3 -m pytest") and "'.[dev]'" in tests


def _fresh_clone(dest: Path) -> Path:
    """The checkout as a user gets it: `git clone` of this repository (its committed
    tree), or a copy of the files when this is not a git checkout."""
    if (ROOT / ".git").exists() and shutil.which("git"):
        subprocess.run(["git", "clone", "--quiet", str(ROOT), str(dest)], check=True,
                       capture_output=True, timeout=120)
    else:
        shutil.copytree(ROOT, dest, ignore=shutil.ignore_patterns(
            ".venv", "__pycache__", "*.egg-info", ".pytest_cache", ".mypy_cache", "build"))
    return dest


@pytest.mark.e2e
@pytest.mark.timeout(900)  # two installs, each compiling the core (README, "Compiled")
def test_the_readme_commands_pass_in_a_fresh_venv(tmp_path: Path) -> None:
    venv, main, tests = two_commands(README.read_text(encoding="utf-8"))
    clone = _fresh_clone(tmp_path / "fathom")
    script = "\n".join(["set -e", venv, tests, f"{main}{DEMO_ARGS}"])
    env = {k: v for k, v in os.environ.items()
           if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")
           and not k.startswith(("PYTEST_", "PIP_REQUIRE"))}
    env["PYTEST_ADDOPTS"] = f"{SELECTION} -p no:cacheprovider"
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if not (Path(p) / "activate").exists())  # not another venv
    result = subprocess.run(["bash", "-c", script], cwd=clone, env=env, capture_output=True,
                            text=True, timeout=860)
    out = result.stdout + result.stderr
    assert result.returncode == 0, out[-6000:]
    assert (clone / ".venv/bin/fathom").exists(), "the venv holds the fathom command"
    assert re.search(r"\b2 passed\b", out), out[-3000:]  # the selection ran, inside the venv
    assert "engage: accepted" in out and "| depth" in out, out[-3000:]
