"""The identification manoeuvre flown over MAVLink: `fathom identify --manoeuvre URL`.

Acts as the pilot's ground station would (the thruster sink's source id, `[mavlink].sink`), but
the manoeuvre is flown by the real control core: the autopilot link is decoded by protocol's
`AutopilotTap` into measurements, a `ControlCore` ticks at the tick rate (engaged in the
default depth mode, then `start_manoeuvre` with the excitation of `service.core.excitation`),
and its commands go out through the same thruster sink `fathom run` uses. So the envelope is
the core's governor — observer, max depth (surfacing), floor and bottom clearance, vertical
speed, and the failsafes (stale depth, a lost or disarmed autopilot). The run ends when the
core ends the manoeuvre (complete, or aborted: why is printed); Ctrl-C releases the channel
at once. Every message received and sent goes into a `.tlog` that `fathom identify` then
reads; the file is created only once the autopilot is heard (a dead URL leaves nothing). The
Fathom service must be disengaged meanwhile (it would fight for the same channel).

Times in the log and the core's clock are the autopilot's (`time_boot_ms`), so a SITL run
faster than real time (`fathom sitl --speed N`, here `--time-scale N`) still gives a trial in
vehicle seconds, and the envelope's timeouts are vehicle seconds too. A HEARTBEAT carries no
time of its own, so heartbeats go to the decoder only once a `time_boot_ms` has set the
clock: an autopilot booted long ago (ArduSub at 13.5 s) must not look 13.5 s silent.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from config.schema import ConfigError
from config.settings import Settings
from config.types import Command, Event, Measurement, Reason
from protocol.mavlink.autopilot import AutopilotDecoder, AutopilotTap, rate_requests
from protocol.mavlink.defaults import STANDARD_SURFACE_HPA
from protocol.mavlink.dialect import mavlink2
from protocol.mavlink.link import Link, open_link
from protocol.mavlink.messages import DEPTH_MESSAGES, MSG_ID, is_autopilot_heartbeat
from protocol.mavlink.sinks import make_sink
from protocol.mavlink.url import parse_url
from protocol.recorder import tlog_record
from service.core.controllers import ManoeuvreController
from service.core.excitation import ExcitationPlan, band_refusal
from service.core.modes import default_depth_mode
from service.core.tick import ControlCore, TickInputs

EPOCH0 = 1.7e9  # tlog timestamps: this Unix time is the autopilot's boot
HEARTBEAT_WAIT_S = 30.0  # wall s for the link, heartbeat, first stamp (`--wait`, arguments.py)
POLL_S = 0.05  # wall seconds between looks while waiting (a stop is seen at once)
ENGAGE_WAIT_S = 20.0  # vehicle seconds for the core to hear depth and accept the engage
RECOVERY_LIMIT_S = 60.0  # after an envelope abort, the core's recovery is flown this long
SILENCE_S = 1.0  # wall seconds without an autopilot stamp: the core's clock runs on
RELEASES = 3  # release messages sent when the core stops commanding
SETTLED_MPS = 0.05  # after an abort the core flies on while the vehicle sinks faster than this


@dataclass
class AutopilotClock:
    """The autopilot's time (s since boot): the last `time_boot_ms` received, advanced by the
    wall clock × `scale` until the next (streams come at ≥ 10 Hz, so the extrapolation is
    short and a SITL that runs slower than its nominal speed cannot drift the stamps)."""

    scale: float = 1.0
    _boot: float | None = None
    _wall: float = 0.0
    _tick_t: float = 0.0

    @property
    def known(self) -> bool:
        """A `time_boot_ms` has been received: `now()` is the autopilot's time."""
        return self._boot is not None

    def observe(self, boot_ms: int, wall: float) -> None:
        """A message stamped `boot_ms` arrived at wall time `wall`."""
        self._boot, self._wall = boot_ms / 1000.0, wall

    def now(self, wall: float) -> float:
        """Autopilot time at wall time `wall` (0 before the first stamp)."""
        if self._boot is None:
            return 0.0
        return self._boot + (wall - self._wall) * self.scale

    def tick_time(self, wall: float, lead_s: float) -> float:
        """The core's clock at wall time `wall`: at most `lead_s` past the newest stamp while
        stamps keep coming (a SITL slower than its nominal speed must not put the observer
        ahead of its samples), the full extrapolation once they stop for `SILENCE_S` of
        wall time (so the core's timeouts still fire), never going back."""
        t = self.now(wall)
        if self._boot is not None and wall - self._wall < SILENCE_S:
            t = min(t, self._boot + lead_s)
        self._tick_t = max(t, self._tick_t)
        return self._tick_t


