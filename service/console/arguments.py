"""The options of `fathom console`, standard library only: `fathom console --help` builds them
without importing Zenoh or curses."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The console's options."""
    p.add_argument("--config", metavar="FILE",
                   help="Fathom config whose [telemetry] gives mode, lease, TLS and auth "
                        "(default: the shipped profile)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. tcp/192.168.2.2:7447 (repeatable; "
                        "default: [telemetry].connect of the config)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to listen on for vehicles that connect to shore")
    p.add_argument("--mode", choices=("peer", "client"),
                   help="zenoh session mode (default: the config's)")
    p.add_argument("--vehicle", default="*", help="only this vehicle (default: all)")
    p.add_argument("--once", action="store_true",
                   help="wait --wait seconds, print one snapshot and exit")
    p.add_argument("--json", action="store_true", help="with --once: the snapshot as JSON")
    p.add_argument("--wait", type=float, default=3.0, metavar="S",
                   help="with --once: how long to listen before the snapshot (default 3)")
    p.add_argument("--record", metavar="FILE", help="append everything received (JSON lines)")
    p.add_argument("--headless", action="store_true",
                   help="receive (and record) without drawing; for logging and tests")
    p.add_argument("--duration", type=float, metavar="S", help="exit after S seconds")
    p.add_argument("--window", type=float, default=180.0, metavar="S",
                   help="plot window (default 180 s)")
    p.add_argument("--stale", type=float, default=2.0, metavar="S",
                   help="mark a vehicle stale after S seconds without telemetry (default 2)")
