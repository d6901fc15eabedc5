"""`fathom … --help` builds its options without the heavy libraries (issue #14): what is
imported is checked, not how long it takes (the time is in docs/benchmarks.md)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from config.settings import CONTROLLERS
from service import cli
from service.offline import arguments

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("numpy", "scipy", "matplotlib", "zenoh", "pymavlink", "mavsdk", "filterpy", "control")


def _imported(args: list[str]) -> tuple[set[str], str]:
    """The top-level packages `python -X importtime ARGS` imported, and what it printed."""
    proc = subprocess.run([sys.executable, "-X", "importtime", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return {line.split("|")[-1].strip().split(".")[0]
            for line in proc.stderr.splitlines() if line.startswith("import time:")}, proc.stdout


@pytest.mark.parametrize("command", [None, *cli.COMMANDS])
def test_help_imports_none_of_the_heavy_libraries(command: str | None) -> None:
    """Beyond what this interpreter imports at start (a site hook may load anything)."""
    argv = ["--help"] if command is None else [command, "--help"]
    start, _ = _imported(["-c", "pass"])
    imported, printed = _imported(["-m", "service", *argv])
    assert printed.startswith("usage: fathom")
    heavy = sorted((imported - start) & set(HEAVY))
    assert heavy == [], f"fathom {' '.join(argv)} imported {heavy}"


def test_the_command_lines_controller_choices_are_the_settings() -> None:
    assert arguments.CONTROLLERS == CONTROLLERS
