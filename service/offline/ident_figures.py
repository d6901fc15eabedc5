"""Regenerate the figures and numbers of docs/identification.md: `python -m
service.offline.ident_figures [OUTDIR]` (default docs/img). Deterministic (fixed seeds)."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from config.settings import IdentificationSettings
from config.vehicle import HeaveModel, ThrusterCurve
from service.core.excitation import ExcitationPlan
from service.core.ident.online import OnlineIdentifier
from service.core.ident.regression import PARAMS, SYMBOLS, theta_of
from service.offline.plots import plot_identification, plot_rls
from service.offline.synthetic import TrialSetup, simulate_trial
from service.offline.trial import Options, feed_online, identify_trial
from sim.world import Disturbance

TRUE = HeaveModel().scaled(alpha=1.2, beta=0.8, gamma=0.9, delta=-1.5)  # as the tests
CURVE = ThrusterCurve()


def accuracy_table(seeds: int = 8, duration_s: float = 600.0, noise_m: float = 0.02,
                   method: str = "output-error") -> str:
    """Markdown: identification error over seeds for a trial length, noise and method."""
    errs = []
    for seed in range(seeds):
        tr = simulate_trial(TrialSetup(model=TRUE, plan=ExcitationPlan(duration_s=duration_s,
                                                                       seed=seed + 1),
                                       noise_m=noise_m, seed=seed))
        fit = identify_trial(tr, CURVE, Options(method=method)).fit
        th = theta_of(TRUE)
        errs.append([*(100 * (fit.theta[:3] / th[:3] - 1)), fit.theta[3] - th[3]])
    e = np.abs(np.array(errs))
    return (f"| {method} | {duration_s:.0f} s | {100 * noise_m:.0f} cm | "
            + " | ".join(f"{np.median(e[:, i]):.1f} / {e[:, i].max():.1f} %" for i in range(3))
            + f" | {np.median(e[:, 3]):.4f} / {e[:, 3].max():.4f} |")


def rls_figure(path: Path) -> str:
    """Online estimates (±2σ) against the truth, with a buoyancy change at 400 s."""
    shift_n, shift_t = 3.0, 400.0
    tr = simulate_trial(TrialSetup(model=TRUE, plan=ExcitationPlan(duration_s=800.0),
                                   disturbance=Disturbance(bias_n=shift_n, bias_t=shift_t),
                                   seed=2))
    oi = OnlineIdentifier(IdentificationSettings(), TRUE)  # the config was identified
    ts: list[float] = []
    th: list[Any] = []
    sd: list[Any] = []
    events: list[Any] = []
    for t, up in feed_online(oi, tr, CURVE):
        events += up.events
        if up.estimate is not None:
            ts.append(t)
            th.append(up.estimate.theta)
            sd.append(up.estimate.stderr)
    t_arr, th_arr, sd_arr = np.array(ts), np.array(th), np.array(sd)
    truth = theta_of(TRUE)
    plant = np.tile(truth, (t_arr.size, 1))
    plant[t_arr >= shift_t, 3] += TRUE.gamma * shift_n
    plot_rls(t_arr, th_arr, sd_arr, truth, plant, SYMBOLS, [e.t for e in events], path,
             "online RLS (λ = 0.998, 5 Hz rows) on a PRBS trial: configured = plant "
             "until +3 N of weight at 400 s; orange: the drift event")
    return "; ".join(f"{e.t:.0f} s {e.code}: {e.text}" for e in events)


def convergence_time(tol_rel: float = 0.10, tol_delta: float = 0.01,
                     tol_alpha: float = 0.35) -> str:
    """When the online α, β, γ, δ enter and then stay inside the tolerances (per seed),
    starting from the nominal Medusa as prior."""
    out = []
    for seed in range(4):
        tr = simulate_trial(TrialSetup(model=TRUE, plan=ExcitationPlan(duration_s=400.0,
                                                                       seed=seed + 1),
                                       seed=seed))
        oi = OnlineIdentifier(IdentificationSettings(), HeaveModel())
        di, last_bad = 0, 0.0
        truth = theta_of(TRUE)
        for t, u in zip(tr.cmd_t, tr.cmd_pct, strict=True):
            while di < tr.t.size and tr.t[di] <= t:
                oi.add_depth(float(tr.t[di]), float(tr.depth[di]))
                di += 1
            oi.add_thrust(float(t), CURVE.thrust(float(u)))
            est = oi.advance(float(t)).estimate
            if est is None:
                last_bad = t
                continue
            e = np.array(est.theta)
            ok = (abs(e[1] / truth[1] - 1) < tol_rel and abs(e[2] / truth[2] - 1) < tol_rel
                  and abs(e[3] - truth[3]) < tol_delta and abs(e[0] / truth[0] - 1) < tol_alpha)
            if not ok:
                last_bad = t
        out.append(last_bad)
    return ", ".join(f"{t:.0f} s" for t in out)


def main(argv: list[str] | None = None) -> int:
    """Write the figures and print the numbers quoted in the docs."""
    args = sys.argv[1:] if argv is None else argv
    outdir = Path(args[0] if args else "docs/img")
    outdir.mkdir(parents=True, exist_ok=True)
    tr = simulate_trial(TrialSetup(model=TRUE, plan=ExcitationPlan(duration_s=600.0)))
    t0 = time.perf_counter()
    ident = identify_trial(tr, CURVE, Options())
    cost = time.perf_counter() - t0
    plot_identification(ident, 30.0, outdir / "ident-fit.png")
    fit = ident.fit
    print("simulated 10 min trial:", ", ".join(
        f"{p}={fit.theta[i]:.5g}±{fit.stderr[i]:.2g} (true {theta_of(TRUE)[i]:.5g})"
        for i, p in enumerate(PARAMS)), f"; identify took {cost * 1000:.0f} ms")
    print("rls events:", rls_figure(outdir / "ident-rls.png"))
    print("rls convergence (β, γ within 10 %, δ within 0.01):",
          convergence_time(tol_alpha=math.inf))
    print("rls convergence (and α within 35 %):", convergence_time())
    print("| method | trial | noise | α median / worst | β | γ | δ (m/s²) |")
    for method in ("least-squares", "output-error"):
        for dur, noise in ((300.0, 0.02), (600.0, 0.02), (600.0, 0.03)):
            print(accuracy_table(duration_s=dur, noise_m=noise, method=method), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
