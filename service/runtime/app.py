"""`fathom run`: the onboard service — one asyncio loop wiring two MAVLink links to the core.

The autopilot link feeds `Inputs` (measurements buffered for the next tick, attitude, the
autopilot's heartbeat, reboot detection); a fixed-rate tick on the loop's monotonic clock
calls the pure `ControlCore.tick` and streams its command through the thruster sink while
active (released on disengage); component 191's HEARTBEAT goes out at 1 Hz on both links;
every core event becomes a STATUSTEXT, a journal record and a Zenoh event. Commands
addressed to 191 are served on both links (a ground station may sit behind the autopilot's
router); the ground-station microservices (parameters, profiles, setpoints, NAMED_VALUE_FLOAT)
serve the ground-station link.

Plugging in (for the other microservices): `runtime.on_message(type, handler)` (handler
`(msg, now) -> bool`, "*" for every message of the ground-station link),
`runtime.commands.register(command_id, handler)` and `runtime.add_tick_hook(name, fn)`
(`fn(now, TickOutput)`, after each tick, before the next sleep). A tick hook or background
task that raises is a fault: the thrusters are released, the operator is told, the core
gets `Reason.TASK_FAILED`, and engaging is refused until the operator disengages (the
acknowledgement). Message handlers that raise are logged and counted only — a malformed
ground-station message must not be able to drop the vehicle.

Shutdown (SIGINT/SIGTERM): the thrusters are released, the links closed, exit 0. SIGHUP
re-reads the config (`service.runtime.reload`): safe changes apply, the rest are refused.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import os
import signal
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"  # before any pymavlink dialect import (LIBRARIES.md)

from config.load import DEFAULT_CONFIG, digest, load, with_overrides
from config.schema import ConfigError
from config.settings import Settings
from config.types import Measurement, Reason
from protocol.mavlink import messages
from protocol.mavlink.commands import (
    MAV_CMD_PREFLIGHT_CALIBRATION,
    CommandRequest,
    CommandService,
)
from protocol.mavlink.control_port import Refusal
from protocol.mavlink.link import Link, open_link, parse_url
from protocol.mavlink.sinks import make_sink
from protocol.recorder import FlightRecorder
from service.core.profile import ProfileRunner
from service.core.rls import TickIdentifier
from service.core.safety import AutopilotView
from service.core.tick import ControlCore, TickInputs, TickOutput
from service.runtime import ticklog
from service.runtime.inputs import (
    PILOT_FAILSAFE_PARAMS,
    SURFACE_FILE,
    Inputs,
    SurfaceCalibration,
    default_state_dir,
    pilot_failsafe_problem,
)
from service.runtime.port import CorePort

log = logging.getLogger("fathom.runtime")

HEARTBEAT_PERIOD_S = 1.0
RATE_CHECK_PERIOD_S = 5.0  # how often delivered sensor rates are checked
RATE_MIN_FRACTION = 0.5  # below this share of the asked rate, the rates are asked again
RELEASE_REPEATS = 3  # release messages at tick rate once the autopilot hears us (UDP may lose one)
RELEASE_REASSERT_S = 1.0  # then the release is re-asserted this often ...
RELEASE_REASSERTS = 5  # ... this many times (bounded: see `_sink`)
SYNC_SPACING = 0.9  # tick_on_depth: a sample may trigger a tick this far into its period
SYNC_FALLBACK = 1.5  # tick_on_depth: without a sample, tick this many periods after the last
PARAM_RETRY_S = 1.0  # the autopilot's FS_PILOT_* are asked again this often ...
PARAM_ATTEMPTS = 5  # ... this many times before the operator is told they are unknown
TASK_RESTART_S = 1.0  # a failed background task is restarted after this (faults stay)
STATUSTEXT_LEN = 50
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
MAV_SEVERITY_CRITICAL, MAV_SEVERITY_WARNING, MAV_SEVERITY_NOTICE = 2, 4, 5
MAV_SEVERITY_INFO = 6

MessageHandler = Callable[[Any, float], bool | None]
TickHook = Callable[[float, TickOutput], None]


def _optional(module: str) -> Any:
    """Import an integration module that may not exist in this tree (None when absent)."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        if exc.name and module.startswith(exc.name):
            log.info("integration %s not available", module)
            return None
        raise


