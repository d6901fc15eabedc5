"""The options of `fathom demo`, standard library only: `fathom demo --help` builds them without
importing the flight, the console view or the plots."""

from __future__ import annotations

import argparse

DEFAULT_DURATION_S = 90.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `fathom demo`."""
    parser.add_argument("--config", metavar="FILE", help="vehicle config for both the SITL "
                        "plant and the service (default: the shipped medusa profile)")
    parser.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="S",
                        help=f"profile length in seconds (default {DEFAULT_DURATION_S:g})")
    parser.add_argument("--out", default="fathom-demo", metavar="DIR",
                        help="where logs, recordings and the plot go (default ./fathom-demo; "
                        "its recordings/ are replaced by each run)")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="plot path (default DIR/demo.png)")
    parser.add_argument("--no-telemetry", action="store_true",
                        help="no Zenoh telemetry, so no console view (MAVLink live line only)")
    parser.add_argument("--quiet", action="store_true", help="no live line")
    parser.add_argument("--fleet", type=int, nargs="?", const=3, metavar="N",
                        help="fly N vehicles (default 3) in formation through a Zenoh router "
                        "instead: auv1 leads, each next one follows one metre deeper "
                        "(docs/formation.md)")
