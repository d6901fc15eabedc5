"""A stand-in vehicle for the telemetry tests: the real control core on a simulated heave plant,
ticked at 10 Hz by an asyncio loop on the monotonic clock, feeding the real TelemetryPublisher.

It measures what the issue asks about the tick (lateness of each tick, cost of each `offer()`)
and writes them with the publisher's counters to `--stats FILE` when it stops (SIGTERM/SIGINT
or `--duration`). Run: python3 tests/zenoh_vehicle.py --set telemetry.listen='["tcp/…"]' …
With listen endpoints it prints `listening on ENDPOINT …` once its session is up (port 0 there
is the OS's pick, printed resolved).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import time
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from config.load import load, with_overrides
from config.types import Measurement, Mode, Setpoint
from config.vehicle import HeaveModel
from protocol.telemetry import TelemetryPublisher
from protocol.telemetry_schema import LINK_AUTOPILOT, LINK_DEPTH, LinkHealth
from service.core.tick import ControlCore, TickInputs
from service.runtime.telemetry_adapter import sample_from_record

TICK_S = 0.1


async def vehicle(args: argparse.Namespace) -> dict[str, object]:
    """Run the tick until stopped; the measurements for the stats file."""
    overrides = {k: json.loads(v) for k, v in (s.split("=", 1) for s in args.set)}
    settings = with_overrides(load(args.config), overrides)
    core = ControlCore(settings)
    core.set_mode(0.0, Mode.DEPTH_PRECISE)
    plant = HeaveModel()
    z, w, thrust = 0.5, 0.0, 0.0
    pub = None if args.no_telemetry else TelemetryPublisher(
        settings, lambda: {"health": "ok", "mode": core.mode.name.lower()})
    if pub:
        pub.start()
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    t0 = time.monotonic()
    lateness: list[float] = []
    offer_ns: list[int] = []
    tick_times: list[float] = []
    events_sent: list[tuple[int, float]] = []
    next_event = args.event_period
    told = False  # "listening on …" printed (the ports bound, as `fathom sitl` prints its own)
    k = 0
    while not stop.is_set():
        due = t0 + k * TICK_S
        delay = due - time.monotonic()
        if delay > 0:
            try:
                await asyncio.wait_for(stop.wait(), delay)
                break
            except TimeoutError:
                pass
        now = time.monotonic()
        lateness.append(now - due)
        t = now - t0
        tick_times.append(t)
        for _ in range(10):  # the plant at 100 Hz between ticks
            a = plant.acceleration(w, thrust)
            w += a * TICK_S / 10
            z += w * TICK_S / 10
        out = core.tick(TickInputs(t, (Measurement(t, "depth", z),)))
        thrust = out.command.thrust_n
        if k == 10:
            core.engage(t)
        if k % 100 == 50:
            core.set_setpoint(t, Setpoint("depth", 1.0 + (k // 100) % 2))
        if pub and not told and pub.listening:
            print(f"listening on {' '.join(pub.listening)}", flush=True)
            told = True
        if pub:
            a0 = time.perf_counter_ns()
            pub.offer(sample_from_record(out.record, LinkHealth(LINK_AUTOPILOT | LINK_DEPTH,
                                                                0.1, float("nan"))))
            for e in out.events:
                pub.event(e.t, e.code, e.text, e.severity)
            offer_ns.append(time.perf_counter_ns() - a0)
            if args.event_period and t >= next_event:
                n = pub.stats.events
                pub.event(t, "test", f"test event {n}", 6)
                events_sent.append((n, t))
                next_event += args.event_period
        k += 1
        if args.duration and t >= args.duration:
            break
    if pub:
        pub.close()
    return {"lateness_s": lateness, "tick_t": tick_times, "offer_ns": offer_ns,
            "events_sent": events_sent, "t0_mono": t0,
            "stats": asdict(pub.stats) if pub else None}


def main() -> int:
    """Parse options, run, write the stats."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--config")
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON")
    p.add_argument("--duration", type=float, default=0.0)
    p.add_argument("--event-period", type=float, default=1.0)
    p.add_argument("--no-telemetry", action="store_true")
    p.add_argument("--stats", required=True)
    args = p.parse_args()
    result = asyncio.run(vehicle(args))
    Path(args.stats).write_text(json.dumps(result))
    # the stats are written and the session closed: skip the interpreter's teardown, where a
    # zenoh runtime thread still unwinding once aborted the process ("FATAL: exception not
    # rethrown", SIGABRT) after its work was done
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    raise SystemExit(main())
