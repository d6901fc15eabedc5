"""The demo's flight: the SITL and `fathom run` as processes, engaged and flown over MAVLink.

What runs: `fathom sitl --scenario terrain-steps --depth 0 --arm` (the thesis's smoothed-step
sea floor, noisy 5 Hz depth cell, 10 cm echo sounder, waves) on a free loopback TCP port, and
`fathom run` connected to it, with this process as its ground station (the gcs client) on a
free UDP port. The profile (times scale with the duration): zero depth at the surface
(MAV_CMD_PREFLIGHT_CALIBRATION), mode depth-precise, engage, depth 2 m, 4 m, 3 m, then
altitude 3 m above the terrain-steps floor until the end; then disengage and stop both.
The live line comes from the service's NAMED_VALUE_FLOAT (FTH_*) and the SITL's truth
(SIM_*); every 15 s (and at the end) the panel `fathom console` draws is printed. What the
vehicle says — the autopilot's and the service's status texts, the autopilot's arming — is
told line by line as it arrives (`narrate.py`), between the demo's own steps, in order.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import re
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from config.load import load
from protocol.mavlink.dialect import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_PREFLIGHT_CALIBRATION,
    MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV_FRAME_LOCAL_NED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
)
from protocol.recorder import TICKS, session_files
from service.console.view import PanelView
from service.demo.narrate import Narrator, armed
from service.gcs.client import MODES, RESULT_NAMES, NoAnswer, PymavlinkClient, VehicleAbsent

AUTOPILOT_COMPONENT_ID = 1
MODE_PRECISE = 2
LIVE_STATES = {MAV_STATE_STANDBY: "standby", MAV_STATE_ACTIVE: "ACTIVE",
               MAV_STATE_CRITICAL: "CRITICAL"}  # the live line's words
RESULTS = {k: v.lower().replace("_", " ") for k, v in RESULT_NAMES.items()}  # "denied"
# (fraction of the duration, frame, value): the default reference profile
PROFILE: tuple[tuple[float, str, float], ...] = (
    (0.0, "depth", 2.0), (0.2, "depth", 4.0), (0.4, "depth", 3.0), (0.58, "altitude", 3.0))
START_TIMEOUT_S = 60.0
CONSOLE_PERIOD_S = 15.0  # how often the console's panel is printed during the flight


@dataclass(frozen=True)
class Flown:
    """What the flight leaves for the summary: the tick log, the profile points as
    (time since the profile start, frame, target), and the profile start (wall clock)."""

    ticks: list[Path]
    points: list[tuple[float, str, float]]
    wall_start: float


def columns() -> int:
    """Terminal width for the live line."""
    return shutil.get_terminal_size((120, 20)).columns - 1


async def _start(args: list[str], log: Path) -> asyncio.subprocess.Process:
    """`python -m service ARGS`, output to `log`."""
    fh = log.open("w")
    try:
        return await asyncio.create_subprocess_exec(
            sys.executable, "-m", "service", *args, stdout=fh, stderr=asyncio.subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1", MAVLINK20="1"))
    finally:
        fh.close()


def last_error(log: Path) -> str:
    """A child's reason from its log: its last line that says error (else its last line)."""
    lines = [line.strip() for line in log.read_text(errors="replace").splitlines()
             if line.strip()] if log.exists() else []
    errors = [line for line in lines if re.search(r"error|exception", line, re.IGNORECASE)]
    return (errors or lines or ["(nothing in its log)"])[-1]


def died(proc: asyncio.subprocess.Process, name: str, log: Path) -> RuntimeError:
    """The error for a child that exited: its code and its last error line."""
    return RuntimeError(f"{name} exited with {proc.returncode}: {last_error(log)} "
                        f"(see {log})")


