"""The options of `fathom sitl`, without the dialect or the world: `fathom sitl --help` builds
them without importing pymavlink or numpy."""

from __future__ import annotations

import argparse

from protocol.mavlink.defaults import STANDARD_SURFACE_HPA

DEFAULT_ENDPOINT = "tcpin:127.0.0.1:5760"  # where ArduSub's SITL listens


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `fathom sitl`."""
    parser.add_argument("--config", metavar="FILE", help="vehicle config (default: shipped "
                        "medusa profile); its vehicle model/thrusters are the plant's")
    parser.add_argument("--endpoint", default=DEFAULT_ENDPOINT, metavar="URL",
                        help=f"MAVLink endpoint (default {DEFAULT_ENDPOINT}, where ArduSub "
                        "SITL listens; udpin/udpout/tcp/tcpin/serial URLs)")
    world = parser.add_mutually_exclusive_group()
    world.add_argument("--scenario", metavar="NAME",
                       help="catalog world (`fathom sim --list` names them)")
    world.add_argument("--scenario-file", metavar="FILE",
                       help="TOML scenario (sim schema, plus [[faults]] tables)")
    parser.add_argument("--fault", action="append", default=[], metavar="SPEC",
                        help="inject a fault, KIND[:VALUE]@START[+DURATION] (repeatable; "
                        "see sim/faults.py)")
    parser.add_argument("--sensor-rate", type=float, metavar="HZ",
                        help="sample the depth cell and attitude at HZ (default: the "
                        "scenario's; streams faster than this repeat the last reading)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of sensor noise")
    parser.add_argument("--speed", type=float, default=1.0,
                        help="SITL time per wall second (1 = real time)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S s")
    parser.add_argument("--arm", action="store_true", help="start armed")
    parser.add_argument("--depth", type=float, metavar="Z0", help="start depth (m)")
    parser.add_argument("--sysid", type=int, default=None,
                        help="autopilot system id (default: config mavlink.system_id)")
    parser.add_argument("--gcs-sysid", type=int, default=255,
                        help="system id whose RC override / MANUAL_CONTROL is accepted "
                        "(SYSID_MYGCS / MAV_GCS_SYSID)")
    parser.add_argument("--failsafe-timeout", type=float, default=3.0, metavar="S",
                        help="disarm after S s without pilot input (0: never); watched while "
                        "input drives the thrusters (a release ends the watch)")
    parser.add_argument("--failsafe-strict", action="store_true",
                        help="ArduSub's rule: counted from the arming and any input, a release "
                        "too (an armed vehicle nothing drives disarms after the timeout)")
    parser.add_argument("--input-hold", type=float, default=0.5, metavar="S",
                        help="hold the last pilot input S s, then neutral")
    parser.add_argument("--joystick-gain", type=float, default=1.0,
                        help="MANUAL_CONTROL gain (ArduSub's JS_GAIN; its default 0.5 halves "
                        "the thrust of a given z)")
    parser.add_argument("--surface-hpa", type=float, default=STANDARD_SURFACE_HPA,
                        help="air pressure at the surface (hPa)")
    parser.add_argument("--truth-hz", type=float, default=5.0,
                        help="rate of the NAMED_VALUE_FLOAT SIM_* truth (0: off)")
    parser.add_argument("--truth-file", metavar="CSV", help="write the true state every step")


