"""`fathom sim`: run a scenario in process against the real control core; metrics, JSON, CSV, plots.

    fathom sim step --controller simple
    fathom sim quick-steps-noise --compare simple,precise --plot out.png --json out.json
    fathom sim --scenario-file my.toml --json my.json
    fathom sim mismatch-50 --montecarlo 1000 --map alpha,gamma --plot map.png
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from config.load import load
from config.schema import ConfigError
from service.offline import closed_loop, metrics
from service.offline.arguments import FACTORS
from service.paths import first_problem
from sim import scenarios

TABLE_KEYS = ("rms_error_m", "max_abs_error_m", "overshoot_m", "overshoot_pct",
              "settling_time_s", "steady_pp_m", "u_rms_pct", "saturation_fraction", "diverged",
              "max_tracking_error_m", "recovery_time_s", "disturbance_peak_m",
              "delta_hat_final", "delta_true")


def _scenario(args: argparse.Namespace) -> scenarios.Scenario:
    """The scenario the arguments name, with --duration applied."""
    if args.scenario_file:
        if args.scenario:
            raise ConfigError("give SCENARIO or --scenario-file, not both")
        sc = scenarios.load_file(args.scenario_file)
    elif args.scenario:
        sc = scenarios.get(args.scenario)
    else:
        raise ConfigError("SCENARIO: required (or --scenario-file); --list shows the catalog")
    if args.duration is not None:
        if args.duration <= 0.0:
            raise ConfigError(f"--duration: got {args.duration}; expected a positive number")
        sc = replace(sc, duration_s=args.duration)
    return sc


def _fmt(v: object) -> str:
    """A metric value as the table shows it."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def table(docs: list[dict[str, object]]) -> str:
    """The metrics of one or more runs side by side, as aligned text."""
    names = [str(d["controller"]) for d in docs]
    rows = [("metric", *names)]
    for key in TABLE_KEYS:
        vals = [d["metrics"].get(key) for d in docs]  # type: ignore[attr-defined]
        if all(v is None for v in vals) and key in ("recovery_time_s", "disturbance_peak_m"):
            continue
        rows.append((key, *(_fmt(v) for v in vals)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True))
                     for r in rows)


def _write_json(path: str, doc: object) -> None:
    """Write a JSON document (its folder was checked by `run`)."""
    Path(path).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


def _list() -> int:
    """Print the catalog, one scenario a line."""
    for sc in scenarios.CATALOG.values():
        print(f"{sc.name:18s} {sc.frame:8s} {sc.duration_s:5.0f} s  {sc.description}")
    return 0


def _controllers(args: argparse.Namespace, sc: scenarios.Scenario) -> list[str]:
    """The controllers to run: --compare's list, or one."""
    if args.compare:
        names = [c.strip() for c in args.compare.split(",") if c.strip()]
        bad = [c for c in names if c not in sc.controllers()]
        if bad or not names:
            raise ConfigError(f"--compare: got {args.compare!r}; {sc.name} runs "
                              f"{', '.join(sc.controllers())}")
        return names
    return [args.controller or sc.controller]


def _montecarlo(args: argparse.Namespace, sc: scenarios.Scenario) -> int:
    """`--montecarlo N`: run the study, print its summary, write JSON and the map."""
    axes = [a.strip() for a in args.map.split(",")]
    if len(axes) != 2 or any(a not in FACTORS for a in axes):
        raise ConfigError(f"--map: got {args.map!r}; expected two of "
                          + ", ".join(FACTORS))
    if args.montecarlo < 1:
        raise ConfigError(f"--montecarlo: got {args.montecarlo}; expected N ≥ 1")
    if not 0.0 <= args.spread < 1.0:
        raise ConfigError(f"--spread: got {args.spread}; expected a number in [0, 1)")
    if args.compare:
        raise ConfigError("--compare: not with --montecarlo; run one study per --controller")
    from service.offline import montecarlo, plots  # only a study needs the pool and the map
    settings = load(args.config)
    controller = _controllers(args, sc)[0]
    mc = montecarlo.run(sc, controller, settings, args.montecarlo, seed=args.seed,
                        spread=args.spread, delay_max_s=args.delay_max, workers=args.workers,
                        progress=not args.no_progress)
    summary = mc.summary()
    print(f"{sc.name} / {controller}: {summary['runs']} runs, stable "
          f"{100 * float(summary['stable_fraction']):.1f} %")  # type: ignore[arg-type]
    med, worst = summary["median"], summary["worst"]
    print(f"{'metric':22s}  {'median':>10s}  {'worst':>10s}")
    for key in montecarlo.WORST_IS_MAX:
        print(f"{key:22s}  {_fmt(med[key]):>10s}  {_fmt(worst[key]):>10s}")  # type: ignore[index]
    if args.json:
        doc = dict(summary)
        doc["spread"], doc["seed"] = args.spread, args.seed
        doc["samples"] = [r.as_dict() for r in mc.runs]
        _write_json(args.json, doc)
    if args.plot:
        x, y = mc.factor(axes[0]), mc.factor(axes[1])
        plots.plot_stability_map(
            x, y, mc.stable(), mc.column("steady_pp_m"),
            (montecarlo.LABELS[axes[0]], montecarlo.LABELS[axes[1]]), args.plot,
            f"{sc.name} / {controller}: {len(x)} draws (±{100 * args.spread:.0f} % on α β γ δ"
            + (f", delay ≤ {args.delay_max:g} s" if args.delay_max > 0 else "")
            + f"), stable {100 * float(summary['stable_fraction']):.1f} %")  # type: ignore[arg-type]
    return 0


