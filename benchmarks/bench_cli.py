"""Start-up of the tool (issue #14): every `fathom … --help`, and `fathom sim step`, by the
wall clock of a fresh process (what a user waits for), median and best of `REPEATS`.

`python3 benchmarks/bench_cli.py` (or `run.py cli`). The command is the `fathom` script
beside this interpreter when it exists (the installed entry point), else `python -m service`.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from service.cli import COMMANDS  # noqa: E402  (light: argparse and the option modules)

REPEATS = 7


def fathom() -> list[str]:
    """How to start `fathom` here."""
    script = Path(sys.executable).with_name("fathom")
    return [str(script)] if script.exists() else [sys.executable, "-m", "service"]


def wall(argv: list[str], repeats: int = REPEATS) -> tuple[float, float]:
    """(median, best) wall time in s of running `argv` to its end, output discarded."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       check=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times), min(times)


def main() -> str:
    """The Markdown section of docs/benchmarks.md."""
    cmd = fathom()
    rows = ["## Start-up", "", f"`{' '.join(Path(c).name for c in cmd)} …`, a fresh process "
            f"each, median / best of {REPEATS} (target: every `--help` ≤ 0.3 s, `sim step` "
            "≤ 1.5 s).", "", "| command | median s | best s |", "|---|---|---|"]
    for name in ("", *COMMANDS):
        med, best = wall([*cmd, *([name] if name else []), "--help"])
        rows.append(f"| `fathom {name + ' ' if name else ''}--help` | {med:.3f} | {best:.3f} |")
    med, best = wall([*cmd, "sim", "step"], repeats=5)
    rows.append(f"| `fathom sim step` (80 s simulated, metrics printed) | {med:.3f} | {best:.3f} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    print(main())
