"""Monte-Carlo robustness: many closed-loop runs with drawn plant mismatch, noise and pushes.

Each draw scales the true α, β, γ, δ independently within ±spread of the scenario's plant,
takes a fresh noise seed, scales the scenario's disturbance forces (0.5–1.5×) and optionally
draws a thruster transport delay. Every run is the real core against the world
(`closed_loop.run`); runs are spread over a process pool, one worker per core.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import statistics
from collections.abc import Iterator
from dataclasses import asdict, dataclass, replace

import numpy as np

from config.settings import Settings
from service.offline import closed_loop, metrics
from sim.scenarios import Scenario

LABELS = {"alpha": "α (true / configured)", "beta": "β (true / configured)",
          "gamma": "γ (true / configured)", "delta": "δ (true / configured)",
          "disturbance": "disturbance size (× the scenario's)", "delay_s": "thruster delay [s]"}
WORST_IS_MAX = ("rms_error_m", "max_abs_error_m", "overshoot_m", "overshoot_pct",
                "settling_time_s", "steady_pp_m", "u_rms_pct", "saturation_fraction",
                "max_tracking_error_m", "rms_tracking_error_m")


@dataclass(frozen=True)
class Draw:
    """One Monte-Carlo sample: scale factors (true / scenario), a seed, a delay."""

    index: int
    seed: int
    alpha: float
    beta: float
    gamma: float
    delta: float
    disturbance: float
    delay_s: float


def draws(n: int, seed: int = 1, spread: float = 0.5, delay_max_s: float = 0.0) -> list[Draw]:
    """`n` reproducible draws from `seed`."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        a, b, g, d = (float(x) for x in rng.uniform(1.0 - spread, 1.0 + spread, 4))
        out.append(Draw(i, int(rng.integers(0, 2**31 - 1)), a, b, g, d,
                        float(rng.uniform(0.5, 1.5)), float(rng.uniform(0.0, delay_max_s))))
    return out


def perturbed(scenario: Scenario, draw: Draw) -> Scenario:
    """The scenario's world with a draw's mismatch, disturbance size and delay applied."""
    p = scenario.plant
    plant = replace(p, alpha_scale=p.alpha_scale * draw.alpha,
                    beta_scale=p.beta_scale * draw.beta,
                    gamma_scale=p.gamma_scale * draw.gamma,
                    delta_scale=p.delta_scale * draw.delta,
                    delta=None if p.delta is None else p.delta * draw.delta,
                    delay_s=p.delay_s + draw.delay_s)
    d = scenario.disturbance
    if d is not None:
        k = draw.disturbance
        d = replace(d, step_n=d.step_n * k, pulse_n=d.pulse_n * k, bias_n=d.bias_n * k)
    return replace(scenario, plant=plant, disturbance=d)


_JOB: tuple[Scenario, str, Settings] | None = None


def _init(scenario: Scenario, controller: str, settings: Settings) -> None:
    """Install the study in a worker once, so each task only carries its draw."""
    global _JOB
    _JOB = (scenario, controller, settings)


@dataclass(frozen=True)
class Run:
    """One Monte-Carlo run: what was drawn and the metrics it gave."""

    draw: Draw
    metrics: dict[str, object]

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {"draw": asdict(self.draw), "metrics": self.metrics}


def _one(draw: Draw) -> Run:
    """Run one draw in a worker (the job was installed by `_init`)."""
    assert _JOB is not None
    scenario, controller, settings = _JOB
    trace = closed_loop.run(perturbed(scenario, draw), controller, settings, seed=draw.seed)
    return Run(draw, metrics.compute(trace))


@dataclass
class MonteCarlo:
    """All runs of one Monte-Carlo study and their summary."""

    scenario: str
    controller: str
    runs: list[Run]

    def values(self, key: str) -> list[float]:
        """Metric `key` over the runs (None and NaN left out)."""
        out = []
        for r in self.runs:
            v = r.metrics[key]
            if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
                out.append(float(v))
        return out

    def column(self, key: str) -> list[float]:
        """Metric `key` per run, NaN where it has no value (aligned with `factor`)."""
        out = []
        for r in self.runs:
            v = r.metrics[key]
            ok = isinstance(v, int | float) and not isinstance(v, bool)
            out.append(float(v) if ok else math.nan)  # type: ignore[arg-type]
        return out

    def stable(self) -> list[bool]:
        """Per run: it did not diverge."""
        return [not r.metrics["diverged"] for r in self.runs]

    def factor(self, name: str) -> list[float]:
        """Drawn factor `name` per run."""
        return [float(getattr(r.draw, name)) for r in self.runs]

    def summary(self) -> dict[str, object]:
        """Stable fraction, and the median and worst of each metric."""
        ok = self.stable()
        median: dict[str, float | None] = {}
        worst: dict[str, float | None] = {}
        for key in WORST_IS_MAX:
            v = self.values(key)
            median[key] = round(statistics.median(v), 6) if v else None
            worst[key] = round(max(v), 6) if v else None
        unsettled = sum(1 for r in self.runs if r.metrics["settling_time_s"] is None)
        return {"scenario": self.scenario, "controller": self.controller, "runs": len(ok),
                "stable_fraction": sum(1 for x in ok if x) / len(ok) if ok else 0.0,
                "unsettled_runs": unsettled, "median": median, "worst": worst}


def _pool_map(draw_list: list[Draw], scenario: Scenario, controller: str, settings: Settings,
              workers: int) -> Iterator[Run]:
    """Run the draws on `workers` processes (in order of completion)."""
    if workers <= 1:
        _init(scenario, controller, settings)
        for d in draw_list:
            yield _one(d)
        return
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    chunk = max(1, min(16, len(draw_list) // (workers * 8)))
    with ctx.Pool(workers, initializer=_init, initargs=(scenario, controller, settings)) as pool:
        yield from pool.imap_unordered(_one, draw_list, chunksize=chunk)


def run(scenario: Scenario, controller: str | None, settings: Settings, n: int, *,
        seed: int = 1, spread: float = 0.5, delay_max_s: float = 0.0,
        workers: int | None = None, progress: bool = True) -> MonteCarlo:
    """`n` perturbed runs of `scenario`, on `workers` processes (default: every core)."""
    controller = controller or scenario.controller
    draw_list = draws(n, seed, spread, delay_max_s)
    workers = workers or (os.cpu_count() or 1)
    results: list[Run] = []
    it = _pool_map(draw_list, scenario, controller, settings, min(workers, max(n, 1)))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, total=n, desc=f"{scenario.name} {controller}", unit="run",
                  mininterval=0.5)
    for r in it:
        results.append(r)
    results.sort(key=lambda r: r.draw.index)
    return MonteCarlo(scenario.name, controller, results)
