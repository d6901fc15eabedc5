"""The options of `fathom run`, standard library only: `fathom run --help` builds them without
importing the service it starts."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `fathom run`."""
    parser.add_argument("--config", metavar="FILE",
                        help="vehicle config TOML (default: the shipped medusa.toml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one config key, e.g. mavlink.tick_hz=20 (repeatable)")