async def _wait_text(path: Path, pattern: str, timeout: float,
                     proc: asyncio.subprocess.Process, name: str) -> re.Match[str]:
    """The first match of `pattern` in a process's log, waited for (until `proc` exits)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while loop.time() < deadline:
        m = re.search(pattern, path.read_text(errors="replace")) if path.exists() else None
        if m:
            return m
        if proc.returncode is not None:
            raise died(proc, name, path)
        await asyncio.sleep(0.1)
    raise RuntimeError(f"{name}: nothing matching {pattern!r} after {timeout:g} s; "
                       f"last: {last_error(path)} (see {path})")


async def _stop(proc: asyncio.subprocess.Process | None, timeout: float = 10.0) -> int | None:
    """SIGTERM, then SIGKILL after `timeout`; the exit code."""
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


async def command(client: PymavlinkClient, cmd: int, *params: float, retry: bool = False,
                  timeout: float = 20.0) -> int:
    """A command to the client's component; the MAV_RESULT. With `retry`, sent again while it
    is temporarily rejected (the service is busy: a calibration, an altitude still unknown)."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while True:
        try:
            result = (await client.command(cmd, params)).result
        except NoAnswer:
            raise RuntimeError(f"no answer to command {cmd}") from None
        if not retry or result != MAV_RESULT_TEMPORARILY_REJECTED or loop.time() > deadline:
            return result
        await asyncio.sleep(0.3)


def live_line(gcs: PymavlinkClient, sitl: PymavlinkClient, t: float, duration: float) -> str:
    """One compact status line from the telemetry heard."""
    v = {**gcs.snapshot.values, **sitl.snapshot.values}
    hb = gcs.snapshot.heartbeat
    mode = MODES.get(int(hb.custom_mode), "?").removeprefix("depth-") if hb is not None \
        else "?"
    state = LIVE_STATES.get(int(hb.system_status), "?") if hb is not None else "?"

    def f(name: str, fmt: str = "5.2f") -> str:
        return format(v[name], fmt) if name in v else "  -  "

    return (f"t {t:5.1f}/{duration:.0f} s  {mode:8s} {state:8s}  ref {f('FTH_R')}  "
            f"depth {f('FTH_Z')} (true {f('SIM_Z')})  alt {f('FTH_H')} (true {f('SIM_H')})  "
            f"u {f('FTH_U', '6.1f')} %")


def _ticks_files(out: Path) -> list[Path]:
    """The tick CSVs of the last recording session (rotated files in order)."""
    files = sorted((out / "recordings").glob(f"*.{TICKS}"))
    if not files:
        raise RuntimeError(f"no tick log in {out / 'recordings'}")
    session = files[-1].name.split(".")[0]
    return session_files(out / "recordings", session, TICKS)


