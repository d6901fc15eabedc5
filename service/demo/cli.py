"""`fathom demo` (INTERFACES §1): the main job on the built-in default — fly, summarize, plot.

The flight is `flight.py`; the table is `summary.py` on the recorder's tick log; the PNG is
`service.offline.plots.plot_flight`.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
from pathlib import Path

from config.load import load
from config.schema import ConfigError
from service.demo.fleet import run_fleet
from service.demo.flight import fly
from service.demo.summary import add_truth, rows_of, summarize
from service.offline.plots import plot_flight
from service.offline.replay import ReplayError, read_ticks
from service.paths import first_problem


def run(args: argparse.Namespace) -> int:
    """`fathom demo`: fly, summarize, plot."""
    if not (math.isfinite(args.duration) and 20.0 <= args.duration <= 3600.0):
        raise ConfigError(f"--duration: got {args.duration!r}; expected 20..3600 s")
    load(args.config)  # a bad config is one line and exit 2 before anything starts
    why = first_problem(outputs=(args.plot,))  # the --out folder is the demo's: made below
    if why:
        sys.stderr.write(f"fathom demo: {why}\n")
        return 2
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    if args.fleet is not None:
        return run_fleet(args, out)
    for old in (out / "recordings").glob("*"):
        old.unlink()
    (out / "state" / "surface.json").unlink(missing_ok=True)
    try:
        flown = asyncio.run(fly(args, out))
        rows = rows_of(read_ticks(flown.ticks), flown.wall_start)
    except (RuntimeError, ReplayError) as exc:
        sys.stderr.write(f"fathom demo: {exc}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("fathom demo: interrupted\n")
        return 130
    truth = add_truth(rows, out, flown.wall_start)
    print(f"\ntracking of the {'true (SITL)' if truth else 'measured'} depth and altitude:")
    print()
    print("\n".join(summarize(rows, flown.points, truth)))
    png = plot_flight(rows, [(t0, f"{frame} {target:g} m") for t0, frame, target in flown.points],
                      Path(args.plot) if args.plot else out / "demo.png",
                      "fathom demo: SITL (terrain-steps floor) + fathom run over MAVLink")
    print(f"\nplot: {png}\nrecordings: {out / 'recordings'} (tlog + tick CSV)\n"
          f"logs: {out / 'service.log'}, {out / 'sitl.log'}")
    return 0
