"""Cost of identification: `fathom identify` on a 10-minute trial, and online RLS per tick."""

from __future__ import annotations

import statistics
import time

import numpy as np

from config.settings import IdentificationSettings
from config.vehicle import HeaveModel, ThrusterCurve
from service.core.excitation import ExcitationPlan
from service.core.ident.online import OnlineIdentifier
from service.offline.synthetic import TrialSetup, simulate_trial
from service.offline.trial import Options, identify_trial


def main() -> str:
    """Offline fit time and the online identifier's per-tick cost, as Markdown."""
    curve = ThrusterCurve()
    trial = simulate_trial(TrialSetup(plan=ExcitationPlan(duration_s=600.0)))
    fits: dict[str, list[float]] = {"least-squares": [], "output-error": []}
    for method, times in fits.items():
        for _ in range(3):
            t0 = time.perf_counter()
            identify_trial(trial, curve, Options(method=method))
            times.append(time.perf_counter() - t0)
    oi = OnlineIdentifier(IdentificationSettings(), HeaveModel())
    costs = []
    di = 0
    for t, u in zip(trial.cmd_t, trial.cmd_pct, strict=True):
        start = time.perf_counter()
        while di < trial.t.size and trial.t[di] <= t:
            oi.add_depth(float(trial.t[di]), float(trial.depth[di]))
            di += 1
        oi.add_thrust(float(t), curve.thrust(float(u)))
        oi.advance(float(t))
        costs.append(time.perf_counter() - start)
    c = np.sort(np.array(costs[50:]))
    rows = ["## Identification", "",
            "| what | median | p99 |", "|---|---|---|",
            f"| `identify_trial` least squares, 10 min at 5 Hz (2,984 rows) | "
            f"{statistics.median(fits['least-squares']) * 1e3:.0f} ms | — |",
            f"| `identify_trial` output error (the default), same trial | "
            f"{statistics.median(fits['output-error']) * 1e3:.0f} ms | — |",
            f"| online identifier per 10 Hz tick (a row every other tick) | "
            f"{np.median(c) * 1e6:.0f} µs | {c[int(c.size * 0.99)] * 1e6:.0f} µs |"]
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    print(main())