async def fly(args: argparse.Namespace, out: Path) -> Flown:
    """Start both processes, fly the profile, stop them; what the summary needs."""
    duration = float(args.duration)
    config = ["--config", args.config] if args.config else []
    sitl = svc = None
    tty = sys.stdout.isatty() and not args.quiet

    def say(line: str) -> None:
        """A line of its own (over the live line on a terminal)."""
        print(("\r\x1b[K" if tty else "") + line, flush=True)
    async with contextlib.AsyncExitStack() as stack:
        try:
            sitl = await _start(["sitl", *config, "--scenario", "terrain-steps", "--depth", "0",
                                 "--arm", "--endpoint", "tcpin:127.0.0.1:0",
                                 "--truth-file", str(out / "sitl-truth.csv")],
                                out / "sitl.log")
            m = await _wait_text(out / "sitl.log", r"ready on tcpin:127\.0\.0\.1:(\d+)",
                                 START_TIMEOUT_S, sitl, "fathom sitl")
            port = int(m.group(1))
            (out / "sitl-start").write_text(f"{time.time():.3f}\n")  # SITL t = 0, ±0.1 s
            # the ground station (it heartbeats: without that the service rightly reports
            # the ground station lost) on a port the OS picks, and a second client of the
            # SITL to arm it as its pilot
            gcs = await stack.enter_async_context(PymavlinkClient(
                "udpin:127.0.0.1:0", timeout_s=START_TIMEOUT_S))
            gcs_port = gcs.local_port()
            autopilot = await stack.enter_async_context(PymavlinkClient(
                f"tcp:127.0.0.1:{port}", timeout_s=START_TIMEOUT_S,
                component_id=AUTOPILOT_COMPONENT_ID, heartbeat=False))
            sets = [f"mavlink.autopilot_url=tcp:127.0.0.1:{port}",
                    f"mavlink.gcs_url=udpout:127.0.0.1:{gcs_port}",
                    f"service.state_dir={out / 'state'}",
                    f"recorder.directory={out / 'recordings'}",
                    "mavlink.telemetry_hz=5.0"]
            console = None
            if args.no_telemetry:
                sets.append("telemetry.enabled=false")
            else:  # the console listens on a loopback port the OS picks; the service joins it
                console = PanelView(load(args.config).telemetry)
                stack.callback(console.close)
                if why := console.open():
                    print(f"  console view unavailable: {why}")
                    console = None
                where = (f'telemetry.connect=["{console.endpoint}"]' if console is not None
                         else "telemetry.connect=[]")
                sets += ["telemetry.listen=[]", where,
                         "telemetry.scouting=false"]
            svc = await _start(["run", *config, *[x for s in sets for x in ("--set", s)]],
                               out / "service.log")
            loop = asyncio.get_running_loop()
            deadline = loop.time() + START_TIMEOUT_S
            while not any(t.startswith("ready") for t in gcs.snapshot.texts):
                if svc.returncode is not None:
                    raise died(svc, "fathom run", out / "service.log")
                if sitl.returncode is not None:
                    raise died(sitl, "fathom sitl", out / "sitl.log")
                if loop.time() > deadline:
                    raise RuntimeError("the service did not come up; last: "
                                       f"{last_error(out / 'service.log')} "
                                       f"(see {out / 'service.log'})")
                await asyncio.sleep(0.1)
            print(f"fathom demo: SITL on tcp:127.0.0.1:{port}, service up; "
                  f"flying {duration:g} s")
            narrator = Narrator([("autopilot", autopilot.snapshot, True),
                                 ("service", gcs.snapshot, False)], say)
            narrator.tell()
            ok = await command(gcs, MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 1, retry=True)
            narrator.tell()
            say(f"  zero depth at the surface: {RESULTS.get(ok, ok)}")
            await command(gcs, MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                          MODE_PRECISE)
            await autopilot.wait_vehicle()
            narrator.tell()
            if not armed(autopilot.snapshot.heartbeat):  # (a SITL's failsafe disarmed it)
                r = await command(autopilot, MAV_CMD_COMPONENT_ARM_DISARM, 1)
                narrator.tell()
                say(f"  arm the autopilot (as its pilot): {RESULTS.get(r, r)}")
            engaged = await command(gcs, MAV_CMD_COMPONENT_ARM_DISARM, 1, retry=True)
            narrator.tell()
            say(f"  engage: {RESULTS.get(engaged, engaged)}")
            if engaged != 0:
                texts = gcs.snapshot.texts
                raise RuntimeError(f"engage refused: {texts[-1] if texts else '?'}")
            t_start = loop.time()
            wall_start = time.time()
            points: list[tuple[float, str, float]] = []
            plan = list(PROFILE)
            next_line = 0.0
            next_view = CONSOLE_PERIOD_S / 2
            while (t := loop.time() - t_start) < duration:
                for proc, name, log in ((svc, "fathom run", out / "service.log"),
                                        (sitl, "fathom sitl", out / "sitl.log")):
                    if proc.returncode is not None:
                        raise died(proc, name, log)
                narrator.tell()
                if plan and t >= plan[0][0] * duration:
                    _, frame, value = plan.pop(0)
                    r = await command(gcs, MAV_CMD_DO_CHANGE_ALTITUDE, value,
                                      MAV_FRAME_LOCAL_NED if frame == "depth"
                                      else MAV_FRAME_GLOBAL_TERRAIN_ALT,
                                      retry=frame == "altitude")
                    points.append((time.time() - wall_start, frame, value))
                    narrator.tell()
                    say(f"  t {t:5.1f} s: {frame} {value:g} m → {RESULTS.get(r, r)}")
                if not args.quiet and t >= next_line:
                    line = live_line(gcs, autopilot, t, duration)
                    if tty:
                        print("\r\x1b[K" + line[:columns()], end="", flush=True)
                    else:
                        print(line, flush=True)
                    next_line = t + (0.5 if tty else 10.0)
                    if console is not None and t >= next_view:
                        say(console.render(columns()))
                        next_view = t + CONSOLE_PERIOD_S
                await asyncio.sleep(0.1)
            if tty:
                print()
            await command(gcs, MAV_CMD_COMPONENT_ARM_DISARM, 0)
            narrator.tell()
            print("  disengaged")
            if console is not None:
                await asyncio.sleep(1.0)
                print("\nthe shore console's view (fathom console, over Zenoh):")
                print(console.render(columns()))
            return Flown(_ticks_files(out), points, wall_start)
        except VehicleAbsent as exc:
            raise RuntimeError(str(exc)) from None
        finally:
            code = await _stop(svc)
            await _stop(sitl)
            if code not in (None, 0):
                print(f"fathom demo: the service exited with {code}; see "
                      f"{out / 'service.log'}")
