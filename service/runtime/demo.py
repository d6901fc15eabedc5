"""`fathom demo`: the main job — the SITL vehicle and the service as real processes, engaged
over MAVLink, flying the default profile with the shore console's view of it (over Zenoh) and
a live line, then a summary and a plot.

What runs: `fathom sitl --scenario terrain-steps --depth 0 --arm` (the thesis's smoothed-step
sea floor, noisy 5 Hz depth cell, 10 cm echo sounder, waves) on a free loopback TCP port, and
`fathom run` connected to it, with this process as its ground station on a free UDP port.
The profile (times scale with `--duration`, 90 s by default): zero depth at the surface
(MAV_CMD_PREFLIGHT_CALIBRATION), mode depth-precise, engage, depth 2 m, 4 m, 3 m, then
altitude 3 m above the terrain-steps floor until the end; then disengage and stop both.
The live line comes from the service's NAMED_VALUE_FLOAT (FTH_*) and the SITL's truth
(SIM_*); every 15 s (and at the end) the demo prints the panel `fathom console` draws, from a
console subscriber joined to the service's Zenoh endpoint on a free loopback port; the
summary and the PNG come from the recorder's tick CSV (`ticklog.COLUMNS`).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import math
import os
import re
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"  # before any pymavlink dialect import (LIBRARIES.md)

from config.load import load
from config.schema import ConfigError
from protocol.mavlink.link import Link, open_link
from protocol.recorder import TICKS, session_files
from service.console.model import FleetView
from service.console.render import plain, snapshot_lines
from service.console.subscriber import ConsoleSubscriber, console_config
from service.gcs.client import send_gcs_heartbeats

DEFAULT_DURATION_S = 90.0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_GLOBAL_TERRAIN_ALT = 10
CMD_ARM, CMD_MODE, CMD_ALT, CMD_CAL = 400, 176, 186, 241
RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported",
           4: "failed"}
# (fraction of the duration, frame, value): the default reference profile
PROFILE: tuple[tuple[float, str, float], ...] = (
    (0.0, "depth", 2.0), (0.2, "depth", 4.0), (0.4, "depth", 3.0), (0.58, "altitude", 3.0))
START_TIMEOUT_S = 60.0
CONSOLE_PERIOD_S = 15.0  # how often the console's panel is printed during the flight
CONSOLE_WINDOW_S = 120.0  # the console plot's time window


@dataclass
class Segment:
    """One profile point and what the vehicle made of it."""

    t0: float
    frame: str
    target: float
    t1: float = math.inf
    rows: list[dict[str, float]] = field(default_factory=list)


def free_udp_port() -> int:
    """A UDP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_tcp_port() -> int:
    """A TCP port free on 127.0.0.1 right now (for the service's Zenoh endpoint)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Ground:
    """This process as the service's ground station, plus a second client of the SITL."""

    def __init__(self) -> None:
        self.values: dict[str, float] = {}
        self.texts: list[str] = []
        self.heartbeat: Any = None
        self.acks: dict[int, asyncio.Future[int]] = {}
        self.gcs: Link | None = None
        self.sitl: Link | None = None

    def on_message(self, msg: Any) -> None:
        """Collect what the live line and the profile need."""
        kind = msg.get_type()
        if kind == "NAMED_VALUE_FLOAT":
            name = msg.name if isinstance(msg.name, str) else msg.name.decode(errors="replace")
            self.values[name.rstrip("\x00")] = float(msg.value)
        elif kind == "STATUSTEXT" and msg.get_srcComponent() == 191:
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.texts.append(text.rstrip("\x00"))
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 191:
            self.heartbeat = msg
        elif kind == "COMMAND_ACK":
            fut = self.acks.pop(int(msg.command), None)
            if fut is not None and not fut.done():
                fut.set_result(int(msg.result))

    async def command(self, link: Link, target: tuple[int, int], cmd: int,
                      *params: float, timeout: float = 10.0) -> int:
        """COMMAND_LONG, retried each second until its ACK; the MAV_RESULT."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while loop.time() < deadline:
            fut: asyncio.Future[int] = loop.create_future()
            self.acks[cmd] = fut
            link.send(link.mav.command_long_encode(target[0], target[1], cmd, 0, *p))
            with contextlib.suppress(TimeoutError):
                return await asyncio.wait_for(fut, 1.0)
        raise RuntimeError(f"no answer to command {cmd}")

    async def until_accepted(self, link: Link, target: tuple[int, int], cmd: int,
                             *params: float, timeout: float = 20.0) -> int:
        """Retry a command while it is temporarily rejected."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            result = await self.command(link, target, cmd, *params)
            if result != 1 or loop.time() > deadline:
                return result
            await asyncio.sleep(0.3)


