"""Cost of one control tick (observer + reference + controller + governor) on the nominal loop."""

from __future__ import annotations

import statistics
import time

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


def main() -> str:
    """Median and p99 tick cost per controller, as a Markdown table."""
    rows = ["## Control tick", "", "| controller | median µs | p99 µs |", "|---|---|---|"]
    for name in ("simple", "precise"):
        c = sorted(measure(name))
        rows.append(f"| {name} | {statistics.median(c) * 1e6:.0f} | "
                    f"{c[int(len(c) * 0.99)] * 1e6:.0f} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    print(main())
