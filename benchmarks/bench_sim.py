"""Simulator speed: one 120 s closed-loop scenario vs real time, and a 1000-run Monte-Carlo.

Both run the real control core (one tick per 0.1 s) against the RK4 plant at ≥ 100 Hz with
5 Hz sensors. Every figure is also given as a ratio against the python-control peer
(`peer_control.py`, the continuous nlsys with RK45) timed in the same run: the peer's CPU time
for the same simulated time over Fathom's (> 1: Fathom is faster).
`python3 benchmarks/bench_sim.py [--runs N]` (N defaults to 1000).
"""

from __future__ import annotations

import math
import os
import resource
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path
from unittest import mock

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import peer_control

from config.settings import Settings
from service.core.tick import ControlCore, TickInputs, TickOutput
from service.offline import closed_loop, montecarlo
from sim import scenarios

SCENARIOS = ("step-noise", "quick-steps-noise", "terrain-steps", "sea-trial")


def speed(name: str, controller: str | None = None, repeats: int = 7) -> tuple[float, float]:
    """Median wall time and median CPU time (s) of one 120 s run of scenario `name`.

    CPU time (`time.process_time`) is what a run costs on an idle core; on a shared machine
    the wall time also counts the time other processes held the core.
    """
    sc = replace(scenarios.get(name), duration_s=120.0)
    walls, cpus = [], []
    for i in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        closed_loop.run(sc, controller, Settings(), seed=i)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus)


def world_cost(name: str, repeats: int = 15) -> float:
    """Best CPU time (s) of one 120 s run of `name` without the core's cost: the run is
    recorded once, then replayed with `ControlCore.tick` handing back the recorded outputs
    (and `engaged` the recorded flag), so the world flies the same trajectory and what is
    timed is the plant, the sensors and the closed loop's own bookkeeping."""
    sc = replace(scenarios.get(name), duration_s=120.0)
    real_tick, real_engaged = ControlCore.tick, ControlCore.engaged
    outputs: list[TickOutput] = []
    engaged: list[bool] = []

    def recording(core: ControlCore, inputs: TickInputs) -> TickOutput:
        out = real_tick(core, inputs)
        outputs.append(out)
        engaged.append(core.state.engaged)
        return out

    with mock.patch.object(ControlCore, "tick", recording):
        closed_loop.run(sc, None, Settings(), seed=3)
    done = [0]  # ticks replayed in the current run

    def replay(core: ControlCore, inputs: TickInputs) -> TickOutput:
        done[0] += 1
        return outputs[done[0] - 1]

    flag = property(lambda core: engaged[done[0] - 1] if done[0] else False)
    best = math.inf
    for _ in range(repeats):
        done[0] = 0
        with mock.patch.object(ControlCore, "tick", replay), \
                mock.patch.object(ControlCore, "engaged", flag):
            start = time.process_time()
            closed_loop.run(sc, None, Settings(), seed=3)
            best = min(best, time.process_time() - start)
    assert ControlCore.tick is real_tick and ControlCore.engaged is real_engaged
    return best


def monte_carlo(n: int, name: str = "quick-steps-noise") -> tuple[float, float, float]:
    """`n` Monte-Carlo runs of a 120 s scenario on every core: wall time (s), the CPU time
    the worker processes used (s), and the stable fraction."""
    sc = replace(scenarios.get(name), duration_s=120.0)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    mc = montecarlo.run(sc, "precise", Settings(), n, seed=1, progress=False)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    ok = mc.stable()
    return wall, cpu, sum(1 for x in ok if x) / len(ok)


def main(runs: int = 1000) -> str:
    """The Markdown section of docs/benchmarks.md."""
    cores = os.cpu_count() or 1
    load = os.getloadavg()[0]
    case = peer_control.case()
    peer = peer_control.peer_cpu_s(case)
    rows = ["## Simulator", "",
            f"Load average when measured: {load:.1f} on {cores} cores. CPU time is what a run "
            "costs on an idle core; wall time also counts the time other processes held the "
            f"core. The peer (python-control nlsys, RK45) took {peer * 1e3:.0f} ms CPU per "
            f"{peer_control.DURATION_S:.0f} s in this run.", "",
            "| what | wall time | CPU time | × real time (wall / CPU) | peer ÷ Fathom (CPU) "
            "| of it world and loop (core replayed), best of 15 |", "|---|---|---|---|---|---|"]
    for name in SCENARIOS:
        sc = scenarios.get(name)
        wall, cpu = speed(name)
        world = world_cost(name)
        rows.append(f"| 120 s `{name}` ({sc.controller}), median of 7 | {wall * 1e3:.0f} ms "
                    f"| {cpu * 1e3:.0f} ms | {120.0 / wall:.0f}× / {120.0 / cpu:.0f}× "
                    f"| {peer / cpu:.2f} | {world * 1e3:.1f} ms |")
    wall, cpu, stable = monte_carlo(runs)
    peer_wall = runs * peer / cores  # the peer's CPU for the same runs, spread on the cores
    rows.append(f"| `--montecarlo {runs}` of 120 s `quick-steps-noise` (precise), {cores} "
                f"processes, stable {100 * stable:.1f} % | {wall:.1f} s | {cpu:.1f} s "
                f"(= {cpu / cores:.1f} s on {cores} idle cores) | "
                f"{runs * 120.0 / wall:.0f}× / {runs * 120.0 / cpu:.0f}× per core "
                f"| {peer_wall / wall:.2f} (wall: {peer_wall:.1f} s of peer CPU per core) | — |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    n = int(sys.argv[sys.argv.index("--runs") + 1]) if "--runs" in sys.argv else 1000
    print(main(n))