class Runtime:
    """The onboard service of one vehicle: links, inputs, tick, sink, recorder, plug-ins."""

    def __init__(self, settings: Settings, config_path: str | None = None,
                 overrides: dict[str, object] | None = None) -> None:
        self.config_path = config_path
        self.overrides = dict(overrides or {})  # `--set`, laid over the file on reload too
        self.persisted: dict[str, object] = {}
        gcs_services = _optional("protocol.mavlink.gcs_services")
        if gcs_services is not None:  # FTH_* parameters persisted by the GCS microservice
            settings, self.persisted, notes = gcs_services.load_parameters(settings)
            for note in notes:
                log.warning("%s", note)
        self.settings = settings
        m = settings.mavlink
        self.core = ControlCore(settings)
        self.port = CorePort(self)
        self.commands = CommandService(self.port, m.system_id, m.component_id)
        self.commands.register(MAV_CMD_PREFLIGHT_CALIBRATION, self._calibrate_command)
        self.state_dir = default_state_dir(settings.service.state_dir)
        self.calibration = SurfaceCalibration.load(self.state_dir / SURFACE_FILE)
        self.inputs = Inputs(m, self.calibration, self.say, self._autopilot_back)
        self.inputs.engaged = lambda: self.core.engaged
        self.sink = make_sink(m)
        self.profile = ProfileRunner(tolerance_m=settings.reference.profile_tolerance_m)
        self.autopilot: Link | None = None
        self.gcs: Link | None = None
        self.recorder: FlightRecorder | None = None
        self.handlers: dict[str, list[MessageHandler]] = {}
        self.tick_hooks: list[tuple[str, TickHook]] = []
        self.last: TickOutput | None = None
        self.stopping = False
        self.ready = False
        self.faults = 0  # latched runtime fault bits (TASK_FAILED) until acknowledged
        self.fault_text = ""
        self.gcs_last_heard: float | None = None
        self.rate_requests = 0
        self.rate_acks = 0
        self.ticks = 0
        self.max_late_s = 0.0
        self.handler_errors = 0
        self._release_left = RELEASE_REPEATS  # a fresh start releases what a crash left
        self._reassert_left = RELEASE_REASSERTS
        self._reassert_next = -math.inf
        self._fs_attempts = 0  # FS_PILOT_* requests since the autopilot was last (re)heard
        self._fs_done = False
        self.autopilot_failsafe: dict[str, object] = {"checked": False}
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._factories: dict[str, Callable[[], Any]] = {}
        self._stop = asyncio.Event()
        self._depth_arrived = asyncio.Event()  # tick_on_depth: a depth sample came in
        self._loop: asyncio.AbstractEventLoop | None = None
        self._depth_count_mark = (time.monotonic(), 0)
        self._reconnects_seen = 0
        self._started = time.monotonic()
        self._watchdog_next = 0.0
        notify = _optional("service.runtime.notify")
        self.notifier = notify.SystemdNotifier() if notify is not None else None
        self._watchdog_period = self._watchdog_interval()
        self.telemetry: Any = None
        self.last_measurements: tuple[Measurement, ...] = ()
        self.identifier: TickIdentifier | None = None
        self.gcs_services: Any = None
        self.guard: Any = None
        if gcs_services is not None:
            self.guard = gcs_services.signing_guard(settings)

    # -- host API for the port and the plug-ins ------------------------------------------
    def now(self) -> float:
        """The runtime's monotonic clock (the loop's), s."""
        return self._loop.time() if self._loop is not None else time.monotonic()

    def autopilot_view(self) -> AutopilotView | None:
        """The autopilot as the core sees it."""
        return self.inputs.autopilot()

    def runtime_faults(self) -> int:
        """Latched runtime faults."""
        return self.faults

    def acknowledge_faults(self) -> None:
        """Operator acknowledgement (disengage): clear latched runtime faults."""
        if self.faults:
            self.say(f"fault acknowledged: {self.fault_text}"[:STATUSTEXT_LEN],
                     MAV_SEVERITY_NOTICE, "acknowledged")
        self.faults, self.fault_text = 0, ""

    def settings_changed(self, settings: Settings) -> None:
        """New settings in force (parameters, reload)."""
        self.settings = settings
        self.profile.tolerance_m = settings.reference.profile_tolerance_m

    def on_message(self, kind: str, handler: MessageHandler) -> None:
        """Serve messages of type `kind` ("*": all) from the ground-station link."""
        self.handlers.setdefault(kind, []).append(handler)

    def add_tick_hook(self, name: str, hook: TickHook) -> None:
        """Call `hook(now, output)` after every tick (must not block; raising is a fault)."""
        self.tick_hooks.append((name, hook))

    def say(self, text: str, severity: int, code: str = "status") -> None:
        """Tell the operator: STATUSTEXT on the ground-station link, journal, Zenoh event."""
        level = logging.WARNING if severity <= MAV_SEVERITY_WARNING else logging.INFO
        log.log(level, "%s", text, extra={"event": code, "fields": {"severity": severity}})
        if self.gcs is not None:
            self._statustext(self.gcs, text, severity)
        if self.telemetry is not None:
            self.telemetry.event(self.now(), code, text, severity)
        notifier = getattr(self, "notifier", None)  # `systemctl status` shows the latest
        if notifier is not None:
            notifier.status(text)

    @staticmethod
    def _statustext(link: Link, text: str, severity: int) -> None:
        text_id = (int(time.monotonic() * 1000) % 65535) + 1  # multi-part text: same id
        for frame in messages.statustext_frames(link.mav, text, severity, text_id):
            link.send(frame)

    # -- faults ----------------------------------------------------------------------------
    def fault(self, where: str, exc: BaseException | None) -> None:
        """A task or hook raised: release the thrusters, latch TASK_FAILED, tell the operator."""
        first = not self.faults
        self.faults |= Reason.TASK_FAILED
        what = type(exc).__name__ if exc is not None else "stopped"
        repeated = self.fault_text == f"{where}: {what}"
        self.fault_text = f"{where}: {what}"
        if exc is not None and not repeated:  # a tick that raises every time logs once
            log.error("task %s failed", where, exc_info=exc,
                      extra={"event": "task_failed", "fields": {"task": where}})
        self._release_now()
        if first:
            self.say(f"FAILSAFE task {where} failed: {what}"[:STATUSTEXT_LEN],
                     MAV_SEVERITY_CRITICAL, "task_failed")

    def _release_now(self) -> None:
        if self.autopilot is not None:
            self.sink.send_release(self.autopilot)
        self._release_again()

    def _release_again(self) -> None:
        """(Re)start the release: RELEASE_REPEATS at tick rate, then RELEASE_REASSERTS at
        1 Hz, counted only while the autopilot is heard (a new command restarts it too)."""
        self._release_left, self._reassert_left = RELEASE_REPEATS, RELEASE_REASSERTS
        self._reassert_next = -math.inf

    def _autopilot_back(self) -> None:
        """The autopilot heard for the first time or again after a gap or reboot: ask for
        the rates and assert the release again (a release sent into the gap was lost)."""
        self.request_rates()
        self._release_again()
        self._fs_attempts, self._fs_done = 0, False  # a reboot may have changed them
        self.inputs.autopilot_params.clear()

    async def _pilot_failsafe_check(self) -> None:
        """Read the autopilot's FS_PILOT_INPUT / FS_PILOT_TIMEOUT (PARAM_REQUEST_READ) each
        time it is (re)heard, and say loudly when they would leave our last command on the
        thrusters after Fathom died (kill -9, power loss): nothing else would stop them.
        Warn only, never refuse to engage (docs/safety.md says why)."""
        m = self.settings.mavlink
        while True:
            await asyncio.sleep(PARAM_RETRY_S)
            link = self.autopilot
            if self._fs_done or link is None or not self._autopilot_heard(self.now()):
                continue
            params = self.inputs.autopilot_params
            missing = [n for n in PILOT_FAILSAFE_PARAMS if n not in params]
            if not missing or self._fs_attempts >= PARAM_ATTEMPTS:
                self._fs_done = True
                problem = pilot_failsafe_problem(params) if not missing else \
                    ("cannot read autopilot FS_PILOT_INPUT/TIMEOUT", MAV_SEVERITY_WARNING)
                self.autopilot_failsafe = {"checked": True, **dict(params),
                                           "problem": problem[0] if problem else None}
                if problem is not None:
                    self.say(problem[0], problem[1], "autopilot_failsafe")
                else:
                    log.info("autopilot pilot-input failsafe: %s", params,
                             extra={"event": "autopilot_failsafe", "fields": dict(params)})
                continue
            self._fs_attempts += 1
            for name in missing:
                link.send(link.mav.param_request_read_encode(
                    m.system_id, m.autopilot_component_id, name.encode(), -1))

    def _autopilot_heard(self, now: float) -> bool:
        """Whether a release sent now reaches an autopilot we hear (link up, heartbeat fresh)."""
        link, hb = self.autopilot, self.inputs.last_heartbeat_t
        return bool(link is not None and link.connected and hb is not None
                    and now - hb <= self.settings.safety.autopilot_timeout_s)

    def _spawn(self, name: str, factory: Callable[[], Any]) -> None:
        self._factories[name] = factory
        task = asyncio.get_running_loop().create_task(factory(), name=name)
        self._tasks[name] = task
        task.add_done_callback(self._task_done)

    def _task_done(self, task: asyncio.Task[None]) -> None:
        if self.stopping or task.cancelled():
            return
        name = task.get_name()
        self.fault(name, task.exception())
        loop = asyncio.get_running_loop()
        loop.call_later(TASK_RESTART_S, self._restart, name)

    def _restart(self, name: str) -> None:
        if not self.stopping:
            self._spawn(name, self._factories[name])

    # -- messages --------------------------------------------------------------------------
    def _record(self, msg: Any) -> None:
        if self.recorder is not None:
            self.recorder.message(msg.get_msgbuf())

    def _on_autopilot(self, msg: Any) -> None:
        now = self.now()
        self._record(msg)
        try:
            self.inputs.handle(msg, now)
        except Exception as exc:  # our view of the vehicle is broken: fail safe
            self.fault("autopilot inputs", exc)
            return
        kind = msg.get_type()
        if kind == self.inputs.depth_message:
            self._depth_arrived.set()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            link = self.autopilot
            assert link is not None
            send: Callable[[Any], None] = link.send
            guard = self.guard
            if guard is not None and self.commands.for_us(msg):
                # the autopilot's router forwards anyone's frames to 191: with a key, a
                # command through it must be signed like one on the ground-station link
                why = guard.verify(msg.get_msgbuf(), msg.get_srcSystem(),
                                   msg.get_srcComponent())
                if why is not None:
                    guard.refuse(why)  # counted; told by the ground-station services
                    return

                def send(reply: Any) -> None:
                    guard.send_signed(link, reply)
            self.commands.handle(msg, link.mav, send)
        elif kind == "COMMAND_ACK" and msg.command == MAV_CMD_SET_MESSAGE_INTERVAL and \
                msg.get_srcComponent() == self.settings.mavlink.autopilot_component_id:
            self.rate_acks += 1
        elif self._gcs_heartbeat(msg) and (self.guard is None or self.guard.verify(
                msg.get_msgbuf(), msg.get_srcSystem(), msg.get_srcComponent()) is None):
            self.gcs_last_heard = now  # a ground station behind the autopilot's router

    def _gcs_heartbeat(self, msg: Any) -> bool:
        """A HEARTBEAT of type GCS from `[mavlink].gcs_system_id` (any system when 0): the
        only thing that says the ground station is there — a radio's RADIO_STATUS or
        another vehicle's heartbeat does not (the caller checks the signature)."""
        if msg.get_type() != "HEARTBEAT" or msg.type != MAV_TYPE_GCS:
            return False
        want = self.settings.mavlink.gcs_system_id
        return not want or msg.get_srcSystem() == want

    def _on_gcs(self, msg: Any) -> None:
        now = self.now()
        self._record(msg)
        if self._gcs_heartbeat(msg) and (self.guard is None or msg.get_signed()):
            self.gcs_last_heard = now  # signed: the link's decoder checked key and replay
        assert self.gcs is not None
        try:
            if self.commands.handle(msg, self.gcs.mav, self.gcs.send):
                return
            for handler in self.handlers.get(msg.get_type(), []) + self.handlers.get("*", []):
                if handler(msg, now):
                    return
        except Exception:
            self.handler_errors += 1
            log.exception("handler for %s raised", msg.get_type())

    def request_rates(self) -> None:
        """Ask the autopilot for the sensor rates we need (start, reboot, slow delivery)."""
        if self.autopilot is None:
            return
        m = self.settings.mavlink
        link = self.autopilot
        for msg_id, interval_us in messages.sensor_intervals_us(m).items():
            link.send(link.mav.command_long_encode(
                m.system_id, m.autopilot_component_id, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                msg_id, interval_us, 0, 0, 0, 0, 0))
        self.rate_requests += 1
        log.info("asked the autopilot for %g Hz sensor streams", m.sensor_rate_hz,
                 extra={"event": "rates_requested", "fields": {"count": self.rate_requests}})

    def _calibrate_command(self, req: CommandRequest) -> Refusal | None:
        """MAV_CMD_PREFLIGHT_CALIBRATION param3 = 1: the current pressure is the surface."""
        others = req.params[:2] + req.params[3:]
        if req.params[2] != 1 or any(p != 0 for p in others):
            return Refusal("unsupported", "calibration: only param3=1 (surface pressure)")
        why = self.inputs.calibrate(self.now())
        return None if why is None else Refusal("temporarily_rejected", why[:STATUSTEXT_LEN])

    # -- the tick --------------------------------------------------------------------------
    def tick_once(self, now: float, late: float) -> None:
        """One control step: inputs → core → sink, recorder, events, hooks."""
        out: TickOutput | None = None
        try:
            self.last_measurements = self.inputs.take()
            out = self.core.tick(TickInputs(now, self.last_measurements,
                                            self.inputs.autopilot(),
                                            self.faults | self._gcs_fault(now), late))
        except Exception as exc:
            self.fault("tick", exc)
        if out is None:
            self._sink(None)
            return
        self.ticks += 1
        self.last = out
        self._sink(out)
        if self.recorder is not None:
            self.recorder.tick(ticklog.row(out, late))
        for event in out.events:
            self.say(event.text, event.severity, event.code)
        self._watchdog(now)
        if not self.ready:
            self._check_ready()
        for name, hook in self.tick_hooks:
            try:
                hook(now, out)
            except Exception as exc:
                self.fault(name, exc)

    def _sink(self, out: TickOutput | None) -> None:
        """The command while active; otherwise the release, as a level: a burst once the
        autopilot hears us, then 1 Hz re-assertions, restarted whenever the autopilot comes
        back (reconnect, heartbeat after a gap, reboot), so a release lost in an outage is
        sent again. Bounded, not forever: ArduSub counts every RC override (a release too)
        and MANUAL_CONTROL as pilot input, so an endless release would hold off its
        pilot-input failsafe for the real pilot (and a neutral z would fight a joystick)."""
        link = self.autopilot
        if link is None:
            return
        cmd = out.command if out is not None else None
        if cmd is not None and cmd.active and not self.faults:
            self.sink.send(link, cmd.rpm_pct)
            self._release_again()
            return
        now = self.now()
        heard = self._autopilot_heard(now)
        if self._release_left > 0 and heard:
            self._release_left -= 1
        elif self._release_left + self._reassert_left > 0 and now >= self._reassert_next:
            if heard and self._release_left == 0:
                self._reassert_left -= 1
        else:
            return
        self.sink.send_release(link)
        self._reassert_next = now + RELEASE_REASSERT_S

    def _gcs_fault(self, now: float) -> int:
        last = self.gcs_last_heard
        if last is not None and now - last > self.settings.safety.gcs_timeout_s:
            return int(Reason.GCS_LOST)
        return 0

    async def _tick_loop(self) -> None:
        """Fixed-rate ticks on the loop's monotonic clock; with `tick_on_depth`, each tick
        runs as soon as a depth sample arrives once `SYNC_SPACING` of a period has passed,
        the slot `SYNC_FALLBACK` periods after the last tick being the fallback."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.settings.mavlink.tick_hz
        sync = self.settings.mavlink.tick_on_depth
        slot = loop.time()
        last = slot
        while True:
            if sync:
                slot = last + SYNC_FALLBACK * period
                delay = last + SYNC_SPACING * period - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
                self._depth_arrived.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._depth_arrived.wait(),
                                           max(slot - loop.time(), 0.0))
            else:
                slot += period
                delay = slot - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
            now = loop.time()
            late = max(now - slot, 0.0)
            if late > period and not sync:  # missed slots: keep the phase, report lateness
                slot += math.floor(late / period) * period
            last = now
            self.max_late_s = max(self.max_late_s, late)
            self.tick_once(now, late)

    # -- periodic tasks --------------------------------------------------------------------
    def heartbeat(self) -> Any:
        """Component 191's HEARTBEAT (encoded with the ground-station link's encoder)."""
        core = self.core
        if self.faults or core.latched:
            status = MAV_STATE_CRITICAL
        elif core.engaged:
            status = MAV_STATE_ACTIVE
        else:
            status = MAV_STATE_STANDBY
        link = self.gcs or self.autopilot
        assert link is not None
        return link.mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID,
                                         MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(core.mode),
                                         status)

    async def _heartbeat_loop(self) -> None:
        while True:
            for link in (self.gcs, self.autopilot):
                if link is not None:
                    link.send(self.heartbeat())
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    async def _rate_keeper(self) -> None:
        """Ask again for rates after a reconnect, or when delivery falls far below them."""
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(1.0)
            link = self.autopilot
            if link is None:
                continue
            now = loop.time()
            if link.stats.reconnects != self._reconnects_seen:
                self._reconnects_seen = link.stats.reconnects
                self.request_rates()
                self._depth_count_mark = (now, self.inputs.stats.depth)
                continue
            t0, n0 = self._depth_count_mark
            if now - t0 < RATE_CHECK_PERIOD_S:
                continue
            n = self.inputs.stats.depth + self.inputs.stats.depth_invalid
            self._depth_count_mark = (now, n)
            hb = self.inputs.last_heartbeat_t
            expected = self.settings.mavlink.sensor_rate_hz * (now - t0)
            if hb is not None and now - hb < 2.0 and n - n0 < RATE_MIN_FRACTION * expected:
                log.info("depth at %.1f Hz, asked %.1f Hz", (n - n0) / (now - t0),
                         self.settings.mavlink.sensor_rate_hz)
                self.request_rates()

    # -- systemd ---------------------------------------------------------------------------
    def _watchdog_interval(self) -> float | None:
        if self.notifier is None or not self.notifier.enabled:
            return None
        interval = self.notifier.watchdog_interval_s()
        return None if interval is None else max(interval / 4.0, 0.05)

    def _watchdog(self, now: float) -> None:
        """WATCHDOG=1 from the tick itself: a stalled tick is a restart, not a silent hang."""
        if self._watchdog_period is not None and now >= self._watchdog_next:
            self._watchdog_next = now + self._watchdog_period
            assert self.notifier is not None
            self.notifier.watchdog()

    def _check_ready(self) -> None:
        """READY=1 once both links are up and the first depth sample arrived."""
        if self.autopilot is None or self.gcs is None or not self.autopilot.connected:
            return
        if self.inputs.last_depth_t is None:
            return
        self.ready = True
        cal = self.calibration
        text = (f"ready: surface {cal.hpa:.1f} hPa ({cal.source})" if cal.calibrated else
                "ready: depth uncalibrated (standard atmosphere)")
        self.say(text[:STATUSTEXT_LEN], MAV_SEVERITY_INFO if cal.calibrated
                 else MAV_SEVERITY_WARNING, "ready")
        if self.notifier is not None:
            self.notifier.ready(text)

    async def reload(self) -> None:
        """SIGHUP: re-read the config; safe changes apply, the rest are refused (logged)."""
        reload_mod = _optional("service.runtime.reload")
        if reload_mod is None:
            self.say("reload not supported in this build", MAV_SEVERITY_WARNING, "reload")
            return
        if self.notifier is not None:
            self.notifier.reloading()
        try:
            new = load(self.config_path)
            if self.overrides:
                new = with_overrides(new, self.overrides)
            gcs_services = _optional("protocol.mavlink.gcs_services")
            if gcs_services is not None:
                new, _, _ = gcs_services.load_parameters(new)
            planned, refused = reload_mod.plan_reload(self.settings, new)
        except ConfigError as exc:
            self.say(f"reload refused: {exc}"[:STATUSTEXT_LEN], MAV_SEVERITY_WARNING, "reload")
            log.warning("reload refused: %s", exc)
        else:
            changed = reload_mod.applied(self.settings, planned)
            self.port.apply_settings(planned)
            journal = _optional("service.runtime.journal")
            if journal is not None:
                journal.set_level(planned.service.log_level)
            for line in changed:
                log.info("reload: applied %s", line, extra={"event": "reload_applied"})
            for line in refused:
                log.warning("reload: %s", line, extra={"event": "reload_refused"})
            self.say(f"reloaded: {len(changed)} applied, {len(refused)} refused",
                     MAV_SEVERITY_NOTICE, "reload")
        if self.notifier is not None:
            self.notifier.ready()

    # -- status for Zenoh --------------------------------------------------------------------
    def status(self) -> dict[str, object]:
        """Counters and health for the status queryable."""
        out: dict[str, object] = {
            "uptime_s": round(time.monotonic() - self._started, 1),
            "config_digest": digest(self.settings), "engaged": self.core.engaged,
            "mode": int(self.core.mode), "faults": Reason.names(self.faults),
            "ticks": self.ticks, "max_late_s": round(self.max_late_s, 4),
            "surface_hpa": self.calibration.hpa, "calibrated": self.calibration.calibrated,
            "rate_requests": self.rate_requests, "inputs": dict(self.inputs.stats.__dict__),
            "commands": dict(self.commands.counts), "handler_errors": self.handler_errors,
            "autopilot_failsafe": dict(self.autopilot_failsafe),
        }
        for name, link in (("autopilot", self.autopilot), ("gcs", self.gcs)):
            if link is not None:
                out[f"link_{name}"] = link.stats.as_dict()
        if self.recorder is not None:
            out["recorder"] = dict(self.recorder.stats.__dict__)
        if self.gcs_services is not None:
            out["gcs"] = self.gcs_services.counters()
        if self.identifier is not None:
            out["identification"] = self.identifier.status()
        return out

    # -- integrations ------------------------------------------------------------------------
    def _install_recorder(self) -> None:
        r = self.settings.recorder
        if not r.enabled:
            return
        directory = Path(r.directory).expanduser() if r.directory else \
            self.state_dir / "recordings"
        self.recorder = FlightRecorder(directory, ticklog.COLUMNS, r.max_bytes, r.keep_files)
        for link in (self.autopilot, self.gcs):
            if link is not None:
                link.on_sent = self.recorder.message
        log.info("recording to %s/%s.*", directory, self.recorder.session,
                 extra={"event": "recording", "fields": {"directory": str(directory)}})

    def _install_ground_station(self) -> None:
        """Parameters, profiles, setpoints and NAMED_VALUE_FLOAT on the ground-station link."""
        mod = _optional("protocol.mavlink.gcs_services")
        assert self.gcs is not None
        if mod is None:
            return
        svc = mod.GcsServices(self.gcs.mav, self.gcs.send, self.port, self.profile,
                              self.persisted, self.guard)
        self.gcs_services = svc
        self.on_message("*", svc.handle)
        def mission_command(req: CommandRequest) -> Refusal | None:
            refusal: Refusal | None = svc.command(req.command, req.params, self.now())
            return refusal

        for cmd in svc.COMMANDS:
            self.commands.register(cmd, mission_command)
        self.add_tick_hook("ground station", lambda now, out: svc.poll(now, out.record))

    def _profile_hook(self, now: float, out: TickOutput) -> None:
        """The reference profile's next setpoint (uploaded over the mission protocol)."""
        sp = self.profile.step(now, out.record)
        if sp is not None:
            refusal = self.port.set_target(sp.frame, sp.value, sp.velocity, sp.acceleration)
            if refusal is not None:
                self.say(f"profile: {refusal.text}"[:STATUSTEXT_LEN], MAV_SEVERITY_WARNING,
                         "profile")

    def _install_identification(self) -> None:
        """Online RLS ([identification], ident engineer's `service.core.rls`): estimates in
        status, drift events; the controllers change only with adapt_controller, bounded."""
        if not self.settings.identification.enabled:
            return
        ident = self.identifier = TickIdentifier(self.settings)

        def hook(now: float, out: TickOutput) -> None:
            events, adapted = ident.on_tick(now, self.last_measurements, out, self.settings)
            for event in events:
                self.say(event.text, event.severity, event.code)
            if adapted is not None:
                self.port.apply_settings(adapted)

        self.add_tick_hook("identification", hook)
        self._install_identification_telemetry(ident)

    def _install_identification_telemetry(self, ident: TickIdentifier) -> None:
        """The estimates on Zenoh `fathom/<vehicle>/identification`, through the publisher's
        bounded queue at [telemetry].identification_hz; built only when one is due."""
        adapter = _optional("service.runtime.telemetry_adapter")
        pub = self.telemetry
        if pub is None or adapter is None:
            return

        def offer(now: float, out: TickOutput) -> None:
            est = ident.last
            if est is not None and pub.identification_due(now):
                pub.offer_identification(
                    adapter.identification_from_estimate(est, ident.identifier.rows))

        self.add_tick_hook("zenoh identification", offer)

    def _install_telemetry(self) -> None:
        """Zenoh publisher (telemetry engineer's): offer per tick, events via `say`."""
        if not self.settings.telemetry.enabled:
            return
        mod = _optional("protocol.telemetry")
        adapter = _optional("service.runtime.telemetry_adapter")
        schema = _optional("protocol.telemetry_schema")
        if mod is None or adapter is None or schema is None:
            return
        pub = mod.TelemetryPublisher(self.settings, self.status)
        pub.start()
        self.telemetry = pub

        def offer(now: float, out: TickOutput) -> None:
            pub.offer(adapter.sample_from_record(out.record, self._link_health(schema, now)))

        self.add_tick_hook("zenoh telemetry", offer)

    def _link_health(self, schema: Any, now: float) -> Any:
        s = self.settings.safety
        bits = 0
        hb = self.inputs.last_heartbeat_t
        if hb is not None and now - hb <= s.autopilot_timeout_s:
            bits |= schema.LINK_AUTOPILOT
        if self.inputs.armed:
            bits |= schema.LINK_ARMED
        if self.gcs_last_heard is not None and now - self.gcs_last_heard <= s.gcs_timeout_s:
            bits |= schema.LINK_GCS
        d = self.inputs.last_depth_t
        if d is not None and now - d <= s.depth_timeout_s:
            bits |= schema.LINK_DEPTH
        a = self.inputs.last_altitude_valid_t
        if a is not None and now - a <= s.altitude_timeout_s:
            bits |= schema.LINK_ALTIMETER
        return schema.LinkHealth(bits, math.nan if hb is None else now - hb,
                                 math.nan if self.gcs_last_heard is None
                                 else now - self.gcs_last_heard)

    # -- life cycle ----------------------------------------------------------------------------
    async def start(self) -> None:
        """Open the links and start the tasks (returns once running)."""
        self._loop = asyncio.get_running_loop()
        m = self.settings.mavlink
        self.autopilot = await open_link(m.autopilot_url, source_system=m.system_id,
                                         source_component=m.component_id,
                                         on_message=self._on_autopilot)
        self.autopilot.on_connect = self._release_again  # a reconnect: release once more
        guard = self.guard
        self.gcs = await open_link(m.gcs_url, source_system=m.system_id,
                                   source_component=m.component_id, on_message=self._on_gcs,
                                   signing_key=guard.key if guard is not None else None,
                                   allow_unsigned=guard.allow_unsigned if guard else None)
        if guard is not None:
            guard.attach_link(self.gcs)
        self._install_recorder()
        self._install_ground_station()
        self.add_tick_hook("profile", self._profile_hook)
        self._install_telemetry()
        self._install_identification()
        if not self.calibration.calibrated and m.depth_source == "pressure":
            self.say(self.calibration.problem or "depth uncalibrated: standard atmosphere",
                     MAV_SEVERITY_WARNING, "calibration")  # a stored value not used: said
        log.info("fathom run: autopilot %s, ground station %s, %g Hz tick, sink %s",
                 m.autopilot_url, m.gcs_url, m.tick_hz, m.sink,
                 extra={"event": "started", "fields": {"digest": digest(self.settings)}})
        self.request_rates()
        self._spawn("tick", self._tick_loop)
        self._spawn("heartbeat", self._heartbeat_loop)
        self._spawn("rates", self._rate_keeper)
        self._spawn("autopilot failsafe", self._pilot_failsafe_check)
        inject = os.environ.get("FATHOM_INJECT_TASK_FAULT", "")
        if inject:  # rehearsal hook (docs/safety.md): a task raises that many s after start
            self._spawn("injected", self._injected_fault(float(inject)))

    def _injected_fault(self, delay: float) -> Callable[[], Any]:
        """A task factory whose first run raises after `delay` s; restarts then idle."""
        fired: list[bool] = []

        async def injected() -> None:
            if fired:
                await asyncio.Event().wait()
            await asyncio.sleep(delay)
            fired.append(True)
            raise RuntimeError("injected task fault (FATHOM_INJECT_TASK_FAULT)")

        return injected

    def request_stop(self) -> None:
        """Ask the service to stop (signal handlers)."""
        self._stop.set()

    async def wait(self) -> None:
        """Until `request_stop`."""
        await self._stop.wait()

    async def close(self) -> None:
        """Release the thrusters, say goodbye, close links, recorder and telemetry."""
        self.stopping = True
        if self.notifier is not None:
            self.notifier.stopping("releasing thrusters")
        for task in self._tasks.values():
            task.cancel()
        for task in self._tasks.values():
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if self.core.engaged:
            self.core.disengage(self.now(), "service stopping")
        if self.autopilot is not None:
            for _ in range(RELEASE_REPEATS):
                self.sink.send_release(self.autopilot)
        log.info("fathom stopping: thrusters released",
                 extra={"event": "stopping", "fields": {}})
        if self.gcs is not None:
            self._statustext(self.gcs, "fathom stopping: thrusters released",
                             MAV_SEVERITY_NOTICE)
        if self.telemetry is not None:
            self.telemetry.event(self.now(), "stopping", "service stopping", MAV_SEVERITY_NOTICE)
        await asyncio.sleep(0.05)  # let the release leave the socket buffers
        for link in (self.autopilot, self.gcs):
            if link is not None:
                await link.close()
        if self.recorder is not None:
            self.recorder.close()
        if self.telemetry is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.telemetry.close)
        log.info("fathom run: stopped", extra={"event": "stopped", "fields": {}})