class ManoeuvreFailed(Exception):
    """The manoeuvre could not fly and left no log to identify: one line for the operator,
    and the exit status (1: the autopilot URL is dead or silent, 130: interrupted)."""

    def __init__(self, text: str, exit_code: int = 1) -> None:
        super().__init__(text)
        self.exit_code = exit_code


class DeferredLog:
    """The run's `.tlog`: records are held in memory until `open()` (the autopilot is heard),
    then the file is created with them; a run that never heard the autopilot writes nothing."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._held: list[bytes] = []
        self._fh: Any = None

    @property
    def opened(self) -> bool:
        """The file exists (the autopilot was heard)."""
        return self._fh is not None

    def open(self) -> None:
        """Create the file and write what was held; idempotent."""
        if self._fh is None:
            self._fh = self.path.open("wb")
            self._fh.write(b"".join(self._held))
            self._held.clear()

    def write(self, record: bytes) -> None:
        """One record: to the file once open, held until then."""
        if self._fh is None:
            self._held.append(record)
        else:
            self._fh.write(record)

    def close(self) -> None:
        """Close the file if it was created."""
        if self._fh is not None:
            self._fh.close()


def unwrap_usec(usec: int, near_s: float) -> float:
    """A uint32 µs-since-boot stamp (it wraps every 71.6 min) as the seconds nearest
    `near_s`, the autopilot time the clock expects."""
    period = 2.0 ** 32 / 1e6
    t = usec / 1e6
    return t + period * round((near_s - t) / period)


class Manoeuvre:
    """One identification run on one link, flown by a `ControlCore`; `run()` flies it and
    returns why it ended."""

    def __init__(self, settings: Settings, plan: ExcitationPlan, tlog: DeferredLog,
                 surface_hpa: float, scale: float = 1.0, depth_rate_hz: float = 20.0) -> None:
        """Check the band against the envelope; nothing is sent yet."""
        s = settings.safety
        refusal = band_refusal(plan, s.max_depth_m, s.surface_margin_m)
        if refusal is not None:
            raise ConfigError(f"--band: {refusal} (safety.max_depth_m, surface_margin_m)")
        self.settings = settings
        self.plan = plan
        self.core = ControlCore(settings)
        self.controller: ManoeuvreController | None = None  # the core's, once started
        self.sink = make_sink(settings.mavlink)
        self.tlog = tlog
        self.surface_hpa = surface_hpa
        self.clock = AutopilotClock(scale)
        self.scale = scale
        self.depth_rate_hz = depth_rate_hz  # asked of the depth stream: a stream slower
        # than the sensor delays each sample by up to one stream period (timing error)
        self.decoder = AutopilotDecoder(settings.mavlink, lambda: self.surface_hpa,
                                        self._notice, self._ask_rates)
        self._msg_t = 0.0  # autopilot time of the message being decoded
        self.buffer: list[Measurement] = []  # the samples since the last tick
        self._last_value: dict[str, float] = {}
        self.tap = AutopilotTap(self.decoder, lambda: self._msg_t, self.buffer_put,
                                self._served, self._failed)
        self.link: Link | None = None
        self.stop = asyncio.Event()
        self.commands = 0
        self.active = False  # the last command sent commanded thrust (not a release)
        self.heard = False  # an autopilot HEARTBEAT arrived (before or after the clock)

    @property
    def guard_events(self) -> int:
        """Band turns of the excitation flown so far."""
        return 0 if self.controller is None else self.controller.excitation.guard_events

    # -- the link's side -----------------------------------------------------------------
    def _stamp(self, msg: Any | None = None) -> float:
        """Autopilot time of a message (its own stamp) or of now."""
        wall = time.monotonic()
        if msg is not None and msg.get_srcComponent() == \
                self.settings.mavlink.autopilot_component_id:
            boot = getattr(msg, "time_boot_ms", None)
            if isinstance(boot, int):
                self.clock.observe(boot, wall)
                return boot / 1000.0
            usec = getattr(msg, "time_usec", None)
            if msg.get_type() == "SERVO_OUTPUT_RAW" and isinstance(usec, int):
                return unwrap_usec(usec, self.clock.now(wall))
        return self.clock.now(wall)

    def on_message(self, msg: Any) -> None:
        """Stamp one received message with the autopilot's time, then decode it (the tap).
        A heartbeat before the first `time_boot_ms` is recorded but not decoded: it has no
        time on the autopilot's clock, and stamped 0 it would make the core think the
        autopilot silent since boot. Its first sight asks for the streams that bring a stamp."""
        self._msg_t = self._stamp(msg)
        if is_autopilot_heartbeat(msg, self.settings.mavlink):
            if not self.heard:
                self.heard = True
                self._ask_rates()
            if not self.clock.known:
                self._served(msg, self._msg_t)
                return
        self.tap(msg)

    def buffer_put(self, m: Measurement) -> None:
        """One decoded sample for the next tick. A stream asked faster than its sensor
        (`--depth-rate`) repeats each reading; a repeat of the last value of its kind is not
        a new sample, and fed again it would make the observer overconfident in a held
        reading (a frozen sensor still ends the run: its depth goes stale)."""
        if m.valid and self._last_value.get(m.kind) == m.value:
            return
        self._last_value[m.kind] = m.value
        self.buffer.append(m)

    def _served(self, msg: Any, t: float) -> None:
        self.tlog.write(tlog_record(EPOCH0 + t, msg.get_msgbuf()))

    def _failed(self, msg: Any, exc: BaseException) -> None:
        """A message that broke the decoder is still recorded; the core sees no sample."""
        self._served(msg, self._msg_t)
        print(f"manoeuvre: undecodable {msg.get_type()}: {exc}", file=sys.stderr, flush=True)

    def _notice(self, text: str, severity: int) -> None:
        print(f"manoeuvre: {text}", file=sys.stderr, flush=True)

    def on_sent(self, frame: bytes) -> None:
        """Record one sent frame."""
        self.tlog.write(tlog_record(EPOCH0 + self._stamp(), frame))

    def _ask_rates(self) -> None:
        """Ask the autopilot for the sensor streams the core needs (depth, attitude, the
        altimeter: the floor and clearance checks), the depth message and the thruster
        outputs (SERVO_OUTPUT_RAW, for `--thrust-source servo`) at `depth_rate_hz`."""
        link = self.link
        if link is None:
            return
        mav = self.settings.mavlink
        for msg in rate_requests(link.mav, mav):
            link.send(msg)
        interval_us = int(1e6 / self.depth_rate_hz)
        for name in (DEPTH_MESSAGES[mav.depth_source], "SERVO_OUTPUT_RAW"):
            link.send(link.mav.command_long_encode(
                mav.system_id, mav.autopilot_component_id,
                mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, MSG_ID[name], interval_us,
                0, 0, 0, 0, 0))

    # -- the run -------------------------------------------------------------------------
    async def _wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        """Wait up to `timeout_s` wall seconds for `ready()`; False on timeout or on stop
        (SIGINT/SIGTERM end every wait at once)."""
        deadline = time.monotonic() + timeout_s
        while not ready():
            if self.stop.is_set() or time.monotonic() >= deadline:
                return False
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.stop.wait(), POLL_S)
        return not self.stop.is_set()

    async def _sleep(self, autopilot_s: float) -> None:
        """Sleep `autopilot_s` of vehicle time, waking early on stop."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.stop.wait(), autopilot_s / self.scale)

    def _tick(self) -> tuple[Command, tuple[Event, ...], float]:
        """One core tick on the samples since the last; the command goes to the sink (a
        release once, when the core stops commanding)."""
        now = self.clock.tick_time(time.monotonic(), 1.0 / self.settings.mavlink.tick_hz)
        batch, self.buffer = tuple(self.buffer), []
        out = self.core.tick(TickInputs(now, batch, self.decoder.view()))
        if self.link is not None:
            if out.command.active:
                self.sink.send(self.link, out.command.rpm_pct)
                self.commands += 1
            elif self.active:
                for _ in range(RELEASES):
                    self.sink.send_release(self.link)
            self.active = out.command.active
        for ev in out.events:
            if ev.code not in ("manoeuvre", "engaged", "mode"):
                print(f"manoeuvre: core: {ev.text}", file=sys.stderr, flush=True)
        return out.command, out.events, now

    async def _hear(self, url: str, wait_s: float) -> None:
        """Wait for the link, the autopilot's heartbeat and its first `time_boot_ms`; the log
        file is created once the autopilot is heard. Raises ManoeuvreFailed if not."""
        link = self.link
        assert link is not None
        heard = await self._wait(lambda: link.connected, wait_s) and \
            await self._wait(lambda: self.heard, wait_s)
        if self.stop.is_set():
            raise ManoeuvreFailed("interrupted", 130)
        if not heard:
            raise ManoeuvreFailed(f"autopilot URL: no heartbeat from {url} within {wait_s:g} s")
        self.tlog.open()
        self._ask_rates()  # (the first heartbeat may have come before `self.link`)
        if not await self._wait(lambda: self.decoder.last_heartbeat_t is not None, wait_s) \
                and not self.stop.is_set():
            raise ManoeuvreFailed(f"autopilot URL: {url} sends heartbeats but no message "
                                  f"stamped with time_boot_ms within {wait_s:g} s (the "
                                  "autopilot's clock: ATTITUDE, the depth message)")

    async def run(self, url: str, arm: bool, progress: bool = False,
                  wait_s: float = HEARTBEAT_WAIT_S) -> str:
        """Fly the manoeuvre; returns the reason it ended ("completed" or the abort).
        Raises ManoeuvreFailed when the autopilot is never heard (or on a stop before)."""
        mav = self.settings.mavlink
        link = await open_link(url, source_system=mav.sink_system_id,
                               source_component=self.sink.source_component,
                               on_message=self.on_message)
        link.on_sent = self.on_sent
        self.link = link
        bar = None
        try:
            await self._hear(url, wait_s)
            if self.stop.is_set():
                return "interrupted"
            if not self.decoder.armed and arm:
                link.send(link.mav.command_long_encode(
                    mav.system_id, mav.autopilot_component_id,
                    mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
                await self._wait(lambda: self.decoder.armed, 5.0)
            if self.stop.is_set():
                return "interrupted"
            if not self.decoder.armed:
                return "autopilot not armed (arm it, or pass --arm)"
            refusal = await self._start()
            if refusal is not None:
                return refusal
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=int(self.plan.duration_s), unit="s", desc="manoeuvre",
                           leave=False)
            return await self._fly(bar)
        finally:
            for _ in range(RELEASES):
                self.sink.send_release(link)
            await asyncio.sleep(POLL_S)
            if bar is not None:
                bar.close()
            await link.close()

    async def _start(self) -> str | None:
        """Tick the core until it engages in the default depth mode and takes the manoeuvre
        (None), or say why it would not."""
        core = self.core
        period = 1.0 / self.settings.mavlink.tick_hz
        _, _, start = self._tick()
        refusal: str | None = core.set_mode(start, default_depth_mode(self.settings))
        while refusal is None and not self.stop.is_set():
            _, _, now = self._tick()
            refusal = core.engage(now, self.decoder.view())
            if refusal is None:
                break
            if now - start > ENGAGE_WAIT_S:
                return f"the core would not engage: {refusal}"
            refusal = None
            await self._sleep(period)
        if self.stop.is_set():
            return "interrupted"
        if refusal is None:
            refusal = core.start_manoeuvre(core.state.monitors.last_t or 0.0, self.plan)
        if refusal is not None:
            return f"the core refused the manoeuvre: {refusal}"
        self.controller = core.state.manoeuvre
        return None

    async def _fly(self, bar: Any) -> str:
        """Tick the core until it ends the manoeuvre; after an envelope abort, fly its
        recovery (surfacing, the clearance climb) before the channel is released."""
        period = 1.0 / self.settings.mavlink.tick_hz
        m = self.controller
        assert m is not None
        while not self.stop.is_set():
            command, events, now = self._tick()
            ended = [ev.text for ev in events if ev.code == "manoeuvre"
                     and ev.text.startswith("manoeuvre ") and " after " in ev.text]
            if ended:
                why = ended[-1].removeprefix("manoeuvre ").rsplit(" after ", 1)[0]
                if why == "complete":
                    return "completed"
                failsafe = [ev.text for ev in events if ev.code == "failsafe"]
                if failsafe:
                    return f"{why} ({failsafe[-1]})"
                return await self._recover(why, command)
            if bar is not None:
                bar.update(int(m.elapsed(now)) - bar.n)
            await self._sleep(period)
        return "interrupted"

    async def _recover(self, why: str, command: Command) -> str:
        """The core's envelope took over: keep ticking while it surfaces (deeper than
        max depth − surface margin), climbs off the floor (min-altitude breach) or is still
        sinking (the floor guard brakes it; released now it would coast on down)."""
        s = self.settings.safety
        period = 1.0 / self.settings.mavlink.tick_hz
        start = self.core.state.monitors.last_t or 0.0
        reasons = command.reasons
        while not self.stop.is_set() and command.active:
            est = self.core.state.observer.estimate()
            deep = est is not None and est.z > s.max_depth_m - s.surface_margin_m
            sinking = est is not None and est.w > SETTLED_MPS  # (the floor guard stops it)
            if not deep and not sinking and not reasons & Reason.MIN_ALTITUDE_BREACH:
                break
            await self._sleep(period)
            command, _, now = self._tick()
            if now - start > RECOVERY_LIMIT_S:
                break
            reasons |= command.reasons
        names = reasons & (Reason.MAX_DEPTH_BREACH | Reason.MIN_ALTITUDE_BREACH
                           | Reason.BOTTOM_CLEARANCE)
        return f"{why} ({', '.join(Reason.names(names))})" if names else why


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
    """Fly the manoeuvre the options describe; returns the tlog written. Raises
    ManoeuvreFailed (nothing written) when the autopilot was never heard."""
    plan = plan_from(args)
    if len(args.log) > 1:
        raise ConfigError("--manoeuvre records one LOG; got several")
    path = Path(args.log[0] if args.log else
                time.strftime("ident-%Y%m%d-%H%M%S.tlog", time.gmtime()))
    if not math.isfinite(args.time_scale) or args.time_scale <= 0:
        raise ConfigError(f"--time-scale: got {args.time_scale!r}; expected > 0")
    wait_s = float(args.wait)
    if not math.isfinite(wait_s) or wait_s <= 0:
        raise ConfigError(f"--wait: got {wait_s!r}; expected > 0")
    try:
        parse_url(args.manoeuvre)
    except ValueError as exc:
        raise ConfigError(f"--manoeuvre: {exc}") from None
    surface = surface_of(args)

    async def main() -> str:
        """Fly into a log created once the autopilot is heard; say how it ended."""
        log = DeferredLog(path)
        m = Manoeuvre(settings, plan, log, surface, args.time_scale, args.depth_rate)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError):
                loop.add_signal_handler(sig, m.stop.set)
        why = "interrupted"
        try:
            why = await m.run(args.manoeuvre, args.arm, progress=sys.stderr.isatty(),
                              wait_s=wait_s)
        except ManoeuvreFailed as exc:
            if exc.exit_code != 130:
                raise  # the one line is the caller's: nothing was flown, nothing written
        finally:
            log.close()
        where = f"log {path}" if log.opened else "no log written"
        print(f"manoeuvre: {why} after {m.commands} commands, {m.guard_events} band turns; "
              f"channel released; {where}", flush=True)
        if not log.opened:
            raise ManoeuvreFailed("interrupted", 130)
        return why

    asyncio.run(main())
    return str(path)
