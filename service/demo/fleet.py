"""`fathom demo --fleet N`: N SITL vehicles and N services in formation through a Zenoh router.

What runs: a Zenoh router in this process (the fleet's distributed engine: the vehicles and
the console never talk peer to peer), and per vehicle `auvK` a `fathom sitl` (start at the
surface, armed), a `fathom run` (the leader's reference at 90 % of the followers' limits)
whose Zenoh sessions are clients of the router through a radio relay of its own
(`radio.py`: 200 ms, 20 % of chunks resent after a timeout), and this process as its
ground station. auv1 leads in depth-precise mode; auvK follows auvK−1 one
metre deeper (a chain, formation mode 4). The leader flies depth steps; the console's view
(each vehicle, its leader, its offset error) is printed as it flies; the summary is each
follower's true offset error (the SITLs' truth) and a plot.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from config.load import load
from config.settings import TelemetrySettings
from protocol.mavlink.dialect import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_PREFLIGHT_CALIBRATION,
    MAV_FRAME_LOCAL_NED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
)
from protocol.zenoh_session import listening, session_config
from service.console.view import PanelView
from service.demo.flight import (
    AUTOPILOT_COMPONENT_ID,
    START_TIMEOUT_S,
    _start,
    _stop,
    _wait_text,
    columns,
    command,
    died,
)
from service.demo.radio import RadioModel, RadioRelay
from service.gcs.client import PymavlinkClient
from service.offline.plots import plot_fleet

OFFSET_M = 1.0  # each follower one metre below the vehicle before it
MODE_PRECISE, MODE_FORMATION = 2, 4
# (fraction of the duration, leader depth m): the leader's profile of depth steps
PROFILE = ((0.0, 2.0), (0.3, 3.0), (0.55, 2.0), (0.75, 3.5))
LEADER_FRACTION = 0.9  # the leader's reference limits, of the followers' (docs/formation.md)
JOINED_M = 0.05  # a follower's offsets are judged from when it first came this close
VIEW_PERIOD_S = 15.0


@dataclass
class Member:
    """One vehicle of the demo fleet."""

    name: str
    folder: Path
    relay: RadioRelay
    sitl: asyncio.subprocess.Process | None = None
    svc: asyncio.subprocess.Process | None = None
    gcs: PymavlinkClient | None = None
    autopilot: PymavlinkClient | None = None
    truth: Path = field(default_factory=Path)


def last_depth(truth: Path) -> float:
    """The SITL's newest true depth (the tail of its truth CSV), NaN before the first row."""
    try:
        with truth.open("rb") as fh:
            fh.seek(max(fh.seek(0, os.SEEK_END) - 2048, 0))
            lines = fh.read().decode(errors="replace").splitlines()
    except OSError:
        return math.nan
    for line in reversed(lines[1:-1] or lines[-1:]):
        with contextlib.suppress(ValueError, IndexError):
            return float(line.split(",")[1])
    return math.nan


def open_router() -> tuple[zenoh.Session, str]:
    """A zenoh router on a loopback port the OS picks, and its endpoint."""
    session = zenoh.open(session_config(TelemetrySettings(mode="router",
                                                          listen=("tcp/127.0.0.1:0",))))
    bound = [e for e in listening(session) if e.startswith("tcp/127.0.0.1:")]
    if not bound:
        session.close()  # type: ignore[no-untyped-call]
        raise RuntimeError("the zenoh router did not say which port it bound")
    return session, bound[0]


def summary(t: list[float], depths: dict[str, list[float]]) -> list[str]:
    """Each follower's true offset error from its leader, RMS and max, from when it first
    reached its offset (within JOINED_M: the dive from the surface is not formation)."""
    lines = ["| follower | leader | offset | joined at | RMS error | max error |",
             "|---|---|---|---|---|---|"]
    for lead, fol in itertools.pairwise(depths):
        err = [(tt, b - a - OFFSET_M) for tt, a, b in zip(t, depths[lead], depths[fol],
                                                          strict=True)
               if math.isfinite(a) and math.isfinite(b)]
        start = next((i for i, (_, e) in enumerate(err) if abs(e) < JOINED_M), None)
        if start is None:
            lines.append(f"| {fol} | {lead} | {OFFSET_M:g} m | never | — | — |")
            continue
        kept = [e for _, e in err[start:]]
        rms = math.sqrt(sum(e * e for e in kept) / len(kept))
        lines.append(f"| {fol} | {lead} | {OFFSET_M:g} m | {err[start][0]:.0f} s | "
                     f"{100 * rms:.1f} cm | {100 * max(abs(e) for e in kept):.1f} cm |")
    return lines


