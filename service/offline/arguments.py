"""The options of the offline commands — `fathom sim`, `gains`, `identify`, `replay` — with
the standard library only: their `--help` builds without importing numpy, scipy, matplotlib or
python-control, which only the command that runs needs."""

from __future__ import annotations

import argparse

from protocol.mavlink.defaults import MANOEUVRE_DEFAULTS

CONTROLLERS = ("simple", "precise", "altitude")  # config.settings.CONTROLLERS (a test checks)
# what a Monte-Carlo run draws, the axes a stability map can take
FACTORS = ("alpha", "beta", "gamma", "delta", "disturbance", "delay_s")
THRUST_SOURCES = ("auto", "rc_override", "manual_control", "servo")  # tlog thrust messages
# the manoeuvre's defaults are the wire's (MAV_CMD_USER_1 with zeros flies the same run)
DEFAULT_DURATION, _TOP, _BOTTOM, _LO, _HI, DEFAULT_SEED = MANOEUVRE_DEFAULTS
DEFAULT_BAND, DEFAULT_LEVELS = (_TOP, _BOTTOM), (_LO, _HI)


def sim(parser: argparse.ArgumentParser) -> None:
    """Arguments of `fathom sim` (INTERFACES §1)."""
    parser.add_argument("scenario", nargs="?", metavar="SCENARIO",
                        help="catalog scenario (--list names them)")
    parser.add_argument("--controller", choices=CONTROLLERS,
                        help="controller to run (default: the scenario's)")
    parser.add_argument("--scenario-file", metavar="FILE.toml",
                        help="a user scenario (schema in docs/simulation.md)")
    parser.add_argument("--config", metavar="FILE", help="Fathom config (default: shipped)")
    parser.add_argument("--seed", type=int, default=1, help="noise seed (default 1)")
    parser.add_argument("--duration", type=float, metavar="S", help="override the run length")
    parser.add_argument("--json", metavar="FILE", help="write the metrics document here")
    parser.add_argument("--csv", metavar="FILE",
                        help="write the trace here (default: beside --json, .csv)")
    parser.add_argument("--plot", metavar="FILE.png", help="write a thesis-style plot "
                        "(with --montecarlo: the stability map)")
    parser.add_argument("--compare", metavar="A,B",
                        help="run several controllers, e.g. simple,precise, on one figure")
    parser.add_argument("--list", action="store_true", help="list the catalog and exit")
    parser.add_argument("--montecarlo", type=int, metavar="N",
                        help="N runs with drawn mismatch (±spread on α β γ δ), noise seeds "
                             "and disturbance sizes")
    parser.add_argument("--spread", type=float, default=0.5,
                        help="Monte-Carlo parameter spread (default 0.5 = ±50 %%)")
    parser.add_argument("--delay-max", type=float, default=0.0, metavar="S",
                        help="Monte-Carlo: also draw a thruster delay in [0, S]")
    parser.add_argument("--map", default="alpha,gamma", metavar="X,Y",
                        help="Monte-Carlo stability-map axes, two of "
                             + ", ".join(FACTORS) + " (default alpha,gamma)")
    parser.add_argument("--hazards", type=int, metavar="N",
                        help="the hazard campaign: N seeded episodes of random faults and "
                             "conflicting commands from --seed on, judged by the world's truth "
                             "(no SCENARIO; see docs/safety.md)")
    parser.add_argument("--workers", type=int,
                        help="Monte-Carlo / hazard processes (default: cores)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")




def gains(parser: argparse.ArgumentParser) -> None:
    """Options of `fathom gains`."""
    parser.add_argument("--controller", choices=(*CONTROLLERS, "all"), default="all",
                        help="which controller to design (default: all)")
    parser.add_argument("--config", help="settings file (default: the shipped Medusa profile)")
    parser.add_argument("--json", metavar="FILE", help="also write the designs as JSON")
    parser.add_argument("--write", metavar="FILE",
                        help="write the designed gains into this config file (atomic)")




def identify(parser: argparse.ArgumentParser) -> None:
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
    man.add_argument("--wait", type=float, default=30.0, metavar="S",
                     help="wall seconds to wait for the link, the autopilot's heartbeat and "
                          "its first time_boot_ms (default 30); none: exit 1, no file")




def replay(parser: argparse.ArgumentParser) -> None:
    """Options of `fathom replay`."""
    parser.add_argument("logs", nargs="+", metavar="LOG",
                        help="the recorder's tick CSV(s), or .tlog(s) with the tick CSV beside")
    parser.add_argument("--config", help="config to replay with (new gains, limits); default: "
                                         "the shipped Medusa profile")
    parser.add_argument("--json", metavar="FILE", help="write the statistics as JSON")
    parser.add_argument("--plot", metavar="FILE.png", help="write the comparison plot")


