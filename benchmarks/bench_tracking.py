"""Tracking at the physical limit (issue #14): steps, quick steps and a hold through the real
closed loop (service/offline/closed_loop.py), 5 Hz depth with 2 cm σ, the reference at 90 %
of the vehicle's capability (sim/scenarios/tracking-5hz.toml). Prints the Markdown table of
docs/benchmarks.md; the targets are in the header of each column.

    python3 benchmarks/bench_tracking.py [--seeds N]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from config.settings import Settings
from service.offline import closed_loop, metrics
from sim.scenarios import Scenario, load_file
from sim.world import Altimeter, SeaFloor

SCENARIO = Path(__file__).resolve().parents[1] / "sim" / "scenarios" / "tracking-5hz.toml"
FLOOR_M = 12.0  # the altitude runs fly over a flat floor this deep


def _step(base: Scenario, frame: str, start: float, target: float) -> Scenario:
    """A step from a hold at `start` to `target` (depth m) at 10 s, in `frame`, judged over
    the 10 s after it (the quick steps' cadence: a step's overshoot is its transient's, not
    the hold noise of the next half minute)."""
    if frame == "depth":
        return replace(base, name=f"step {start:g}→{target:g}", duration_s=20.0, z0=start,
                       points=((0.0, start), (10.0, target)))
    return replace(base, name=f"step {start:g}→{target:g}", frame="altitude",
                   controller="altitude", duration_s=20.0, z0=start,
                   points=((0.0, FLOOR_M - start), (10.0, FLOOR_M - target)),
                   floor=SeaFloor(depth=FLOOR_M), altimeter=Altimeter(rate_hz=5.0,
                                                                      noise_m=0.02))


def step_row(base: Scenario, controller: str, start: float, target: float,
             seeds: int) -> tuple[float, float, float]:
    """(worst settling s, worst overshoot %, worst per-step saturation) over `seeds` seeds."""
    frame = "altitude" if controller == "altitude" else "depth"
    sc = _step(base, frame, start, target)
    settle, over, sat = [], [], []
    for seed in range(1, seeds + 1):
        tr = closed_loop.run(sc, controller, seed=seed)
        st = metrics.steps(tr)[-1]
        s = metrics.settling_time(tr, st)
        settle.append(math.inf if s is None else s)
        over.append(100.0 * metrics.overshoot(tr, st) / abs(st.target - st.start))
        sat.append(metrics.saturation_fraction(tr, [st]))
    return max(settle), max(over), max(sat)


def quick_rms(base: Scenario, controller: str, seeds: int) -> float:
    """Worst RMS error (m) of the truth to the reference the core follows (the filtered one)
    over quick steps of 0.5–1 m every 10 s."""
    pts = ((0.0, 2.0), (10.0, 3.0), (20.0, 2.5), (30.0, 1.5), (40.0, 2.2), (50.0, 3.0),
           (60.0, 2.0), (70.0, 2.8), (80.0, 2.0))
    sc = replace(base, name="quick", duration_s=90.0, z0=2.0, points=pts)
    out = []
    for seed in range(1, seeds + 1):
        tr = closed_loop.run(sc, controller, seed=seed)
        err = tr["value"] - tr["filtered_reference"]
        out.append(float(np.sqrt(np.nanmean(err[tr["t"] >= 1.0] ** 2))))
    return max(out)


def hold(base: Scenario, controller: str, seeds: int) -> tuple[float, float]:
    """(depth σ m, command σ % rpm) holding 2 m for 60 s after 20 s to settle (worst seed)."""
    sc = replace(base, name="hold", duration_s=80.0, z0=2.0, points=((0.0, 2.0),))
    zs, us = [], []
    for seed in range(1, seeds + 1):
        tr = closed_loop.run(sc, controller, seed=seed)
        m = tr["t"] >= 20.0
        zs.append(float(np.std(tr["value"][m])))
        us.append(float(np.std(tr["rpm_pct"][m])))
    return max(zs), max(us)


def table(seeds: int) -> str:
    """The Markdown table of the tracking benchmark."""
    base = load_file(SCENARIO)
    s = closed_loop.settings_for(base, Settings())
    ref = s.reference
    lines = [f"Scenario `{SCENARIO.name}`: depth {base.depth_sensor.rate_hz:g} Hz, "
             f"σ {base.depth_sensor.noise_m * 100:g} cm; reference speed_fraction "
             f"{ref.speed_fraction:g}, accel_fraction {ref.accel_fraction:g}, smoothing "
             f"{ref.smoothing_s:g} s; worst of {seeds} seeds.", "",
             "| controller | step | settle 5 % s (1 m ≤ 2.3, 4 m ≤ 7.1) | overshoot % (≤ 2) "
             "| saturated share |", "|---|---|---|---|---|"]
    for ctl in ("precise", "altitude", "simple"):
        for a, b in ((2.0, 3.0), (3.0, 2.0), (2.0, 6.0), (6.0, 2.0)):
            st, os_, sat = step_row(base, ctl, a, b, seeds)
            settle = f"{st:.2f}" if math.isfinite(st) else "> 10 (not in the window)"
            lines.append(f"| {ctl} | {a:g} → {b:g} m | {settle} | {os_:.2f} | {sat:.3f} |")
    lines += ["", "| controller | quick steps RMS cm (≤ 2) | hold σ cm (≤ 1) "
              "| command σ % rpm (≤ 4) |", "|---|---|---|---|"]
    for ctl in ("precise", "simple"):
        q = quick_rms(base, ctl, seeds)
        zs, us = hold(base, ctl, seeds)
        lines.append(f"| {ctl} | {q * 100:.2f} | {zs * 100:.2f} | {us:.2f} |")
    return "\n".join(lines) + "\n"


def main(seeds: int = 3) -> str:
    """The tracking section as Markdown (benchmarks/run.py calls this)."""
    return "## Tracking at the physical limit\n\n" + table(seeds)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="seeds per case (default 3)")
    print(main(parser.parse_args().seeds), end="")