def _hazards(args: argparse.Namespace) -> int:
    """`--hazards N`: the campaign; exit 1 when an invariant broke, with each failing seed
    and the command that replays it."""
    if args.hazards < 1:
        raise ConfigError(f"--hazards: got {args.hazards}; expected N ≥ 1")
    if args.scenario or args.scenario_file:
        raise ConfigError("--hazards: draws its own worlds; give no SCENARIO")
    from service.offline import hazards  # only the campaign needs it
    duration = args.duration if args.duration is not None else hazards.EPISODE_S
    if duration < 20.0:
        raise ConfigError(f"--duration: got {duration:g}; a hazard episode needs ≥ 20 s")
    settings = load(args.config)
    seeds = range(args.seed, args.seed + args.hazards)
    found = hazards.Summary()
    it = hazards.campaign(seeds, settings, duration_s=duration, workers=args.workers)
    if not args.no_progress:
        from tqdm import tqdm
        it = tqdm(it, total=args.hazards, desc="hazards", unit="episode", mininterval=0.5)
    for outcome in it:
        found.add(outcome)
    doc = found.as_dict()
    print(f"hazard campaign: {found.episodes} episodes of {duration:g} s from seed "
          f"{args.seed}, {doc['faults_total']} faults, {found.failsafes} failsafes, "
          f"{found.engaged_s / 3600:.1f} h engaged")
    for name, count in found.by_invariant().items():
        print(f"  {name:18s} {count}")
    config = f" --config {args.config}" if args.config else ""
    for v in sorted(found.violations, key=lambda v: v.seed):
        ep = hazards.draw(v.seed, duration)
        print(f"VIOLATION seed {v.seed} t={v.t:.1f} s {v.invariant}: {v.detail}\n"
              f"  faults: {ep.describe()}\n"
              f"  replay: fathom sim --hazards 1 --seed {v.seed} --duration {duration:g}"
              f"{config} --workers 1")
    if args.json:
        _write_json(args.json, doc)
    return 1 if found.violations else 0


def run(args: argparse.Namespace) -> int:
    """Entry point of `fathom sim`; a missing input or an output into a missing folder is one
    line, exit 2; a file that then cannot be written is one line, exit 1."""
    why = first_problem((args.scenario_file,), (args.json, args.csv, args.plot))
    if why:
        sys.stderr.write(f"fathom sim: {why}\n")
        return 2
    try:
        return _run(args)
    except BrokenPipeError:
        raise  # the reader left (`| head`): the command line's own quiet exit
    except OSError as exc:
        sys.stderr.write(f"fathom sim: {exc.filename or ''}: {exc.strerror or exc}\n")
        return 1


def _run(args: argparse.Namespace) -> int:
    """`fathom sim` proper."""
    if args.list:
        return _list()
    if args.hazards is not None:
        return _hazards(args)
    sc = _scenario(args)
    if args.montecarlo is not None:
        return _montecarlo(args, sc)
    settings = load(args.config)
    names = _controllers(args, sc)
    traces = [closed_loop.run(sc, c, settings, seed=args.seed) for c in names]
    csv_base = Path(args.csv) if args.csv else (Path(args.json).with_suffix(".csv")
                                                 if args.json else None)
    docs = []
    for tr in traces:
        path = None
        if csv_base is not None:
            p = csv_base if len(traces) == 1 else csv_base.with_name(
                f"{csv_base.stem}-{tr.controller}{csv_base.suffix}")
            path = str(tr.write_csv(p))
        docs.append(metrics.result(tr, path))
    print(f"{sc.name}: {sc.description} ({sc.duration_s:g} s, seed {args.seed})")
    print(table(docs))
    if args.json:
        doc = docs[0] if len(docs) == 1 else {"scenario": sc.name, "compare": docs}
        _write_json(args.json, doc)
    if args.plot:
        from service.offline import plots  # matplotlib only when a plot is asked for
        plots.plot_runs(traces, args.plot)
    if any(d["metrics"]["diverged"] for d in docs):  # type: ignore[index]
        sys.stderr.write("warning: a run diverged\n")
    return 0
