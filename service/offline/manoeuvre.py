"""The identification manoeuvre flown over MAVLink: `fathom identify --manoeuvre URL`.

Acts as the pilot's ground station would (the thruster sink's source id, `[mavlink].sink`):
streams the excitation of `service.core.excitation` as throttle commands at the tick rate,
inside the depth band, and records every message received and sent in a `.tlog` that
`fathom identify` then reads. The envelope is checked every tick, above the band guard:
depth deeper than `[safety].max_depth_m` climbs at full upward command until
`surface_margin_m` shallower and ends the run; stale depth (`depth_timeout_s`), a lost or
disarmed autopilot, or Ctrl-C neutral and release the channel and end the run. The Fathom
service must be disengaged meanwhile (it would fight for the same channel).

Times in the log are the autopilot's (`time_boot_ms`), so a SITL run faster than real time
(`fathom sitl --speed N`, here `--time-scale N`) still gives a trial in vehicle seconds.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from config.schema import ConfigError
from config.settings import Settings
from protocol.mavlink.dialect import mavlink2
from protocol.mavlink.link import Link, open_link
from protocol.mavlink.messages import (
    DEPTH_MESSAGES,
    MSG_ID,
    STANDARD_SURFACE_HPA,
    depth_from,
    is_armed,
    is_autopilot_heartbeat,
)
from protocol.mavlink.sinks import make_sink
from protocol.recorder import tlog_record
from service.core.excitation import Excitation, ExcitationPlan, band_refusal

EPOCH0 = 1.7e9  # tlog timestamps: this Unix time is the autopilot's boot
HEARTBEAT_WAIT_S = 30.0
SURFACING_LIMIT_S = 60.0


@dataclass
class AutopilotClock:
    """The autopilot's time (s since boot): the last `time_boot_ms` received, advanced by the
    wall clock × `scale` until the next (streams come at ≥ 10 Hz, so the extrapolation is
    short and a SITL that runs slower than its nominal speed cannot drift the stamps)."""

    scale: float = 1.0
    _boot: float | None = None
    _wall: float = 0.0

    def observe(self, boot_ms: int, wall: float) -> None:
        """A message stamped `boot_ms` arrived at wall time `wall`."""
        self._boot, self._wall = boot_ms / 1000.0, wall

    def now(self, wall: float) -> float:
        """Autopilot time at wall time `wall` (0 before the first stamp)."""
        if self._boot is None:
            return 0.0
        return self._boot + (wall - self._wall) * self.scale


def unwrap_usec(usec: int, near_s: float) -> float:
    """A uint32 µs-since-boot stamp (it wraps every 71.6 min) as the seconds nearest
    `near_s`, the autopilot time the clock expects."""
    period = 2.0 ** 32 / 1e6
    t = usec / 1e6
    return t + period * round((near_s - t) / period)


@dataclass
class ManoeuvreState:
    """What the manoeuvre knows of the vehicle."""

    armed: bool = False
    heartbeat_t: float | None = None  # autopilot time of the last heartbeat
    depth: float | None = None
    depth_t: float | None = None  # autopilot time of the last depth sample
    clock: AutopilotClock = field(default_factory=AutopilotClock)


class Manoeuvre:
    """One identification run on one link; `run()` flies it and returns why it ended."""

    def __init__(self, settings: Settings, plan: ExcitationPlan, tlog: IO[bytes],
                 surface_hpa: float, scale: float = 1.0, depth_rate_hz: float = 20.0) -> None:
        """Check the band against the envelope; nothing is sent yet."""
        s = settings.safety
        refusal = band_refusal(plan, s.max_depth_m, s.surface_margin_m)
        if refusal is not None:
            raise ConfigError(f"--band: {refusal} (safety.max_depth_m, surface_margin_m)")
        self.settings = settings
        self.plan = plan
        self.excitation = Excitation(plan)
        self.sink = make_sink(settings.mavlink)
        self.tlog = tlog
        self.surface_hpa = surface_hpa
        self.state = ManoeuvreState(clock=AutopilotClock(scale))
        self.scale = scale
        self.depth_rate_hz = depth_rate_hz  # asked of the depth stream: a stream slower
        # than the sensor delays each sample by up to one stream period (timing error)
        self.link: Link | None = None
        self.stop = asyncio.Event()
        self.commands = 0

    # -- the link's side -----------------------------------------------------------------
    def _stamp(self, msg: Any | None = None) -> float:
        """Autopilot time of a message (its own stamp) or of now."""
        wall = time.monotonic()
        if msg is not None and msg.get_srcComponent() == \
                self.settings.mavlink.autopilot_component_id:
            boot = getattr(msg, "time_boot_ms", None)
            if isinstance(boot, int):
                self.state.clock.observe(boot, wall)
                return boot / 1000.0
            usec = getattr(msg, "time_usec", None)
            if msg.get_type() == "SERVO_OUTPUT_RAW" and isinstance(usec, int):
                return unwrap_usec(usec, self.state.clock.now(wall))
        return self.state.clock.now(wall)

    def on_message(self, msg: Any) -> None:
        """Record and interpret one received message."""
        t = self._stamp(msg)
        self.tlog.write(tlog_record(EPOCH0 + t, msg.get_msgbuf()))
        mav = self.settings.mavlink
        if msg.get_srcSystem() != mav.system_id:
            return
        if is_autopilot_heartbeat(msg, mav):
            self.state.armed = is_armed(msg)
            self.state.heartbeat_t = t
            return
        z = depth_from(msg, mav, self.surface_hpa)
        if z is not None:
            self.state.depth, self.state.depth_t = z, t

    def on_sent(self, frame: bytes) -> None:
        """Record one sent frame."""
        self.tlog.write(tlog_record(EPOCH0 + self._stamp(), frame))

    # -- the run -------------------------------------------------------------------------
    def _request_rates(self, link: Link) -> None:
        """Ask the autopilot for the depth message and the thruster outputs
        (SERVO_OUTPUT_RAW, for `--thrust-source servo`) at `depth_rate_hz`."""
        mav = self.settings.mavlink
        interval_us = int(1e6 / self.depth_rate_hz)
        for name in (DEPTH_MESSAGES[mav.depth_source], "SERVO_OUTPUT_RAW"):
            link.send(link.mav.command_long_encode(
                mav.system_id, mav.autopilot_component_id,
                mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, MSG_ID[name], interval_us,
                0, 0, 0, 0, 0))

    async def _sleep(self, autopilot_s: float) -> None:
        """Sleep `autopilot_s` of vehicle time, waking early on stop."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.stop.wait(), autopilot_s / self.scale)

    async def run(self, url: str, arm: bool, progress: bool = False) -> str:
        """Fly the manoeuvre; returns the reason it ended ("completed" or the abort)."""
        mav = self.settings.mavlink
        link = await open_link(url, source_system=mav.sink_system_id,
                               source_component=self.sink.source_component,
                               on_message=self.on_message)
        link.on_sent = self.on_sent
        self.link = link
        bar = None
        try:
            if not await link.wait_connected(HEARTBEAT_WAIT_S):
                return f"no connection to {url}"
            waited = 0.0
            while self.state.heartbeat_t is None and waited < HEARTBEAT_WAIT_S:
                await asyncio.sleep(0.1)
                waited += 0.1
            if self.state.heartbeat_t is None:
                return "no autopilot heartbeat"
            self._request_rates(link)
            if not self.state.armed and arm:
                link.send(link.mav.command_long_encode(
                    mav.system_id, mav.autopilot_component_id,
                    mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
                for _ in range(100):
                    if self.state.armed:
                        break
                    await asyncio.sleep(0.05)
            if not self.state.armed:
                return "autopilot not armed (arm it, or pass --arm)"
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=int(self.plan.duration_s), unit="s", desc="manoeuvre",
                           leave=False)
            return await self._fly(link, bar)
        finally:
            for _ in range(3):
                self.sink.send_release(link)
            await asyncio.sleep(0.05)
            if bar is not None:
                bar.close()
            await link.close()

    async def _fly(self, link: Link, bar: Any) -> str:
        """The command loop: envelope first, then the excitation, until done."""
        s = self.settings.safety
        period = 1.0 / self.settings.mavlink.tick_hz
        t0 = self._stamp()
        while not self.stop.is_set():
            now = self._stamp()
            t = now - t0
            st = self.state
            if self.excitation.done(t):
                return "completed"
            if st.heartbeat_t is None or now - st.heartbeat_t > s.autopilot_timeout_s:
                return "autopilot heartbeat lost"
            if not st.armed:
                return "autopilot disarmed"
            if st.depth_t is None or now - st.depth_t > s.depth_timeout_s:
                return "depth stale"
            if st.depth is not None and st.depth > s.max_depth_m:
                return await self._surface(link)
            u = self.excitation.command(t, st.depth)
            self.sink.send(link, u)
            self.commands += 1
            if bar is not None:
                bar.update(int(t) - bar.n)
            await self._sleep(period)
        return "interrupted"

    async def _surface(self, link: Link) -> str:
        """Full upward command until `surface_margin_m` shallower than max depth."""
        s = self.settings.safety
        start = self._stamp()
        while self._stamp() - start < SURFACING_LIMIT_S and not self.stop.is_set():
            z = self.state.depth
            if z is not None and z < s.max_depth_m - s.surface_margin_m:
                break
            self.sink.send(link, -100.0)
            await self._sleep(1.0 / self.settings.mavlink.tick_hz)
        return "max depth breached: surfaced and ended"


def plan_from(args: argparse.Namespace) -> ExcitationPlan:
    """The excitation plan from `fathom identify`'s manoeuvre options."""
    try:
        return ExcitationPlan(kind=args.kind, duration_s=args.duration,
                              band_top_m=args.band[0], band_bottom_m=args.band[1],
                              level_min_pct=args.level[0], level_max_pct=args.level[1],
                              hold_min_s=args.hold[0], hold_max_s=args.hold[1], seed=args.seed)
    except ValueError as exc:
        raise ConfigError(f"manoeuvre: {exc}") from None


def surface_of(args: argparse.Namespace) -> float:
    """The surface pressure the manoeuvre converts with (hPa)."""
    return float(args.surface_hpa) if args.surface_hpa is not None else STANDARD_SURFACE_HPA


def fly(args: argparse.Namespace, settings: Settings) -> str:
    """Fly the manoeuvre the options describe; returns the tlog written."""
    plan = plan_from(args)
    if len(args.log) > 1:
        raise ConfigError("--manoeuvre records one LOG; got several")
    path = Path(args.log[0] if args.log else
                time.strftime("ident-%Y%m%d-%H%M%S.tlog", time.gmtime()))
    if not math.isfinite(args.time_scale) or args.time_scale <= 0:
        raise ConfigError(f"--time-scale: got {args.time_scale!r}; expected > 0")
    surface = surface_of(args)

    async def main() -> str:
        """Open the log, fly, report."""
        with path.open("wb") as fh:
            m = Manoeuvre(settings, plan, fh, surface, args.time_scale, args.depth_rate)
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError):
                    loop.add_signal_handler(sig, m.stop.set)
            why = await m.run(args.manoeuvre, args.arm, progress=sys.stderr.isatty())
            print(f"manoeuvre: {why} after {m.commands} commands, "
                  f"{m.excitation.guard_events} band turns; log {path}", flush=True)
            return why

    asyncio.run(main())
    return str(path)
