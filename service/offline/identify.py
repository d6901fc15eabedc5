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
from pathlib import Path
from typing import Any

from config.load import load, update_file, with_overrides
from config.schema import ConfigError
from config.settings import Settings
from config.vehicle import HeaveModel
from protocol.mavlink.commands import MANOEUVRE_DEFAULTS
from service.core.ident.regression import PARAMS, SYMBOLS, Fit, model_of
from service.offline.logs import THRUST_SOURCES, LogError, TlogOptions, read_log
from service.offline.plots import plot_identification
from service.offline.trial import Identification, Options, identify_trial
from service.paths import first_problem

UNITS = ("1/s", "1/m", "1/kg", "m/s²")
# the manoeuvre's defaults are the wire's (MAV_CMD_USER_1 with zeros flies the same run)
DEFAULT_DURATION, _TOP, _BOTTOM, _LO, _HI, DEFAULT_SEED = MANOEUVRE_DEFAULTS
DEFAULT_BAND, DEFAULT_LEVELS = (_TOP, _BOTTOM), (_LO, _HI)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `fathom identify`."""
    parser.add_argument("log", nargs="*", help="trial log: .tlog or .csv (time_s,depth_m,"
                                               "rpm_pct); several = one flight's rotated files")
    parser.add_argument("--config", help="vehicle config (thruster curve, MAVLink mapping, "
                                         "the model to compare with); default: shipped Medusa")
    parser.add_argument("--json", metavar="FILE", help="write the result as JSON")
    parser.add_argument("--plot", metavar="FILE.png", help="write the fit plots")
    parser.add_argument("--write-config", metavar="FILE",
                        help="write the identified [vehicle.model] into this config file")
    parser.add_argument("--window", type=float, metavar="S",
                        help="Savitzky–Golay window (s); default [identification].window_s")
    parser.add_argument("--polyorder", type=int, help="Savitzky–Golay order (default 2)")
    parser.add_argument("--method", choices=("output-error", "least-squares"),
                        help="refine the least squares on the simulated depth (output-error) "
                             "or stop there; default [identification].method")
    parser.add_argument("--fixed-timing", action="store_true",
                        help="output-error: take the logged thrust timing (with --thrust-delay) "
                             "as exact instead of fitting it")
    parser.add_argument("--shoot", type=float, metavar="S",
                        help="output-error shooting window (s); default "
                             "[identification].shoot_s")
    parser.add_argument("--rate", type=float, metavar="HZ",
                        help="resampling rate; default: the depth's own median rate")
    parser.add_argument("--min-depth", type=float, metavar="M",
                        help="skip rows shallower than this (default "
                             "[identification].min_depth_m)")
    parser.add_argument("--thrust-delay", type=float, default=0.0, metavar="S",
                        help="thrusters act this long after the command (default 0)")
    parser.add_argument("--thrust-lag", type=float, default=0.0, metavar="S",
                        help="first-order thrust lag time constant after the delay (default 0)")
    parser.add_argument("--dead-zone", type=float, default=0.0, metavar="PCT",
                        help="|command| below this gives no thrust (default 0)")
    parser.add_argument("--depth-latency", type=float, default=0.0, metavar="S",
                        help="depth was logged this long after it was measured (default 0)")
    parser.add_argument("--depth-source", choices=("pressure", "vfr_hud", "global_position"),
                        help="tlog depth message; default [mavlink].depth_source")
    parser.add_argument("--thrust-source", choices=THRUST_SOURCES, default="auto",
                        help="tlog thrust message (default auto: the configured sink's)")
    parser.add_argument("--servo-channel", type=int, default=3,
                        help="SERVO_OUTPUT_RAW channel for --thrust-source servo")
    parser.add_argument("--surface-hpa", type=float,
                        help="surface pressure; default: the lowest pressure in the log")
    parser.add_argument("--sysid", type=int, help="only messages from this MAVLink system")
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 when the trial gets an excitation warning")
    man = parser.add_argument_group("identification manoeuvre (flies the vehicle)")
    man.add_argument("--manoeuvre", metavar="URL",
                     help="fly a PRBS/chirp of thrust through the autopilot at URL (e.g. "
                          "tcp:127.0.0.1:5760), record it to LOG (default "
                          "ident-<time>.tlog), then identify")
    man.add_argument("--kind", choices=("prbs", "chirp"), default="prbs")
    man.add_argument("--duration", type=float, default=DEFAULT_DURATION, metavar="S")
    man.add_argument("--band", type=float, nargs=2, default=DEFAULT_BAND,
                     metavar=("TOP_M", "BOTTOM_M"), help="depth band of the manoeuvre")
    man.add_argument("--level", type=float, nargs=2, default=DEFAULT_LEVELS,
                     metavar=("MIN_PCT", "MAX_PCT"), help="PRBS step magnitudes (rpm %%)")
    man.add_argument("--hold", type=float, nargs=2, default=(3.0, 10.0),
                     metavar=("MIN_S", "MAX_S"), help="PRBS hold times")
    man.add_argument("--seed", type=int, default=int(DEFAULT_SEED))
    man.add_argument("--arm", action="store_true", help="arm the autopilot if it is not")
    man.add_argument("--time-scale", type=float, default=1.0, metavar="N",
                     help="vehicle seconds per wall second (a SITL run with --speed N)")
    man.add_argument("--depth-rate", type=float, default=20.0, metavar="HZ",
                     help="rate asked of the depth message (default 20; faster than the "
                          "sensor keeps its samples' timing)")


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


def write_model(path: str, model: HeaveModel) -> None:
    """Put the identified model into `[vehicle.model]` of a config file (atomic, validated)."""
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
        from service.offline.manoeuvre import fly, surface_of
        log = [fly(args, settings)]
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