async def _member_up(m: Member, k: int, n: int, args: argparse.Namespace,
                     stack: contextlib.AsyncExitStack) -> None:
    """Start one vehicle: its SITL, its ground station, its service behind its radio."""
    config = ["--config", args.config] if args.config else []
    m.folder.mkdir(parents=True, exist_ok=True)
    for old in (m.folder / "recordings").glob("*"):
        old.unlink()
    (m.folder / "state" / "surface.json").unlink(missing_ok=True)
    m.truth = m.folder / "sitl-truth.csv"
    m.sitl = await _start(["sitl", *config, "--depth", "0", "--arm", "--failsafe-timeout", "0",
                           "--endpoint", "tcpin:127.0.0.1:0", "--truth-file", str(m.truth)],
                          m.folder / "sitl.log")
    found = await _wait_text(m.folder / "sitl.log", r"ready on tcpin:127\.0\.0\.1:(\d+)",
                             START_TIMEOUT_S, m.sitl, f"{m.name}'s fathom sitl")
    port = int(found.group(1))
    m.gcs = await stack.enter_async_context(PymavlinkClient("udpin:127.0.0.1:0",
                                                            timeout_s=START_TIMEOUT_S))
    m.autopilot = await stack.enter_async_context(PymavlinkClient(
        f"tcp:127.0.0.1:{port}", timeout_s=START_TIMEOUT_S,
        component_id=AUTOPILOT_COMPONENT_ID, heartbeat=False))
    fleet = ",".join(f'"auv{j + 1}"' for j in range(n))
    sets = [f"vehicle.name={m.name}", f"mavlink.autopilot_url=tcp:127.0.0.1:{port}",
            f"mavlink.gcs_url=udpout:127.0.0.1:{m.gcs.local_port()}",
            f"service.state_dir={m.folder / 'state'}",
            f"recorder.directory={m.folder / 'recordings'}",
            "telemetry.enabled=true", "telemetry.mode=client", "telemetry.listen=[]",
            f'telemetry.connect=["tcp/127.0.0.1:{m.relay.port}"]', "telemetry.scouting=false",
            "formation.enabled=true", f"formation.fleet=[{fleet}]", f"formation.leader={k}",
            f"formation.offset_m={OFFSET_M if k else 0.0}"]
    if k == 0:  # the leader flies at 90 % of the followers' limits: they can catch up
        ref = load(args.config).reference
        sets += [f"reference.max_speed_mps={LEADER_FRACTION * ref.max_speed_mps:.4g}",
                 f"reference.max_accel_mps2={LEADER_FRACTION * ref.max_accel_mps2:.4g}"]
    m.svc = await _start(["run", *config, *[x for s in sets for x in ("--set", s)]],
                         m.folder / "service.log")


async def _prepare(m: Member, leader: bool) -> str:
    """Zero depth at the surface, the mode, engage; what the engage answered."""
    assert m.gcs is not None and m.svc is not None and m.sitl is not None
    loop = asyncio.get_running_loop()
    deadline = loop.time() + START_TIMEOUT_S
    while not any(t.startswith("ready") for t in m.gcs.snapshot.texts):
        for proc, what, log in ((m.svc, "fathom run", "service.log"),
                                (m.sitl, "fathom sitl", "sitl.log")):
            if proc.returncode is not None:
                raise died(proc, f"{m.name}'s {what}", m.folder / log)
        if loop.time() > deadline:
            raise RuntimeError(f"{m.name}'s service did not come up (see "
                               f"{m.folder / 'service.log'})")
        await asyncio.sleep(0.1)
    await command(m.gcs, MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 1, retry=True)
    if leader:
        await command(m.gcs, MAV_CMD_DO_CHANGE_ALTITUDE, PROFILE[0][1], MAV_FRAME_LOCAL_NED)
    mode = await command(m.gcs, MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                         MODE_PRECISE if leader else MODE_FORMATION)
    if mode != 0:
        texts = m.gcs.snapshot.texts
        raise RuntimeError(f"{m.name}: mode refused: {texts[-1] if texts else '?'}")
    engaged = await command(m.gcs, MAV_CMD_COMPONENT_ARM_DISARM, 1, retry=True)
    if engaged != 0:
        texts = m.gcs.snapshot.texts
        raise RuntimeError(f"{m.name}: engage refused: {texts[-1] if texts else '?'}")
    return "engaged"


