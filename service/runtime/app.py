"""The composition root of `fathom run`: builds the parts, registers the plug-ins, runs them.

The autopilot link feeds `Inputs` (`dispatch`); the `scheduler` ticks the pure
`ControlCore.tick` on the loop's monotonic clock; the `thrusters` stream its command while
active and release as a level otherwise; the `supervisor` turns a task, hook or tick that
raises into a release and a latched `Reason.TASK_FAILED` until the operator disengages; `rates`
keeps the sensor streams coming; `status` says what the service is (heartbeat, status
document, READY). Every feature beyond that is a `Plugin` (`service.runtime.host`) registered
here by name of its class, statically: the ground-station microservices, the reference
profile, Zenoh telemetry, online identification, systemd's watchdog. The CLI is
`service.runtime.cli`.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Sequence

from config.load import digest
from config.settings import Settings
from config.types import AutopilotView, Measurement, Severity
from protocol.mavlink.commands import CommandService
from protocol.mavlink.gcs_services import load_parameters, signing_guard
from protocol.mavlink.link import Link, open_link
from protocol.recorder import FlightRecorder
from protocol.telemetry import TelemetryPublisher
from service.core.profile import ProfileRunner
from service.core.tick import ControlCore, TickInputs, TickOutput
from service.runtime import calibration, status, ticklog
from service.runtime.dispatch import Dispatch
from service.runtime.ground_station import GroundStation, Profile
from service.runtime.host import MessageHandler, Plugin, TaskFactory, TickHook
from service.runtime.identification import Identification
from service.runtime.inputs import SURFACE_FILE, Inputs, SurfaceCalibration, default_state_dir
from service.runtime.notify import SystemdNotifier
from service.runtime.pilot_failsafe import PilotFailsafeCheck
from service.runtime.port import CorePort
from service.runtime.rates import Rates
from service.runtime.recording import open_recorder
from service.runtime.reloading import reload_config
from service.runtime.scheduler import Scheduler
from service.runtime.supervisor import Supervisor
from service.runtime.systemd import Watchdog
from service.runtime.thrusters import Thrusters
from service.runtime.zenoh_telemetry import IdentificationTelemetry, Telemetry

log = logging.getLogger("fathom.runtime")


def default_plugins() -> list[Plugin]:
    """The shipped features, in the order their tick hooks run."""
    ident = Identification()
    return [GroundStation(), Profile(), Telemetry(), ident, IdentificationTelemetry(ident),
            Watchdog()]


class Runtime:
    """The onboard service of one vehicle: links, parts and plug-ins (a `Host`)."""

    def __init__(self, settings: Settings, config_path: str | None = None,
                 overrides: dict[str, object] | None = None,
                 plugins: Sequence[Plugin] | None = None) -> None:
        self.config_path = config_path
        self.overrides = dict(overrides or {})  # `--set`, laid over the file on reload too
        settings, self.persisted, notes = load_parameters(settings)  # FTH_* set in flight
        for note in notes:
            log.warning("%s", note)
        self.settings = settings
        m = settings.mavlink
        self.notifier = SystemdNotifier()
        self.autopilot: Link | None = None
        self.gcs: Link | None = None
        self.recorder: FlightRecorder | None = None
        self.telemetry: TelemetryPublisher | None = None
        self.core = ControlCore(settings)
        self.port = CorePort(self)
        self.commands = CommandService(self.port, m.system_id, m.component_id)
        self.state_dir = default_state_dir(settings.service.state_dir)
        self.calibration = SurfaceCalibration.load(self.state_dir / SURFACE_FILE)
        self.inputs = Inputs(m, self.calibration, self.say, self.autopilot_back)
        self.inputs.engaged = lambda: self.core.engaged
        self.profile = ProfileRunner(tolerance_m=settings.reference.profile_tolerance_m)
        self.guard = signing_guard(settings)
        self.supervisor = Supervisor(self)
        self.thrusters = Thrusters(self)
        self.scheduler = Scheduler(self)
        self.rates = Rates(self)
        self.dispatch = Dispatch(self)
        self.pilot_failsafe = PilotFailsafeCheck(self)
        calibration.SurfaceCommand(self)
        self.plugins = list(default_plugins() if plugins is None else plugins)
        self.installed: list[Plugin] = []
        self.tick_hooks: list[tuple[str, TickHook]] = []
        self.last: TickOutput | None = None
        self.last_measurements: tuple[Measurement, ...] = ()
        self.ticks = 0
        self.ready = False
        self._stop = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._started = time.monotonic()

    # -- the host API (parts, plug-ins, the core's port) -----------------------------------
    def now(self) -> float:
        """The runtime's monotonic clock (the loop's), s."""
        return self._loop.time() if self._loop is not None else time.monotonic()

    def autopilot_view(self) -> AutopilotView | None:
        """The autopilot as the core sees it."""
        return self.inputs.autopilot()

    def runtime_faults(self) -> int:
        """Latched runtime faults."""
        return self.supervisor.faults

    def faults_now(self) -> int:
        """The runtime's faults the tick sees (latched, ground station lost), for engage."""
        return self.supervisor.faults | self.dispatch.gcs_fault(self.now())

    def acknowledge_faults(self) -> None:
        """Operator acknowledgement (disengage): clear latched runtime faults."""
        self.supervisor.acknowledge()

    def settings_changed(self, settings: Settings) -> None:
        """New settings in force (parameters, reload)."""
        self.settings = settings
        self.profile.tolerance_m = settings.reference.profile_tolerance_m

    def autopilot_back(self) -> None:
        """The autopilot heard first or again after a gap or reboot: rates asked again, the
        release asserted again (one sent into the gap was lost), its failsafe re-read."""
        self.rates.request()
        self.thrusters.release_again()
        self.pilot_failsafe.again()

    def on_message(self, kind: str, handler: MessageHandler) -> None:
        """Serve messages of type `kind` ("*": all) from the ground-station link."""
        self.dispatch.on_message(kind, handler)

    def add_tick_hook(self, name: str, hook: TickHook) -> None:
        """Call `hook(now, output)` after every tick (must not block; raising is a fault)."""
        self.tick_hooks.append((name, hook))

    def spawn(self, name: str, factory: TaskFactory) -> None:
        """A supervised background task."""
        self.supervisor.spawn(name, factory)

    def install(self, plugin: Plugin) -> None:
        """Register one plug-in now (its status entry, its close at stop)."""
        plugin.install(self)
        self.installed.append(plugin)

    def say(self, text: str, severity: int, code: str = "status") -> None:
        """Tell the operator: STATUSTEXT on the ground-station link, journal, Zenoh event."""
        level = logging.WARNING if severity <= Severity.WARNING else logging.INFO
        log.log(level, "%s", text, extra={"event": code, "fields": {"severity": severity}})
        if self.gcs is not None:
            status.statustext(self.gcs, text, severity)
        if self.telemetry is not None:
            self.telemetry.event(self.now(), code, text, severity)
        self.notifier.status(text)  # `systemctl status` shows the latest

    def status(self) -> dict[str, object]:
        """Counters and health for the status queryable."""
        return status.document(self, self._started, self.ticks,
                               self.pilot_failsafe.result, self.installed)

    def heartbeat(self) -> object:
        """Component 191's HEARTBEAT now."""
        return status.heartbeat(self)

    async def reload(self) -> None:
        """SIGHUP: re-read the config; safe changes apply, the rest are refused (logged)."""
        reload_config(self, self.config_path, self.overrides)

    # -- the tick --------------------------------------------------------------------------
    def tick_once(self, now: float, late: float) -> None:
        """One control step: inputs → core → thrusters, recorder, events, hooks."""
        out: TickOutput | None = None
        try:
            self.last_measurements = self.inputs.take()
            faults = self.supervisor.faults | self.dispatch.gcs_fault(now)
            out = self.core.tick(TickInputs(now, self.last_measurements, self.inputs.autopilot(),
                                            faults, late))
        except Exception as exc:
            self.supervisor.fault("tick", exc)
        self.thrusters.output(out.command if out is not None else None, self.supervisor.faults)
        if out is None:
            return
        self.ticks += 1
        self.last = out
        if self.recorder is not None:
            self.recorder.tick(ticklog.row(out, late))
        for event in out.events:
            self.say(event.text, event.severity, event.code)
        if not self.ready:
            self.ready = status.ready(self)
        for name, hook in self.tick_hooks:
            try:
                hook(now, out)
            except Exception as exc:
                self.supervisor.fault(name, exc)

    # -- life cycle ------------------------------------------------------------------------
    async def start(self) -> None:
        """Open the links, install the plug-ins, start the tasks (returns once running)."""
        self._loop = asyncio.get_running_loop()
        m, guard = self.settings.mavlink, self.guard
        self.autopilot = await open_link(m.autopilot_url, source_system=m.system_id,
                                         source_component=m.component_id,
                                         on_message=self.dispatch.on_autopilot)
        self.autopilot.on_connect = self.thrusters.release_again  # a reconnect: release again
        self.gcs = await open_link(m.gcs_url, source_system=m.system_id,
                                   source_component=m.component_id,
                                   on_message=self.dispatch.on_gcs,
                                   signing_key=guard.key if guard is not None else None,
                                   allow_unsigned=guard.allow_unsigned if guard else None)
        if guard is not None:
            guard.attach_link(self.gcs)
        self.recorder = open_recorder(self)
        for plugin in self.plugins:
            self.install(plugin)
        calibration.say_if_uncalibrated(self)
        log.info("fathom run: autopilot %s, ground station %s, %g Hz tick, sink %s",
                 m.autopilot_url, m.gcs_url, m.tick_hz, m.sink,
                 extra={"event": "started", "fields": {"digest": digest(self.settings)}})
        self.rates.request()
        self.spawn("tick", self.scheduler.run)
        self.spawn("heartbeat", lambda: status.heartbeats(self))
        self.spawn("rates", self.rates.keep)
        self.spawn("autopilot failsafe", self.pilot_failsafe.run)

    def request_stop(self) -> None:
        """Ask the service to stop (signal handlers)."""
        self._stop.set()

    async def wait(self) -> None:
        """Until `request_stop`."""
        await self._stop.wait()

    async def close(self) -> None:
        """Release the thrusters, say goodbye, close links, recorder and plug-ins."""
        self.notifier.stopping("releasing thrusters")
        await self.supervisor.stop()
        if self.core.engaged:
            self.core.disengage(self.now(), "service stopping")
        self.thrusters.release_burst()
        log.info("fathom stopping: thrusters released", extra={"event": "stopping", "fields": {}})
        if self.gcs is not None:
            status.statustext(self.gcs, "fathom stopping: thrusters released", Severity.NOTICE)
        if self.telemetry is not None:
            self.telemetry.event(self.now(), "stopping", "service stopping", Severity.NOTICE)
        await asyncio.sleep(0.05)  # let the release leave the socket buffers
        for link in (self.autopilot, self.gcs):
            if link is not None:
                await link.close()
        if self.recorder is not None:
            self.recorder.close()
        for plugin in reversed(self.installed):
            await plugin.close()
        log.info("fathom run: stopped", extra={"event": "stopped", "fields": {}})
