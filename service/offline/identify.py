"""`fathom identify LOG`: heave-model identification from a trial log (SPEC §4, then output error).

Reads a `.tlog` or CSV (`service.offline.logs`), fits θ = [α, β, γ, δ] (`service.offline.trial`
on the math of `service.core.ident`), prints the parameters with standard errors, the derived
physical parameters, the fit quality and the excitation warnings; optionally writes JSON, a
plot (measured vs modelled acceleration, free-run simulation vs measured depth) and the
`[vehicle.model]` section of a config file. `--manoeuvre URL` first flies the identification
manoeuvre on a vehicle (`service.offline.manoeuvre`) and then identifies from its log.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

from config.load import load, with_overrides
from config.schema import ConfigError
from config.settings import Settings
from config.vehicle import HeaveModel
from service.core.ident.regression import PARAMS, SYMBOLS, Fit, model_of
from service.offline.logs import LogError, TlogOptions, read_log
from service.offline.plots import plot_identification
from service.offline.toml_edit import update_file
from service.offline.trial import Identification, Options, identify_trial
from service.paths import first_problem

UNITS = ("1/s", "1/m", "1/kg", "m/s²")


def options_from(args: argparse.Namespace, settings: Settings) -> Options:
    """Identification options from the command line over the config's defaults; an option
    that stands for a setting is checked like the setting (ConfigError naming it)."""
    given = {"window_s": args.window, "polyorder": args.polyorder,
             "min_depth_m": args.min_depth, "method": args.method, "shoot_s": args.shoot}
    ident = with_overrides(settings, {f"identification.{k}": v for k, v in given.items()
                                      if v is not None}).identification
    return Options(window_s=ident.window_s, polyorder=ident.polyorder, rate_hz=args.rate,
                   min_depth_m=ident.min_depth_m,
                   thrust_delay_s=args.thrust_delay, thrust_lag_s=args.thrust_lag,
                   dead_zone_pct=args.dead_zone, depth_latency_s=args.depth_latency,
                   method=ident.method, shoot_s=ident.shoot_s,
                   estimate_timing=not args.fixed_timing)


def _parameters(fit: Fit) -> dict[str, dict[str, Any]]:
    """θ with standard errors and units, by name."""
    return {name: {"value": float(fit.theta[i]), "stderr": float(fit.stderr[i]),
                   "unit": UNITS[i]} for i, name in enumerate(PARAMS)}


def result_table(ident: Identification, mass: float) -> dict[str, Any]:
    """The result as plain data (the `--json` document)."""
    fit = ident.fit
    model = fit.model(mass)
    oe = ident.output_error
    return {
        "method": "output-error" if oe is not None else "least-squares",
        "parameters": _parameters(fit),
        "least_squares": _parameters(ident.least_squares or fit),
        "output_error": None if oe is None else {
            "depth_rms_m": oe.depth_rms_m, "noise_m": oe.noise_m, "windows": oe.windows,
            "samples": oe.samples, "evaluations": oe.iterations,
            "timing_s": oe.timing_s, "timing_stderr_s": oe.timing_stderr_s,
            "timing_estimated": oe.timing_estimated},
        "derived": {"total_mass_kg": model.total_mass, "added_mass_kg": model.added_mass,
                    "z_w": model.z_w, "z_ww": model.z_ww, "net_buoyancy_n": model.net_buoyancy,
                    "hold_thrust_n": model.hold_thrust(), "mass_kg": mass},
        "fit": {"residual_rms_mps2": fit.residual_rms, "condition_number": fit.condition,
                "rows": fit.samples, "rate_hz": 1.0 / ident.step, "window_samples": ident.window,
                "duration_s": float(ident.row_t[-1] - ident.row_t[0]) if ident.row_t.size
                else 0.0},
        "warnings": list(ident.warnings),
    }


def report(ident: Identification, configured: HeaveModel, source: str) -> str:
    """The human-readable summary printed by `fathom identify`."""
    fit = ident.fit
    model = fit.model(configured.mass)
    cfg = (configured.alpha, configured.beta, configured.gamma, configured.delta)
    ls = ident.least_squares or fit
    oe = ident.output_error
    lines = [f"identified from {source}: {fit.samples} rows at {1.0 / ident.step:.3g} Hz, "
             f"window {ident.window} samples"]
    if oe is not None:
        lines.append(f"method: output-error from the least squares ({oe.windows} shooting "
                     f"windows, depth RMS {oe.depth_rms_m:.4f} m against noise "
                     f"{oe.noise_m:.4f} m)")
        if oe.timing_estimated:
            lines.append(f"timing: the thrust acts {1e3 * oe.timing_s:+.0f} ± "
                         f"{1e3 * oe.timing_stderr_s:.0f} ms from its logged time, relative to "
                         "depth (fitted; --fixed-timing to assume 0)")
    else:
        lines.append("method: least squares (SPEC §4)")
    lines += ["", f"  {'':2} {'value':>11} {'± 1σ':>10} {'eq.4 LS':>11} {'configured':>11}  "
                  "unit"]
    for i, sym in enumerate(SYMBOLS):
        lines.append(f"  {sym:2} {fit.theta[i]:11.5g} {fit.stderr[i]:10.2g} "
                     f"{ls.theta[i]:11.5g} {cfg[i]:11.5g}  {UNITS[i]}")
    lines += ["", "derived (SPEC §2):",
              f"  m + Ma  = {model.total_mass:9.3f} kg     Ma = {model.added_mass:8.3f} kg "
              f"(m = {model.mass:g} kg)",
              f"  Zw      = {model.z_w:9.3f} kg/s   Zw|w| = {model.z_ww:8.3f} kg/m",
              f"  W + B   = {model.net_buoyancy:9.4f} N      hold thrust = "
              f"{model.hold_thrust():.3f} N", "",
              f"fit: residual RMS {fit.residual_rms:.4f} m/s², condition number "
              f"{fit.condition:.1f}"]
    if ident.warnings:
        lines.append("")
        lines += [f"warning: {w}" for w in ident.warnings]
    return "\n".join(lines)


def mass_note(config: str | None) -> str | None:
    """A warning when the derived masses rest on the shipped default dry mass because the
    config does not set `[vehicle.model].mass` (None when it does)."""
    if not config:
        return None  # the shipped profile is Medusa's, with Medusa's own mass
    try:
        table = tomllib.loads(Path(config).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return None  # load() already read it; nothing more to say
    if "mass" in table.get("vehicle", {}).get("model", {}):
        return None
    return (f"m = {HeaveModel().mass:g} kg is the shipped default (Medusa): set "
            "[vehicle.model].mass in the config for this vehicle's added mass Ma")


def write_model(path: str, model: HeaveModel) -> None:
    """Put the identified model into `[vehicle.model]` of a config file (atomic, validated,
    the file's comments and layout kept)."""
    update_file(path, {f"vehicle.model.{name}": float(getattr(model, name))
                       for name in PARAMS})


def run(args: argparse.Namespace) -> int:
    """Entry point of `fathom identify`."""
    settings = load(args.config)
    outputs = (args.json, args.plot, args.write_config)
    # with --manoeuvre, LOG is the flight log the manoeuvre writes: an output, not an input
    why = first_problem((), (*args.log, *outputs)) if args.manoeuvre else \
        first_problem(args.log, outputs)
    if why:  # before any manoeuvre flies: a usage error
        sys.stderr.write(f"fathom identify: {why}\n")
        return 2
    log: list[str] = list(args.log)
    surface_hpa = args.surface_hpa
    if args.manoeuvre:
        from service.offline.manoeuvre import ManoeuvreFailed, fly, surface_of
        try:
            log = [fly(args, settings)]
        except ManoeuvreFailed as exc:  # nothing flown, nothing written: one line (or none
            if exc.exit_code != 130:    # after an interrupt: the manoeuvre said it)
                sys.stderr.write(f"fathom identify: {exc}\n")
            return exc.exit_code
        surface_hpa = surface_of(args)  # read depth back as the manoeuvre saw it
    if not log:
        sys.stderr.write("fathom identify: error: give a LOG (or --manoeuvre URL)\n")
        return 2
    mav = settings.mavlink
    topts = TlogOptions(depth_source=args.depth_source or mav.depth_source,
                        thrust_source=args.thrust_source, servo_channel=args.servo_channel,
                        surface_hpa=surface_hpa, system_id=args.sysid)
    opts = options_from(args, settings)  # a bad option is a usage error (exit 2), not a log's
    try:
        trial = read_log(log, mav, topts, progress=sys.stderr.isatty())
        ident = identify_trial(trial, settings.vehicle.thrusters, opts,
                               settings.vehicle.model.mass)
    except (LogError, ValueError) as exc:
        sys.stderr.write(f"fathom identify: {exc}\n")
        return 1
    configured = settings.vehicle.model
    print(report(ident, configured, trial.source))
    note = mass_note(args.config)
    if note is not None:
        print(f"warning: {note}")
    table = result_table(ident, configured.mass)
    table["log"] = log
    if args.json:
        Path(args.json).write_text(json.dumps(table, indent=2) + "\n", encoding="utf-8")
    if args.plot:
        plot_identification(ident, configured.mass, args.plot)
        print(f"plot: {args.plot}")
    if args.write_config:
        model = model_of(ident.fit.theta, configured.mass)
        try:
            write_model(args.write_config, model)
        except ConfigError as exc:
            sys.stderr.write(f"fathom identify: not written: {exc}\n")
            return 1
        print(f"wrote [vehicle.model] to {args.write_config}")
    return 1 if args.strict and ident.warnings else 0
