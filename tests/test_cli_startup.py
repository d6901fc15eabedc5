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


def _imported(argv: list[str]) -> set[str]:
    """The top-level packages `python -m service ARGV` imported (from `-X importtime`)."""
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "service", *argv],
                          cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "usage: fathom" in proc.stdout
    return {line.split("|")[-1].strip().split(".")[0]
            for line in proc.stderr.splitlines() if line.startswith("import time:")}


@pytest.mark.parametrize("command", [None, *cli.COMMANDS])
def test_help_imports_none_of_the_heavy_libraries(command: str | None) -> None:
    argv = ["--help"] if command is None else [command, "--help"]
    heavy = sorted(_imported(argv) & set(HEAVY))
    assert heavy == [], f"fathom {' '.join(argv)} imported {heavy}"


def test_the_command_lines_controller_choices_are_the_settings() -> None:
    assert arguments.CONTROLLERS == CONTROLLERS
