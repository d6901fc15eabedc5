"""Trial-log readers for identification and replay: MAVLink `.tlog` and CSV → `Trial`.

A `.tlog` (the flight recorder's, or an autopilot/ground station's) gives depth from
SCALED_PRESSURE2 / VFR_HUD / GLOBAL_POSITION_INT (per `[mavlink].depth_source`) and the
thruster command from RC_CHANNELS_OVERRIDE (throttle channel, PWM → rpm % by the configured
neutral and span; 0 = released, thrust unknown), MANUAL_CONTROL z, or SERVO_OUTPUT_RAW.
A CSV needs a header with `time_s,depth_m,rpm_pct`. The recorder's tick log
(`service/runtime/ticklog.py`) is such a CSV; there a depth sample is held over ticks, so only
changes count as samples, and rows with `active` 0 (channel released) have unknown thrust.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from config.settings import MavlinkSettings
from service.offline.trial import Trial

UINT16_MAX = 65535
TIME_NAMES = ("time_s", "t", "t_s", "time")
DEPTH_NAMES = ("depth_m", "depth", "z_meas_m", "depth_meas_m")
RPM_NAMES = ("rpm_pct", "u_pct", "rpm")


class LogError(ValueError):
    """A log that cannot give a trial, said in one line."""


@dataclass(frozen=True)
class TlogOptions:
    """How to read depth and thrust from a tlog."""

    depth_source: str = "pressure"  # pressure | vfr_hud | global_position
    thrust_source: str = "auto"  # auto | rc_override | manual_control | servo
    servo_channel: int = 3  # SERVO_OUTPUT_RAW servoN_raw for thrust_source servo
    surface_hpa: float | None = None  # None: the lowest pressure in the log is the surface
    system_id: int | None = None  # only messages from this system (None: any)


def read_csv(path: str | os.PathLike[str]) -> Trial:
    """A trial from CSV `time_s,depth_m,rpm_pct` (empty or NaN depth cells are skipped)."""
    p = Path(path)
    with p.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        names = reader.fieldnames or []
        def pick(options: tuple[str, ...]) -> str:
            """The first of `options` the header has (LogError otherwise)."""
            for n in options:
                if n in names:
                    return n
            raise LogError(f"{p}: CSV needs a column {options[0]!r} (header has "
                           f"{', '.join(names) or 'nothing'})")
        ct, cd, cu = pick(TIME_NAMES), pick(DEPTH_NAMES), pick(RPM_NAMES)
        ticklog = "active" in names  # the recorder's per-tick CSV
        t_dep: list[float] = []
        dep: list[float] = []
        t_cmd: list[float] = []
        cmd: list[float] = []
        for lineno, row in enumerate(reader, start=2):
            try:
                t = float(row[ct])
            except (TypeError, ValueError):
                raise LogError(f"{p}:{lineno}: {ct} is not a number: {row[ct]!r}") from None
            d, u = _num(row.get(cd)), _num(row.get(cu))
            if d is not None and math.isfinite(d) and not (ticklog and dep and d == dep[-1]):
                t_dep.append(t)
                dep.append(d)
            if ticklog and row.get("active", "").strip().lower() not in ("1", "true"):
                u = math.nan  # released: whoever had the thrusters, it was not us
            if u is not None:
                t_cmd.append(t)
                cmd.append(u)
    return _trial(t_dep, dep, t_cmd, cmd, f"csv {p.name}")


def _num(text: str | None) -> float | None:
    """A float from a CSV cell, None when empty or not a number."""
    if text is None or text.strip() == "":
        return None
    try:
        return float(text)
    except ValueError:
        return None


def _trial(t_dep: list[float], dep: list[float], t_cmd: list[float], cmd: list[float],
           source: str, collapse: bool = False) -> Trial:
    """Sorted, de-duplicated arrays as a `Trial` (LogError when too little)."""
    if len(t_dep) < 2:
        raise LogError(f"{source}: fewer than two depth samples")
    if collapse:  # a stream faster than its sensor repeats the last reading: changes only
        keep_d = [0] + [i for i in range(1, len(dep)) if dep[i] != dep[i - 1]]
        t_dep, dep = [t_dep[i] for i in keep_d], [dep[i] for i in keep_d]
    if not t_cmd:
        raise LogError(f"{source}: no thruster commands")
    td, d = np.array(t_dep), np.array(dep)
    tc, c = np.array(t_cmd), np.array(cmd)
    od, oc = np.argsort(td, kind="stable"), np.argsort(tc, kind="stable")
    td, d, tc, c = td[od], d[od], tc[oc], c[oc]
    keep = np.concatenate([[True], np.diff(td) > 0])
    return Trial(td[keep], d[keep], tc, c, source)


def sampled_changes(t: list[float], u: list[float]) -> tuple[list[float], list[float]]:
    """A sampled output (SERVO_OUTPUT_RAW) as the commands it shows: each change placed
    midway between the sample that shows it and the one before, where it is expected to
    have happened (a 25 Hz stream otherwise stamps every change ~20 ms late, and α moves by
    per cents per 10 ms of thrust timing)."""
    order = sorted(range(len(t)), key=lambda i: t[i])
    out_t: list[float] = []
    out_u: list[float] = []
    prev: int | None = None
    for i in order:
        if prev is None:
            out_t.append(t[i])
            out_u.append(u[i])
        elif u[i] != u[prev] and not (math.isnan(u[i]) and math.isnan(u[prev])):
            out_t.append(0.5 * (t[prev] + t[i]))
            out_u.append(u[i])
        prev = i
    return out_t, out_u


def iter_tlog(path: str | os.PathLike[str], progress: bool = False) -> Iterator[Any]:
    """Every message of a tlog, with `msg._timestamp` (s), optionally with a progress bar."""
    from protocol.mavlink.dialect import mavutil
    conn = mavutil.mavlink_connection(str(path), robust_parsing=True)
    size = max(os.path.getsize(path), 1)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=size, unit="B", unit_scale=True, desc="reading tlog", leave=False)
    try:
        count = 0
        while True:
            msg = conn.recv_msg()
            if msg is None:
                break
            count += 1
            if bar is not None and count % 2000 == 0:
                bar.update(conn.f.tell() - bar.n)
            if msg.get_type() != "BAD_DATA":
                yield msg
    finally:
        if bar is not None:
            bar.close()
        conn.close()


def pwm_to_pct(pwm: float, mav: MavlinkSettings) -> float:
    """rc_override PWM → rpm % (PWM = neutral − u·span/100; lower PWM descends)."""
    return (mav.pwm_neutral - pwm) * 100.0 / mav.pwm_span


def read_tlog(path: str | os.PathLike[str], mav: MavlinkSettings, opts: TlogOptions,
              progress: bool = False) -> Trial:
    """A trial from a tlog: depth per `opts.depth_source`, thrust per `opts.thrust_source`."""
    return read_tlogs([path], mav, opts, progress)


def read_tlogs(paths: list[str | os.PathLike[str]], mav: MavlinkSettings, opts: TlogOptions,
               progress: bool = False) -> Trial:
    """One trial from consecutive tlogs (the recorder's rotated files), times from the start."""
    name = Path(paths[0]).name + (f" (+{len(paths) - 1})" if len(paths) > 1 else "")
    path = name
    pressures: list[tuple[float, float]] = []
    t_dep: list[float] = []
    dep: list[float] = []
    cmds: dict[str, tuple[list[float], list[float]]] = {
        "rc_override": ([], []), "manual_control": ([], []), "servo": ([], [])}
    chan = f"chan{mav.throttle_channel}_raw"
    servo = f"servo{opts.servo_channel}_raw"

    def add(kind: str, t: float, u: float) -> None:
        """Record one command (rpm %, NaN: unknown)."""
        cmds[kind][0].append(t)
        cmds[kind][1].append(u if math.isnan(u) else max(-100.0, min(100.0, u)))

    def depth_sample(t: float, z: float) -> None:
        """Record one depth sample (m)."""
        t_dep.append(t)
        dep.append(z)

    handlers: dict[str, Callable[[Any, float], None]] = {}
    if opts.depth_source == "pressure":
        handlers["SCALED_PRESSURE2"] = lambda m, t: pressures.append((t, float(m.press_abs)))
    elif opts.depth_source == "vfr_hud":
        handlers["VFR_HUD"] = lambda m, t: depth_sample(t, -float(m.alt))
    elif opts.depth_source == "global_position":
        handlers["GLOBAL_POSITION_INT"] = lambda m, t: depth_sample(
            t, -float(m.relative_alt) / 1000.0)
    else:
        raise LogError(f"depth source {opts.depth_source!r}: expected pressure, vfr_hud or "
                       "global_position")

    def rc(m: Any, t: float) -> None:
        """RC_CHANNELS_OVERRIDE → command."""
        pwm = int(getattr(m, chan, UINT16_MAX))
        if pwm == UINT16_MAX:
            return  # "leave this channel alone": no new information
        add("rc_override", t, math.nan if pwm == 0 else pwm_to_pct(pwm, mav))

    handlers["RC_CHANNELS_OVERRIDE"] = rc
    handlers["MANUAL_CONTROL"] = lambda m, t: add("manual_control", t, (500.0 - m.z) / 5.0)
    handlers["SERVO_OUTPUT_RAW"] = lambda m, t: add(
        "servo", t, pwm_to_pct(float(getattr(m, servo, mav.pwm_neutral)), mav))
    for one in paths:
        for msg in iter_tlog(one, progress):
            h = handlers.get(msg.get_type())
            if h is None:
                continue
            if opts.system_id is not None and msg.get_srcSystem() != opts.system_id:
                continue
            h(msg, float(getattr(msg, "_timestamp", 0.0)))
    if opts.depth_source == "pressure":
        if not pressures:
            raise LogError(f"{path}: no SCALED_PRESSURE2 messages (try --depth-source)")
        p0 = opts.surface_hpa if opts.surface_hpa is not None else min(p for _, p in pressures)
        scale = 100.0 / (mav.water_density * mav.gravity)
        t_dep = [t for t, _ in pressures]
        dep = [(p - p0) * scale for _, p in pressures]
    kind = opts.thrust_source
    if kind == "auto":
        present = [k for k in (mav.sink, "rc_override", "manual_control") if cmds[k][0]]
        if not present:
            raise LogError(f"{path}: no RC_CHANNELS_OVERRIDE or MANUAL_CONTROL thrust "
                           "commands (try --thrust-source servo)")
        kind = present[0]
    t_cmd, cmd = cmds[kind]
    if kind == "servo":
        t_cmd, cmd = sampled_changes(t_cmd, cmd)
    trial = _trial(t_dep, dep, t_cmd, cmd, f"tlog {name} ({opts.depth_source}, {kind})",
                   collapse=True)
    t0 = min(float(trial.t[0]), float(trial.cmd_t[0]))  # times from the log's start
    return Trial(trial.t - t0, trial.depth, trial.cmd_t - t0, trial.cmd_pct, trial.source)


def read_log(path: str | os.PathLike[str] | list[str], mav: MavlinkSettings,
             opts: TlogOptions, progress: bool = False) -> Trial:
    """A trial from one or more `.tlog`s or `.csv`s (by extension; anything else is tried as
    a tlog); several files are one flight in order (rotated recordings)."""
    paths = [Path(p) for p in (path if isinstance(path, list) else [path])]
    for p in paths:
        if not p.exists():
            raise LogError(f"{p}: no such file")
    csvs = [p.suffix.lower() == ".csv" for p in paths]
    if all(csvs):
        parts = [read_csv(p) for p in paths]
        if len(parts) == 1:
            return parts[0]
        return Trial(np.concatenate([t.t for t in parts]),
                     np.concatenate([t.depth for t in parts]),
                     np.concatenate([t.cmd_t for t in parts]),
                     np.concatenate([t.cmd_pct for t in parts]),
                     f"csv {paths[0].name} (+{len(paths) - 1})")
    if any(csvs):
        raise LogError("give either tlogs or CSVs, not both")
    return read_tlogs([str(p) for p in paths], mav, opts, progress)
