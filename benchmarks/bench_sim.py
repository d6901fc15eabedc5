"""Simulator speed: one 120 s closed-loop scenario vs real time, and a 1000-run Monte-Carlo.

Both run the real control core (one tick per 0.1 s) against the RK4 plant at ≥ 100 Hz with
5 Hz sensors. `python3 benchmarks/bench_sim.py [--runs N]` (N defaults to 1000).
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from config.settings import Settings
from service.offline import closed_loop, montecarlo
from sim import scenarios

SCENARIOS = ("step-noise", "quick-steps-noise", "terrain-steps", "sea-trial")


def speed(name: str, controller: str | None = None, repeats: int = 7) -> float:
    """Median wall time (s) of one 120 s run of scenario `name`."""
    sc = replace(scenarios.get(name), duration_s=120.0)
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        closed_loop.run(sc, controller, Settings(), seed=i)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def monte_carlo(n: int, name: str = "quick-steps-noise") -> tuple[float, float]:
    """Wall time (s) of `n` Monte-Carlo runs of a 120 s scenario on every core, and the
    stable fraction."""
    sc = replace(scenarios.get(name), duration_s=120.0)
    start = time.perf_counter()
    mc = montecarlo.run(sc, "precise", Settings(), n, seed=1, progress=False)
    wall = time.perf_counter() - start
    ok = mc.stable()
    return wall, sum(1 for x in ok if x) / len(ok)


def main(runs: int = 1000) -> str:
    """The Markdown section of docs/benchmarks.md."""
    load = os.getloadavg()[0]
    rows = ["## Simulator", "",
            f"Load average when measured: {load:.1f} on {os.cpu_count()} cores "
            "(other engineers' tests share the machine).", "",
            "| what | wall time | × real time |", "|---|---|---|"]
    for name in SCENARIOS:
        sc = scenarios.get(name)
        wall = speed(name)
        rows.append(f"| 120 s `{name}` ({sc.controller}), median of 7 | {wall * 1e3:.0f} ms "
                    f"| {120.0 / wall:.0f}× |")
    wall, stable = monte_carlo(runs)
    rows.append(f"| `--montecarlo {runs}` of 120 s `quick-steps-noise` (precise), "
                f"{os.cpu_count()} processes | {wall:.1f} s | "
                f"{runs * 120.0 / wall:.0f}× (stable {100 * stable:.1f} %) |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    n = int(sys.argv[sys.argv.index("--runs") + 1]) if "--runs" in sys.argv else 1000
    print(main(n))
