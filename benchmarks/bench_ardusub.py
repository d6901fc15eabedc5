"""ArduSub's own ALT_HOLD against Fathom, on ArduSub's own vehicle (issue #16, item 9).

One real ArduSub SITL (`FATHOM_ARDUSUB`, `../shared/ardusub/run-ardusub`), one `fathom run
--config config/ardusub-sitl.toml` on its SERIAL0, a ground station on SERIAL1 reading the
truth (SIM_STATE) and the vertical servos. The same steps 1→3, 3→1, 1→5 m are flown first by
ALT_HOLD (targets streamed by SET_POSITION_TARGET_GLOBAL_INT, relative-altitude frame, in ArduSub's
own depth, whose datum is not the truth's), then by Fathom engaged in MANUAL (targets by
DO_CHANGE_ALTITUDE). Per step, from the truth, against where the step settled: 5 % settling
(service/offline/metrics.py), time to ±10 cm, overshoot (% of the step), hold σ and command σ
over the window's last 5 s (the command: servo 5 as % of throttle); and the settled depth's
error to the commanded one.
`python3 benchmarks/bench_ardusub.py [--set KEY=VALUE ...]` (extra Fathom settings).
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import numpy as np
from ardusub_rig import ALT_HOLD, MANUAL, ArduSub, Watch
from conftest import wait_for
from runtime_harness import Gcs, Proc

from protocol.mavlink.dialect import MAV_CMD_DO_CHANGE_ALTITUDE, MAV_FRAME_LOCAL_NED
from service.offline.metrics import Step, overshoot_of, settling_time_of

ROOT = Path(__file__).resolve().parent.parent
STEPS = ((1.0, 3.0), (3.0, 1.0), (1.0, 5.0))
WINDOW_S = 25.0  # each step's window
START_BAND_M = 0.2  # a step starts from within this of its start depth (datums differ)
HOLD_TAIL_S = 5.0  # hold σ and command σ over the window's last seconds


def metrics(watch: Watch, t0: float, start: float, target: float) -> dict[str, float | None]:
    """One step's figures from the truth and the servo after t0, against where the step
    settled (its last seconds' mean: ALT_HOLD's datum is not the truth's), with that
    final value's error to the commanded depth beside them."""
    with watch.lock:
        tz = [(t, z) for t, z in watch.seen.depth if t0 <= t < t0 + WINDOW_S]
        tu = [(t, (a - 1500) / 4.0) for t, a, _ in watch.seen.servos
              if t0 + WINDOW_S - HOLD_TAIL_S <= t < t0 + WINDOW_S]
    t = np.array([x[0] for x in tz])
    z = np.array([x[1] for x in tz])
    tail = z[t >= t0 + WINDOW_S - HOLD_TAIL_S]
    final = float(np.mean(tail))
    step = Step(t0, float(z[0]), final, t0 + WINDOW_S)
    inside = np.abs(z - final) <= 0.10
    return {"final_err_cm": 100.0 * (final - target),
            "settle_s": settling_time_of(t, z, step),
            "to_10cm_s": float(t[np.argmax(inside)] - t0) if inside.any() else None,
            "overshoot_pct": 100.0 * overshoot_of(t, z, step) / abs(final - float(z[0])),
            "hold_sigma_mm": 1000.0 * float(np.std(tail)),
            "cmd_sigma_pct": statistics.pstdev(u for _, u in tu) if len(tu) > 1 else None}


def near(watch: Watch, depth: float) -> bool:
    """The true depth is within START_BAND_M of `depth`."""
    return abs((watch.depth() or 0.0) - depth) < START_BAND_M


def fly(name: str, watch: Watch, go: Callable[[float], object]
        ) -> list[dict[str, float | None]]:
    """The three steps, each from a settled start; `go(depth)` commands a depth."""
    rows = []
    for start, target in STEPS:
        if not near(watch, start):
            go(start)
            wait_for(functools.partial(near, watch, start), 60.0, f"{name} at {start:g} m")
            time.sleep(5.0)
        t0 = time.monotonic()
        go(target)
        time.sleep(WINDOW_S)  # the step's window is the measurement
        rows.append(metrics(watch, t0, start, target))
    return rows


def table(results: dict[str, list[dict[str, float | None]]]) -> str:
    """The markdown table of docs/benchmarks.md."""
    def f(v: float | None, p: int = 1) -> str:
        return "—" if v is None else f"{v:.{p}f}"
    out = ["| step | who | 5 % settling s | to ±10 cm s | overshoot % | hold σ mm | "
           "command σ % | settled − target cm |", "|---|---|---|---|---|---|---|---|"]
    for k, (a, b) in enumerate(STEPS):
        for who, rows in results.items():
            r = rows[k]
            out.append(f"| {a:g}→{b:g} m | {who} | {f(r['settle_s'])} | {f(r['to_10cm_s'])} | "
                       f"{f(r['overshoot_pct'])} | {f(r['hold_sigma_mm'])} | "
                       f"{f(r['cmd_sigma_pct'])} | {f(r['final_err_cm'])} |")
    return "\n".join(out)


def main() -> int:
    """Both flights on one ArduSub, the table on stdout."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-ardusub-"))
    ardusub, gcs = ArduSub(tmp), Gcs()
    results: dict[str, list[dict[str, float | None]]] = {}
    try:
        # ALT_HOLD alone: the ground station on SERIAL0, nobody else sending (Fathom's
        # releases while not engaged would be pilot input to ALT_HOLD)
        watch = Watch(ardusub, port=ardusub.port)
        try:
            wait_for(lambda: watch.said("origin set"), 90.0, "EKF origin")
            watch.arm()
            watch.set_mode(ALT_HOLD)
            wait_for(lambda: watch.mode() == ALT_HOLD, 10.0, "ALT_HOLD")
            results["ArduSub ALT_HOLD"] = fly("ALT_HOLD", watch,
                                              lambda d: setattr(watch, "alt_hold_target", d))
        finally:
            watch.close()
        sets = [f"mavlink.autopilot_url={ardusub.url()}",
                f"mavlink.gcs_url=udpout:127.0.0.1:{gcs.port}",
                f"service.state_dir={tmp / 'st'}", "telemetry.enabled=false",
                "recorder.enabled=false", *args.set]
        service = Proc(["run", "--config", str(ROOT / "config" / "ardusub-sitl.toml"),
                        *[x for s in sets for x in ("--set", s)]], tmp / "service.log")
        watch = Watch(ardusub)  # SERIAL1, once Fathom holds SERIAL0
        try:
            watch.arm()  # MANUAL, neutral sticks until Fathom engages
            gcs.engage(timeout=60.0)
            watch.stick = None
            results["Fathom"] = fly("Fathom", watch, lambda d: gcs.command(
                MAV_CMD_DO_CHANGE_ALTITUDE, d, MAV_FRAME_LOCAL_NED))
            assert watch.mode() == MANUAL
        finally:
            watch.close()
            service.stop()
    finally:
        gcs.close()
        ardusub.stop()
    print(table(results))
    print(f"Fathom settings: config/ardusub-sitl.toml {' '.join(args.set)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