async def serve(settings: Settings, config_path: str | None = None,
                overrides: dict[str, object] | None = None) -> int:
    """Run the service until SIGINT/SIGTERM; SIGHUP reloads."""
    runtime = Runtime(settings, config_path, overrides)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, runtime.request_stop)
    reloads: set[asyncio.Task[None]] = set()

    def on_hup() -> None:
        task = loop.create_task(runtime.reload())
        reloads.add(task)
        task.add_done_callback(reloads.discard)

    loop.add_signal_handler(signal.SIGHUP, on_hup)
    notify = _optional("service.runtime.notify")
    if notify is not None:  # test-only: SIGUSR1 stalls the loop when $FATHOM_TEST_STALL_S set
        notify.install_stall_hook(loop)
    try:
        await runtime.start()
        await runtime.wait()
    finally:
        await runtime.close()
    return 0


def parse_overrides(items: list[str]) -> dict[str, object]:
    """`KEY=VALUE` pairs; VALUE is a TOML value when it parses as one, else a string."""
    out: dict[str, object] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set: got {item!r}; expected KEY=VALUE")
        try:
            value: object = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key.strip()] = value
    return out


def settings_from_args(args: argparse.Namespace) -> Settings:
    """The config file (shipped default without --config) with `--set` overrides, and the
    link URLs checked (ConfigError naming the key)."""
    settings = load(args.config)
    if args.set:
        settings = with_overrides(settings, parse_overrides(args.set))
    for key in ("autopilot_url", "gcs_url"):
        try:
            parse_url(getattr(settings.mavlink, key))
        except ValueError as exc:
            raise ConfigError(f"mavlink.{key}: {exc}") from None
    return settings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `fathom run`."""
    parser.add_argument("--config", metavar="FILE",
                        help=f"vehicle config TOML (default: the shipped {DEFAULT_CONFIG.name})")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one config key, e.g. mavlink.tick_hz=20 (repeatable)")


def run(args: argparse.Namespace) -> int:
    """`fathom run`: the onboard service until SIGINT/SIGTERM (exit 0)."""
    settings = settings_from_args(args)
    journal = _optional("service.runtime.journal")
    if journal is not None:
        journal.setup(settings.service.log_level)
    else:
        logging.basicConfig(level=settings.service.log_level.upper())
    try:
        return asyncio.run(serve(settings, args.config, parse_overrides(args.set)))
    except OSError as exc:
        log.error("cannot open a link: %s", exc)
        import sys

        sys.stderr.write(f"fathom run: cannot open a link: {exc.strerror or exc}\n")
        return 1