def _check(members: list[Member]) -> None:
    """A child that exited ends the demo with its reason."""
    for m in members:
        for proc, what, log in ((m.svc, "fathom run", "service.log"),
                                (m.sitl, "fathom sitl", "sitl.log")):
            if proc is not None and proc.returncode is not None:
                raise died(proc, f"{m.name}'s {what}", m.folder / log)


async def fly_fleet(args: argparse.Namespace, out: Path) -> int:
    """Start the fleet, fly the leader's profile, print the view and the summary."""
    n, duration = int(args.fleet), float(args.duration)
    loop = asyncio.get_running_loop()
    router, endpoint = await loop.run_in_executor(None, open_router)
    host, _, port = endpoint.removeprefix("tcp/").rpartition(":")
    members = [Member(f"auv{k + 1}", out / f"auv{k + 1}",
                      RadioRelay((host, int(port)), RadioModel(), seed=k)) for k in range(n)]
    samples: list[tuple[float, list[float]]] = []
    marks: list[tuple[float, str]] = []
    async with contextlib.AsyncExitStack() as stack:
        stack.push_async_callback(loop.run_in_executor, None, router.close)
        console = PanelView(load(args.config).telemetry, endpoint=endpoint)
        stack.callback(console.close)
        why = console.open()
        if why:
            print(f"  console view unavailable: {why}")
        try:
            for k, m in enumerate(members):
                await m.relay.start()
                stack.push_async_callback(m.relay.close)
                await _member_up(m, k, n, args, stack)
            print(f"fathom demo --fleet {n}: router {endpoint}; "
                  + ", ".join(f"{m.name} (radio :{m.relay.port})" for m in members)
                  + f"; flying {duration:g} s")
            for k, m in enumerate(members):
                print(f"  {m.name}: {await _prepare(m, k == 0)} "
                      + ("(depth-precise, the leader)" if k == 0 else
                         f"(formation: {OFFSET_M:g} m below {members[k - 1].name})"))
            t0 = loop.time()
            plan = list(PROFILE)
            next_view = VIEW_PERIOD_S / 2
            while (t := loop.time() - t0) < duration:
                _check(members)
                if plan and t >= plan[0][0] * duration:
                    _, z = plan.pop(0)
                    lead = members[0].gcs
                    assert lead is not None
                    r = await command(lead, MAV_CMD_DO_CHANGE_ALTITUDE, z, MAV_FRAME_LOCAL_NED)
                    marks.append((t, f"leader {z:g} m"))
                    print(f"  t {t:5.1f} s: leader depth {z:g} m ({'accepted' if r == 0 else r})")
                samples.append((t, [last_depth(m.truth) for m in members]))
                if t >= next_view and console.opened:  # (it asks for status: off the loop,
                    # which carries the radios)
                    print(await loop.run_in_executor(None, console.render, columns()))
                    next_view = t + VIEW_PERIOD_S
                await asyncio.sleep(0.5)
            for m in members:
                if m.gcs is not None:
                    await command(m.gcs, MAV_CMD_COMPONENT_ARM_DISARM, 0)
            print("  disengaged")
            if console.opened:
                await asyncio.sleep(1.0)
                print("\nthe shore console's view (fathom console, over the router):")
                print(await loop.run_in_executor(None, console.render, columns()))
        finally:
            for m in reversed(members):
                await _stop(m.svc)
                await _stop(m.sitl)
    times = [s[0] for s in samples]
    depths = {m.name: [s[1][i] for s in samples] for i, m in enumerate(members)}
    print("\ntrue offset errors (the SITLs' truth, from when each follower joined; each "
          "radio 200 ms, 20 % resent):\n")
    print("\n".join(summary(times, depths)))
    names = list(depths)
    errors = {f"{b}−{a}": [y - x - OFFSET_M for x, y in zip(depths[a], depths[b], strict=True)]
              for a, b in itertools.pairwise(names)}
    png = plot_fleet(times, depths, errors, marks,
                     Path(args.plot) if args.plot else out / "fleet.png",
                     f"fathom demo --fleet {n}: a chain in formation through a Zenoh router")
    print(f"\nplot: {png}\nlogs: {out}/auv*/service.log, sitl.log")
    return 0


def run_fleet(args: argparse.Namespace, out: Path) -> int:
    """The fleet demo's entry (after the shared checks of `fathom demo`)."""
    if not 2 <= int(args.fleet) <= 8:
        sys.stderr.write(f"fathom demo: --fleet {args.fleet}: expected 2..8 vehicles\n")
        return 2
    try:
        return asyncio.run(fly_fleet(args, out))
    except RuntimeError as exc:
        sys.stderr.write(f"fathom demo: {exc}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("fathom demo: interrupted\n")
        return 130

