"""The demo's judgement of its flight: per profile point, the offline metrics of the SITL's
true depth or altitude (the service's measurements when the truth file is missing), from the
recorder's tick log read by the one tick-log reader."""

from __future__ import annotations

import bisect
import csv
import math
from pathlib import Path

import numpy as np

from service.offline.metrics import Step, overshoot_of, settling_time_of, steady_tail
from service.offline.replay import TickRow

Row = dict[str, float]


def _nan(v: float | None) -> float:
    return math.nan if v is None else v


def rows_of(ticks: list[TickRow], wall_start: float) -> list[Row]:
    """Tick rows as named floats (NaN unknown), `t` relative to the profile start (s)."""
    return [{"t": _nan(r.wall_time) - wall_start, "engaged": float(r.engaged),
             "depth_m": _nan(r.depth), "altitude_m": _nan(r.altitude), "z_est": _nan(r.z_est),
             "altitude_est": _nan(r.altitude_est), "floor_est": _nan(r.floor_est),
             "r": _nan(r.reference), "rpm_pct": r.rpm_pct,
             "altitude_frame": 1.0 if r.frame == "altitude" else 0.0} for r in ticks]


def _cell(v: str | None) -> float:
    try:
        return float(v) if v is not None else math.nan
    except ValueError:
        return math.nan


def add_truth(rows: list[Row], out: Path, wall_start: float) -> bool:
    """Give each row the SITL's true depth/altitude at that moment (`true_depth_m`,
    `true_altitude_m`), from `sitl-truth.csv` (100 Hz) and the SITL's start time."""
    try:
        t0 = float((out / "sitl-start").read_text()) - wall_start
        with (out / "sitl-truth.csv").open() as fh:
            truth = [(float(r["t_s"]) + t0, _cell(r["depth_m"]), _cell(r["altitude_m"]))
                     for r in csv.DictReader(fh) if r.get("armed") is not None]
    except (OSError, ValueError, KeyError):
        return False
    if not truth:
        return False
    times = [x[0] for x in truth]
    for r in rows:
        i = min(bisect.bisect_left(times, r["t"]), len(truth) - 1)
        r["true_depth_m"], r["true_altitude_m"] = truth[i][1], truth[i][2]
    return True


def _fmt(v: float | None, unit: str, digits: int) -> str:
    return "never" if v is None else f"{v:.{digits}f} {unit}"


def summarize(rows: list[Row], points: list[tuple[float, str, float]],
              truth: bool = True) -> list[str]:
    """A Markdown table, one line per profile point (time, frame, target), with the metrics
    `fathom sim` uses (service/offline/metrics.py): settling time into 5 % of the step,
    overshoot, RMS to the filtered reference, steady peak-to-peak over the last 20 %, and
    the RMS thruster command, all over the engaged ticks of the point."""
    lines = ["| step | target | settled (5 %) | overshoot | RMS to filtered ref | "
             "steady p-p (last 20 %) | u rms |",
             "|---|---|---|---|---|---|---|"]
    ends = [p[0] for p in points[1:]] + [math.inf]
    for (t0, frame, target), t1 in zip(points, ends, strict=True):
        key = ("true_" if truth else "") + ("altitude_m" if frame == "altitude"
                                             else "depth_m")
        rs = [r for r in rows if t0 <= r["t"] < t1 and r["engaged"] == 1.0
              and math.isfinite(r.get(key, math.nan))]
        if not rs:
            lines.append(f"| {frame} | {target:g} m | no data | | | | |")
            continue
        t = np.array([r["t"] for r in rs])
        y = np.array([r[key] for r in rs])
        step = Step(t0, float(y[0]), target, t1)
        track = y - np.array([r.get("r", math.nan) for r in rs])
        scored = np.isfinite(track)
        rms = float(np.sqrt(np.mean(track[scored] ** 2))) if scored.any() else math.nan
        tail = track[steady_tail(t, scored)]
        pp = float(np.ptp(tail)) if tail.size else math.nan
        u = float(np.sqrt(np.mean(np.array([r["rpm_pct"] for r in rs]) ** 2)))
        lines.append(f"| {frame} | {target:g} m | {_fmt(settling_time_of(t, y, step), 's', 1)}"
                     f" | {overshoot_of(t, y, step):.2f} m | {rms:.3f} m | {pp:.3f} m | "
                     f"{u:.1f} % |")
    return lines