async def _start(args: list[str], log: Path) -> asyncio.subprocess.Process:
    """`python -m service ARGS`, output to `log`."""
    fh = log.open("w")
    try:
        return await asyncio.create_subprocess_exec(
            sys.executable, "-m", "service", *args, stdout=fh, stderr=asyncio.subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1", MAVLINK20="1"))
    finally:
        fh.close()


async def _wait_text(path: Path, pattern: str, timeout: float) -> re.Match[str]:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while loop.time() < deadline:
        m = re.search(pattern, path.read_text(errors="replace")) if path.exists() else None
        if m:
            return m
        await asyncio.sleep(0.1)
    raise RuntimeError(f"{path.name}: nothing matching {pattern!r} after {timeout:g} s")


async def _stop(proc: asyncio.subprocess.Process | None, timeout: float = 10.0) -> int | None:
    if proc is None:
        return None
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
        try:
            await asyncio.wait_for(proc.wait(), timeout)
        except TimeoutError:
            proc.kill()
            await proc.wait()
    return proc.returncode


def live_line(g: Ground, t: float, duration: float) -> str:
    """One compact status line from the telemetry heard."""
    v = g.values
    hb = g.heartbeat
    mode = {0: "off", 1: "simple", 2: "precise", 3: "altitude"}.get(
        int(hb.custom_mode) if hb is not None else -1, "?")
    state = {3: "standby", 4: "ACTIVE", 5: "CRITICAL"}.get(
        int(hb.system_status) if hb is not None else -1, "?")

    def f(name: str, fmt: str = "5.2f") -> str:
        return format(v[name], fmt) if name in v else "  -  "

    return (f"t {t:5.1f}/{duration:.0f} s  {mode:8s} {state:8s}  ref {f('FTH_R')}  "
            f"depth {f('FTH_Z')} (true {f('SIM_Z')})  alt {f('FTH_H')} (true {f('SIM_H')})  "
            f"u {f('FTH_U', '6.1f')} %  | {g.texts[-1] if g.texts else ''}")


async def fly(args: argparse.Namespace, out: Path) -> tuple[Path, list[Segment], float]:
    """Run the demo; (tick CSV path, profile segments in the service's clock, t_start)."""
    duration = float(args.duration)
    config = ["--config", args.config] if args.config else []
    g = Ground()
    sitl = svc = None
    beating: asyncio.Future[None] | None = None
    tty = sys.stdout.isatty() and not args.quiet
    try:
        sitl = await _start(["sitl", *config, "--scenario", "terrain-steps", "--depth", "0",
                             "--arm", "--endpoint", "tcpin:127.0.0.1:0",
                             "--truth-file", str(out / "sitl-truth.csv")], out / "sitl.log")
        m = await _wait_text(out / "sitl.log", r"ready on tcpin:127\.0\.0\.1:(\d+)",
                             START_TIMEOUT_S)
        port = int(m.group(1))
        (out / "sitl-start").write_text(f"{time.time():.3f}\n")  # SITL t = 0, ±0.1 s
        gcs_port = free_udp_port()
        g.gcs = await open_link(f"udpin:127.0.0.1:{gcs_port}", source_system=255,
                                source_component=190, on_message=g.on_message)
        g.sitl = await open_link(f"tcp:127.0.0.1:{port}", source_system=255,
                                 source_component=190, on_message=g.on_message)
        # a ground station's heartbeat: without it the service (rightly) reports the ground
        # station lost 30 s after the last command
        beating = asyncio.ensure_future(send_gcs_heartbeats(g.gcs))
        sets = [f"mavlink.autopilot_url=tcp:127.0.0.1:{port}",
                f"mavlink.gcs_url=udpout:127.0.0.1:{gcs_port}",
                f"service.state_dir={out / 'state'}",
                f"recorder.directory={out / 'recordings'}",
                "mavlink.telemetry_hz=5.0"]
        console = None
        if args.no_telemetry:
            sets.append("telemetry.enabled=false")
        else:  # the service publishes on a private loopback endpoint the console joins
            zport = free_tcp_port()
            sets += [f'telemetry.listen=["tcp/127.0.0.1:{zport}"]', "telemetry.connect=[]",
                     "telemetry.scouting=false"]
            console = ConsoleView(args.config, f"tcp/127.0.0.1:{zport}")
        svc = await _start(["run", *config, *[x for s in sets for x in ("--set", s)]],
                           out / "service.log")
        loop = asyncio.get_running_loop()
        deadline = loop.time() + START_TIMEOUT_S
        while not any(t.startswith("ready") for t in g.texts):
            if loop.time() > deadline or svc.returncode is not None:
                raise RuntimeError("the service did not come up; see "
                                   f"{out / 'service.log'}")
            await asyncio.sleep(0.1)
        print(f"fathom demo: SITL on tcp:127.0.0.1:{port}, service up; flying {duration:g} s")
        if console is not None:
            console.open()
        us = (1, 191)
        ok = await g.until_accepted(g.gcs, us, CMD_CAL, 0, 0, 1)
        print(f"  zero depth at the surface: {RESULTS.get(ok, ok)}")
        await g.command(g.gcs, us, CMD_MODE, 1, 2)
        await g.command(g.sitl, (1, 1), CMD_ARM, 1)  # arm the autopilot (as its pilot)
        engaged = await g.until_accepted(g.gcs, us, CMD_ARM, 1)
        print(f"  engage: {RESULTS.get(engaged, engaged)}")
        if engaged != 0:
            raise RuntimeError(f"engage refused: {g.texts[-1] if g.texts else '?'}")
        t_start = loop.time()
        wall_start = time.time()
        segments: list[Segment] = []
        plan = list(PROFILE)
        next_line = 0.0
        next_view = CONSOLE_PERIOD_S / 2
        while (t := loop.time() - t_start) < duration:
            if plan and t >= plan[0][0] * duration:
                _, frame, value = plan.pop(0)
                if frame == "depth":
                    r = await g.command(g.gcs, us, CMD_ALT, value, MAV_FRAME_LOCAL_NED)
                else:
                    r = await g.until_accepted(g.gcs, us, CMD_ALT, value,
                                               MAV_FRAME_GLOBAL_TERRAIN_ALT)
                if segments:
                    segments[-1].t1 = time.time() - wall_start
                segments.append(Segment(time.time() - wall_start, frame, value))
                msg = f"  t {t:5.1f} s: {frame} {value:g} m → {RESULTS.get(r, r)}"
                print(("\r\x1b[K" if tty else "") + msg)
            if not args.quiet and t >= next_line:
                line = live_line(g, t, duration)
                if tty:
                    print("\r\x1b[K" + line[:shutil_columns()], end="", flush=True)
                else:
                    print(line, flush=True)
                next_line = t + (0.5 if tty else 10.0)
                if console is not None and t >= next_view:
                    view = console.render(shutil_columns())
                    print(("\r\x1b[K" if tty else "") + view, flush=True)
                    next_view = t + CONSOLE_PERIOD_S
            await asyncio.sleep(0.1)
        if tty:
            print()
        await g.command(g.gcs, us, CMD_ARM, 0)
        print("  disengaged")
        if console is not None:
            await asyncio.sleep(1.0)
            print("\nthe shore console's view (fathom console, over Zenoh):")
            print(console.render(shutil_columns()))
        return _ticks_file(out), segments, wall_start
    finally:
        if beating is not None:
            beating.cancel()
        code = await _stop(svc)
        await _stop(sitl)
        for link in (g.gcs, g.sitl):
            if link is not None:
                await link.close()
        if console is not None:
            console.close()
        if code not in (None, 0):
            print(f"fathom demo: the service exited with {code}; see {out / 'service.log'}")


class ConsoleView:
    """The shore console's model and rendering, subscribed to the demo's service over Zenoh."""

    def __init__(self, config: str | None, endpoint: str) -> None:
        settings = load(config)
        self.view = FleetView(window_s=CONSOLE_WINDOW_S, stale_s=2.0)
        self.sub = ConsoleSubscriber(self.view, console_config(settings.telemetry, "peer", [],
                                                               [endpoint]))
        self.opened = False

    def open(self) -> None:
        """Join the service's session (a failure only loses the view, never the demo)."""
        try:
            self.sub.open()
            self.opened = True
        except Exception as exc:
            print(f"  console view unavailable: {exc}")

    def render(self, width: int) -> str:
        """The console's panels as plain text, as `fathom console --once` prints them."""
        if not self.opened:
            return ""
        self.sub.query_status()
        snap = self.view.snapshot(time.monotonic())
        hist = {n: self.view.history(n) for n in self.view.names()}
        return plain(snapshot_lines(snap, hist, min(width, 110), 4, CONSOLE_WINDOW_S))

    def close(self) -> None:
        """Leave the session."""
        if self.opened:
            self.sub.close()


def shutil_columns() -> int:
    """Terminal width for the live line."""
    import shutil

    return shutil.get_terminal_size((120, 20)).columns - 1


def _ticks_file(out: Path) -> Path:
    files = sorted((out / "recordings").glob(f"*.{TICKS}"))
    if not files:
        raise RuntimeError(f"no tick log in {out / 'recordings'}")
    session = files[-1].name.split(".")[0]
    return session_files(out / "recordings", session, TICKS)[0]


def _num(v: str) -> float:
    try:
        return float(v)
    except ValueError:
        return math.nan


def read_ticks(path: Path, wall_start: float) -> list[dict[str, float]]:
    """The tick rows of the demo session, times relative to the profile start (s)."""
    files = session_files(path.parent, path.name.split(".")[0], TICKS)
    rows = []
    for p in files:
        with p.open() as fh:
            for r in csv.DictReader(fh):
                d = {k: _num(v) for k, v in r.items() if k not in ("frame", "reason_names",
                                                                   "events")}
                d["t"] = d["wall_time_s"] - wall_start
                d["altitude_frame"] = 1.0 if r["frame"] == "altitude" else 0.0
                rows.append(d)
    return rows


def add_truth(rows: list[dict[str, float]], out: Path, wall_start: float) -> bool:
    """Give each tick row the SITL's true depth/altitude at that moment (`true_depth_m`,
    `true_altitude_m`), from `sitl-truth.csv` (100 Hz) and the SITL's start time."""
    import bisect

    try:
        t0 = float((out / "sitl-start").read_text()) - wall_start
        with (out / "sitl-truth.csv").open() as fh:
            truth = [(float(r["t_s"]) + t0, _num(r["depth_m"]), _num(r["altitude_m"]))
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


def summarize(rows: list[dict[str, float]], segments: list[Segment],
              truth: bool = True) -> list[str]:
    """Tracking metrics per profile point, of the SITL's true depth/altitude (the service's
    measurements when there is no truth): reach time, overshoot, RMS to the filtered
    reference, steady peak-to-peak, thrust use."""
    lines = ["| step | target | reached (±10 cm) | overshoot | RMS to filtered ref | "
             "steady p-p (last 30 %) | mean |u| |",
             "|---|---|---|---|---|---|---|"]
    for seg in segments:
        key = ("true_" if truth else "") + ("altitude_m" if seg.frame == "altitude"
                                             else "depth_m")
        rs = [r for r in rows if seg.t0 <= r["t"] < seg.t1 and r["engaged"] == 1.0
              and math.isfinite(r.get(key, math.nan))]
        if not rs:
            lines.append(f"| {seg.frame} | {seg.target:g} m | no data | | | | |")
            continue
        y = [r[key] for r in rs]
        reached = next((r["t"] - seg.t0 for r in rs if abs(r[key] - seg.target) < 0.1), None)
        start = y[0]
        sign = 1.0 if seg.target >= start else -1.0
        over = max(0.0, max(sign * (v - seg.target) for v in y))
        errs = [r[key] - r["r"] for r in rs if math.isfinite(r.get("r", math.nan))]
        rms = math.sqrt(sum(e * e for e in errs) / len(errs)) if errs else math.nan
        tail = y[int(len(y) * 0.7):]
        pp = max(tail) - min(tail) if tail else math.nan
        u = sum(abs(r["rpm_pct"]) for r in rs) / len(rs)
        lines.append(f"| {seg.frame} | {seg.target:g} m | "
                     f"{'never' if reached is None else f'{reached:.1f} s'} | {over:.2f} m | "
                     f"{rms:.3f} m | {pp:.3f} m | {u:.1f} % |")
    return lines


def plot(rows: list[dict[str, float]], segments: list[Segment], path: Path) -> Path:
    """Depth (with the sea floor), altitude and thruster command on one time axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in rows if r["t"] >= -2.0]
    t = [r["t"] for r in rows]

    def col(name: str, when: Any = None) -> list[float]:
        return [r[name] if (when is None or when(r)) else math.nan for r in rows]

    fig, (ax1, ax2, ax3) = plt.subplots(3, 1, sharex=True, figsize=(11, 8),
                                        gridspec_kw={"height_ratios": [3, 2, 1.5]})
    depth_ref = col("r", lambda r: r["altitude_frame"] == 0.0)
    ax1.plot(t, col("depth_m"), ".", ms=2, color="0.6", label="depth measured")
    ax1.plot(t, col("z_est"), color="C0", label="depth estimate")
    ax1.plot(t, depth_ref, "--", color="C1", label="filtered reference")
    ax1.plot(t, col("floor_est"), color="saddlebrown", label="sea floor (estimated)")
    ax1.invert_yaxis()
    ax1.set_ylabel("depth (m, down)")
    ax1.legend(loc="center left", fontsize=8)
    alt_ref = col("r", lambda r: r["altitude_frame"] == 1.0)
    ax2.plot(t, col("altitude_m"), ".", ms=2, color="0.6", label="altitude measured")
    ax2.plot(t, col("altitude_est"), color="C2", label="altitude estimate")
    ax2.plot(t, alt_ref, "--", color="C1", label="filtered reference")
    ax2.set_ylabel("altitude (m)")
    ax2.legend(loc="upper right", fontsize=8)
    ax3.plot(t, col("rpm_pct"), color="C3", label="thruster command")
    ax3.set_ylabel("rpm %")
    ax3.set_xlabel("time since engage (s)")
    for seg in segments:
        for ax in (ax1, ax2, ax3):
            ax.axvline(seg.t0, color="0.85", lw=0.8, zorder=0)
        ax1.annotate(f" {seg.frame} {seg.target:g} m", (seg.t0, 0.93),
                     xycoords=("data", "axes fraction"), fontsize=8)
    fig.suptitle("fathom demo: SITL (terrain-steps floor) + fathom run over MAVLink")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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


def run(args: argparse.Namespace) -> int:
    """`fathom demo`: fly, summarize, plot."""
    if not (math.isfinite(args.duration) and 20.0 <= args.duration <= 3600.0):
        raise ConfigError(f"--duration: got {args.duration!r}; expected 20..3600 s")
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    for old in (out / "recordings").glob("*"):
        old.unlink()
    (out / "state" / "surface.json").unlink(missing_ok=True)
    try:
        ticks, segments, wall_start = asyncio.run(fly(args, out))
    except RuntimeError as exc:
        sys.stderr.write(f"fathom demo: {exc}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("fathom demo: interrupted\n")
        return 130
    rows = read_ticks(ticks, wall_start)
    truth = add_truth(rows, out, wall_start)
    print(f"\ntracking of the {'true (SITL)' if truth else 'measured'} depth and altitude:")
    print()
    print("\n".join(summarize(rows, segments, truth)))
    png = plot(rows, segments, Path(args.plot) if args.plot else out / "demo.png")
    print(f"\nplot: {png}\nrecordings: {out / 'recordings'} (tlog + tick CSV)\n"
          f"logs: {out / 'service.log'}, {out / 'sitl.log'}")
    return 0
