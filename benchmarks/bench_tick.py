"""Cost of one control tick (observer + reference + controller + governor) on the nominal loop."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

from config import native
from config.settings import Settings
from config.types import Measurement, Mode, Setpoint
from config.vehicle import HeaveModel
from service.core.tick import ControlCore, TickInputs


def measure(controller: str, ticks: int = 20000) -> list[float]:
    """Per-tick wall time (s) of an engaged core tracking steps on a simulated vehicle."""
    core = ControlCore(Settings())
    core.set_mode(0.0, Mode.for_controller(controller))
    plant = HeaveModel()
    z, w, thrust, dt = 1.0, 0.0, 0.0, 0.1
    costs: list[float] = []
    for k in range(ticks):
        t = k * dt
        meas = (Measurement(t, "depth", z), Measurement(t, "altitude", 10.0 - z))
        start = time.perf_counter()
        out = core.tick(TickInputs(t, meas))
        costs.append(time.perf_counter() - start)
        if k == 10:
            core.engage(t)
        if k % 300 == 20:
            core.set_setpoint(t, Setpoint("depth", 1.0 + (k // 300) % 3))
        thrust = out.command.thrust_n
        for _ in range(10):
            w += plant.acceleration(w, thrust) * dt / 10
            z += w * dt / 10
    return costs[100:]


def figures() -> dict[str, tuple[float, float]]:
    """(median, p99) tick cost in µs per controller, in this process's core."""
    out = {}
    for name in ("simple", "precise"):
        c = sorted(measure(name))
        out[name] = (statistics.median(c) * 1e6, c[int(len(c) * 0.99)] * 1e6)
    return out


def pure_figures() -> dict[str, tuple[float, float]]:
    """The same in a fresh process running the pure-Python core (FATHOM_PURE=1)."""
    env = {**os.environ, native.PURE_ENV: "1"}
    out = subprocess.run([sys.executable, __file__, "--json"], capture_output=True, text=True,
                         check=True, env=env)
    data: dict[str, list[float]] = json.loads(out.stdout)
    return {k: (v[0], v[1]) for k, v in data.items()}


def main() -> str:
    """Median and p99 tick cost per controller, compiled and pure, as a Markdown table."""
    rows = ["## Control tick", "", f"This process's core: {native.status()}.", "",
            "| controller | core | median µs | p99 µs |", "|---|---|---|---|"]
    runs = [("compiled" if native.status().startswith("compiled") else "pure Python",
             figures())]
    if native.status().startswith("compiled"):
        runs.append(("pure Python (FATHOM_PURE=1)", pure_figures()))
    for name in ("simple", "precise"):
        for label, fig in runs:
            rows.append(f"| {name} | {label} | {fig[name][0]:.0f} | {fig[name][1]:.0f} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    if sys.argv[1:] == ["--json"]:
        print(json.dumps(figures()))
    else:
        print(main())
