"""`fathom replay LOG`: re-run the control core over a recorded flight and compare commands.

The recorder's tick log (`service/runtime/ticklog.py`; given directly or found beside a
`.tlog`) holds, per tick, the accepted depth and altitude, the mode, whether the controller was
engaged, the target and the command that went out. Replay feeds the same samples and the same
operator actions (mode, engage/disengage, target) to a fresh `service.core.tick.ControlCore`
built from `--config` — the very tick the service runs — and compares what it would have
commanded with what was commanded. With the flight's own config the two agree (a check of the
log and of determinism); with new gains or limits it shows what they would have done, without
a dive. It is open loop: the vehicle's recorded motion answers the recorded commands, so the
replayed observer is given the thrust that was really applied (the log's `thrust_n`), while the
replayed controller computes its own.
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from config.load import load
from config.settings import Settings
from config.types import Measurement, Mode, Setpoint
from service.core.tick import ControlCore, TickInputs
from service.offline.plots import plot_replay
from service.paths import first_problem

Vector = npt.NDArray[np.float64]


class ReplayError(ValueError):
    """A log that cannot be replayed, said in one line."""


@dataclass(frozen=True)
class TickRow:
    """What replay needs from one recorded tick."""

    t: float
    depth: float | None
    altitude: float | None
    mode: int
    engaged: bool
    active: bool
    frame: str
    target: float | None
    rpm_pct: float
    thrust_n: float  # the thrust the recorded command gave (0 when released)
    z_est: float | None
    delta_est: float | None
    # for plots and summaries of a recorded flight (`fathom demo`); replay needs none of them
    wall_time: float | None = None
    reference: float | None = None  # the filtered reference r
    altitude_est: float | None = None
    floor_est: float | None = None


def _num(text: str | None) -> float | None:
    """A finite float from a CSV cell, else None."""
    if text is None or text.strip() == "":
        return None
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _flag(text: str | None) -> bool:
    """A CSV boolean (1/true)."""
    return (text or "").strip().lower() in ("1", "true")


def tick_log_for(path: Path) -> Path:
    """The tick CSV of a recording: the path itself, or the one beside a `.tlog`."""
    if path.suffix == ".csv":
        return path
    if path.suffix == ".tlog":
        beside = path.with_suffix(".ticks.csv")
        if beside.exists():
            return beside
        raise ReplayError(f"{path}: no tick log beside it ({beside.name}); replay needs the "
                          "recorder's per-tick CSV")
    raise ReplayError(f"{path}: expected a .ticks.csv or a .tlog")


def read_ticks(paths: list[Path]) -> list[TickRow]:
    """Tick rows from one or more tick CSVs (rotated files in order): the one reader of the
    recorder's tick log, for replay and for `fathom demo`'s summary and plot."""
    rows: list[TickRow] = []
    for p in paths:
        csv_path = tick_log_for(p)
        if not csv_path.exists():
            raise ReplayError(f"{csv_path}: no such file")
        with csv_path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            need = {"time_s", "depth_m", "rpm_pct", "mode", "engaged", "active", "target"}
            missing = need - set(reader.fieldnames or [])
            if missing:
                raise ReplayError(f"{csv_path}: not a tick log (missing "
                                  f"{', '.join(sorted(missing))})")
            for r in reader:
                t = _num(r["time_s"])
                if t is None:
                    continue
                rows.append(TickRow(
                    t=t, depth=_num(r.get("depth_m")), altitude=_num(r.get("altitude_m")),
                    mode=int(_num(r.get("mode")) or 0), engaged=_flag(r.get("engaged")),
                    active=_flag(r.get("active")), frame=(r.get("frame") or "depth").strip()
                    or "depth", target=_num(r.get("target")),
                    rpm_pct=_num(r.get("rpm_pct")) or 0.0,
                    thrust_n=(_num(r.get("thrust_n")) or 0.0) if _flag(r.get("active")) else 0.0,
                    z_est=_num(r.get("z_est")),
                    delta_est=_num(r.get("delta_est")), wall_time=_num(r.get("wall_time_s")),
                    reference=_num(r.get("r")), altitude_est=_num(r.get("altitude_est")),
                    floor_est=_num(r.get("floor_est"))))
    if len(rows) < 2:
        raise ReplayError("the log holds fewer than two ticks")
    return rows


@dataclass(frozen=True)
class Replay:
    """Recorded against replayed, tick by tick."""

    t: Vector
    recorded: Vector  # rpm % sent (0 when released)
    replayed: Vector  # rpm % the core would send (0 when it would release)
    recorded_active: npt.NDArray[np.bool_]
    replayed_active: npt.NDArray[np.bool_]
    depth: Vector  # accepted depth (NaN unknown)
    z_recorded: Vector  # recorded observer depth (NaN unknown)
    z_replayed: Vector
    delta_recorded: Vector
    delta_replayed: Vector
    refusals: tuple[str, ...]  # engages the replayed core refused, with time

    def stats(self) -> dict[str, Any]:
        """rpm % difference statistics over the ticks where both commanded the thrusters."""
        both = self.recorded_active & self.replayed_active
        diff = (self.replayed - self.recorded)[both]
        out: dict[str, Any] = {
            "ticks": int(self.t.size), "ticks_compared": int(both.sum()),
            "active_mismatch_ticks": int((self.recorded_active != self.replayed_active).sum()),
            "refused_engages": list(self.refusals)}
        if diff.size:
            out.update({"rpm_diff_mean_pct": float(diff.mean()),
                        "rpm_diff_rms_pct": float(np.sqrt(np.mean(diff**2))),
                        "rpm_diff_p95_pct": float(np.percentile(np.abs(diff), 95)),
                        "rpm_diff_max_pct": float(np.abs(diff).max()),
                        "rpm_recorded_rms_pct": float(np.sqrt(np.mean(self.recorded[both]**2))),
                        "rpm_replayed_rms_pct": float(np.sqrt(np.mean(self.replayed[both]**2)))})
        zd = self.z_replayed - self.z_recorded
        zd = zd[np.isfinite(zd)]
        if zd.size:
            out["z_est_diff_rms_m"] = float(np.sqrt(np.mean(zd**2)))
        return out


@dataclass
class _Operator:
    """What replay has told the core so far: the last samples, target and engage state (a
    branch copies it with the core, so both go on from the same tick)."""

    last_depth: float | None = None
    last_alt: float | None = None
    last_target: tuple[str, float] | None = None
    was_engaged: bool = False


class _Columns:
    """The per-tick arrays of a Replay, filled as the ticks go."""

    def __init__(self, rows: list[TickRow]) -> None:
        n = len(rows)
        self.t = np.array([r.t for r in rows])
        self.rec, self.rep = np.zeros(n), np.zeros(n)
        self.rec_on, self.rep_on = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self.depth, self.z_rec = np.full(n, np.nan), np.full(n, np.nan)
        self.z_rep, self.d_rec, self.d_rep = (np.full(n, np.nan), np.full(n, np.nan),
                                              np.full(n, np.nan))
        self.refusals: list[str] = []

    def copy(self) -> _Columns:
        """An independent copy (a branch keeps the shared prefix)."""
        out = copy.copy(self)
        for name, value in vars(self).items():
            setattr(out, name, value.copy())
        return out

    def result(self) -> Replay:
        """The finished comparison."""
        return Replay(self.t, self.rec, self.rep, self.rec_on, self.rep_on, self.depth,
                      self.z_rec, self.z_rep, self.d_rec, self.d_rep, tuple(self.refusals))


def _tick(core: ControlCore, op: _Operator, r: TickRow, cols: _Columns, i: int) -> None:
    """Feed recorded tick `i` (samples and operator actions) to the core, tick it, record."""
    meas: list[Measurement] = []
    if r.depth is not None and r.depth != op.last_depth:
        meas.append(Measurement(r.t, "depth", r.depth))
        op.last_depth = r.depth
    if r.altitude is not None and r.altitude != op.last_alt:
        meas.append(Measurement(r.t, "altitude", r.altitude))
        op.last_alt = r.altitude
    if r.mode != int(core.mode) and r.mode in {int(m) for m in Mode}:
        core.set_mode(r.t, Mode(r.mode))
    if r.engaged and r.target is not None and r.frame in ("depth", "altitude"):
        target = (r.frame, r.target)
        if target != op.last_target:
            core.set_setpoint(r.t, Setpoint(r.frame, r.target))  # type: ignore[arg-type]
            op.last_target = target
    # the operator's engage or disengage happened between the last tick and this one
    if r.engaged and not op.was_engaged and not core.engaged:
        refusal = core.engage(r.t)
        if refusal is not None:
            cols.refusals.append(f"{r.t:.1f}s: {refusal}")
    elif not r.engaged and core.engaged:
        core.disengage(r.t, "as recorded")
    op.was_engaged = r.engaged
    out = core.tick(TickInputs(r.t, tuple(meas)))
    core.state.applied_thrust = r.thrust_n  # the observer predicts with what the vehicle got
    cols.rec[i], cols.rec_on[i] = (r.rpm_pct if r.active else 0.0), r.active
    cols.rep[i] = out.command.rpm_pct if out.command.active else 0.0
    cols.rep_on[i] = out.command.active
    cols.depth[i] = np.nan if r.depth is None else r.depth
    cols.z_rec[i] = np.nan if r.z_est is None else r.z_est
    cols.d_rec[i] = np.nan if r.delta_est is None else r.delta_est
    est = out.record.estimate
    if est is not None:
        cols.z_rep[i], cols.d_rep[i] = est.z, est.delta


def replay(rows: list[TickRow], settings: Settings) -> Replay:
    """Run a fresh core over the recorded ticks with the recorded operator actions."""
    core, op, cols = ControlCore(settings), _Operator(), _Columns(rows)
    for i, r in enumerate(rows):
        _tick(core, op, r, cols, i)
    return cols.result()


def branches(rows: list[TickRow], settings: Settings, at_t: float,
             variants: list[Settings]) -> list[Replay]:
    """Replay with `settings` up to (not including) the first tick at or after `at_t`, then
    fork the core there once per variant, give the fork the variant's settings when they
    differ (as a PARAM_SET in flight does) and replay the rest: what other gains or limits
    would have done from that moment on, from the same observer and controller state,
    without re-running the prefix. Each Replay covers the whole log."""
    core, op, cols = ControlCore(settings), _Operator(), _Columns(rows)
    k = 0
    while k < len(rows) and rows[k].t < at_t:
        _tick(core, op, rows[k], cols, k)
        k += 1
    out = []
    for variant in variants:
        fork, fop, fcols = core.fork(), copy.copy(op), cols.copy()
        if variant != settings:  # the same settings: the fork goes on bit-identically
            fork.apply_settings(variant)
        for i in range(k, len(rows)):
            _tick(fork, fop, rows[i], fcols, i)
        out.append(fcols.result())
    return out


def run(args: argparse.Namespace) -> int:
    """Entry point of `fathom replay`."""
    settings = load(args.config)
    try:
        why = first_problem(args.logs, (args.json, args.plot)) \
            or first_problem(tick_log_for(Path(p)) for p in args.logs)
    except ReplayError as exc:  # not a recording, or a .tlog without its tick CSV
        why = str(exc)
    if why:
        sys.stderr.write(f"fathom replay: {why}\n")
        return 2
    try:
        rows = read_ticks([Path(p) for p in args.logs])
    except (ReplayError, OSError) as exc:
        sys.stderr.write(f"fathom replay: {exc}\n")
        return 1
    result = replay(rows, settings)
    s = result.stats()
    print(f"replayed {s['ticks']} ticks ({rows[-1].t - rows[0].t:.1f} s); compared "
          f"{s['ticks_compared']} ticks where both commanded the thrusters")
    if "rpm_diff_rms_pct" in s:
        print(f"  rpm % difference: mean {s['rpm_diff_mean_pct']:+.3f}, rms "
              f"{s['rpm_diff_rms_pct']:.3f}, p95 {s['rpm_diff_p95_pct']:.3f}, max "
              f"{s['rpm_diff_max_pct']:.3f}")
        print(f"  rpm % rms: recorded {s['rpm_recorded_rms_pct']:.2f}, replayed "
              f"{s['rpm_replayed_rms_pct']:.2f}")
    if "z_est_diff_rms_m" in s:
        print(f"  observer depth difference rms {s['z_est_diff_rms_m']:.4f} m")
    print(f"  ticks where one commanded and the other released: {s['active_mismatch_ticks']}")
    for r in result.refusals:
        print(f"  replayed core refused an engage at {r}")
    if args.json:
        Path(args.json).write_text(json.dumps(s, indent=2) + "\n", encoding="utf-8")
    if args.plot:
        plot_replay(result, args.plot)
        print(f"plot: {args.plot}")
    return 0
