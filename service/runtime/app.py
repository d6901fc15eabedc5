"""The composition root of `fathom run`: builds the parts, registers the plug-ins, runs them.

The autopilot link (`links`) decodes into the tick's buffer (`Inputs`, `dispatch`); the
`scheduler` runs each `step` (the pure `ControlCore.tick`) on the loop's monotonic clock; the
`thrusters` (protocol's `ThrustOutput`) stream its command while active and release as a
level otherwise; the `supervisor` turns a task, hook or tick that raises into a release and
a latched `Reason.TASK_FAILED` until the operator's engage; `rates` keeps the sensor
streams coming; `status` says what the service is (heartbeat, status document, READY).
Every feature beyond that is a `Plugin` registered here by name of its class, statically:
the ground-station microservices, the reference profile, Zenoh telemetry, online
identification, systemd's watchdog. The CLI is `service.runtime.cli`.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Sequence

from config.load import digest
from config.settings import Settings
from config.state import state_dir
from protocol.mavlink.commands import CommandService
from protocol.mavlink.gcs_services import load_parameters, signing_guard
from protocol.mavlink.link import Link
from protocol.mavlink.surface import SURFACE_FILE, SurfaceCalibration
from protocol.recorder import FlightRecorder
from protocol.telemetry import TelemetryPublisher
from service.core.profile import ProfileRunner
from service.core.tick import ControlCore
from service.runtime import calibration, links, status
from service.runtime.dispatch import Dispatch
from service.runtime.formation import Formation
from service.runtime.ground_station import GroundStation, Profile
from service.runtime.host import MessageHandler, Plugin, TaskFactory, TickHook
from service.runtime.identification import Identification
from service.runtime.inputs import Inputs
from service.runtime.notify import SystemdNotifier
from service.runtime.pilot_failsafe import PilotFailsafeCheck
from service.runtime.port import CorePort
from service.runtime.rates import Rates
from service.runtime.recording import open_recorder
from service.runtime.reloading import reload_config
from service.runtime.scheduler import Scheduler
from service.runtime.step import Step
from service.runtime.supervisor import Supervisor
from service.runtime.systemd import Watchdog
from service.runtime.throttle_watch import ThrottleWatch
from service.runtime.zenoh_telemetry import IdentificationTelemetry, Telemetry

log = logging.getLogger("fathom.runtime")


def default_plugins() -> list[Plugin]:
    """The shipped features, in the order their tick hooks run."""
    ident = Identification()
    return [GroundStation(), Profile(), Telemetry(), ident, IdentificationTelemetry(ident),
            Formation(), ThrottleWatch(), Watchdog()]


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
        self.state_dir = state_dir(settings)  # this vehicle's (config/state.py)
        self.calibration = SurfaceCalibration.load(self.state_dir / SURFACE_FILE)
        self.inputs = Inputs(m, self.calibration, self.say, self.autopilot_back)
        self.inputs.engaged = lambda: self.core.engaged
        self.profile = ProfileRunner(tolerance_m=settings.reference.profile_tolerance_m)
        self.guard = signing_guard(settings)
        self.supervisor = Supervisor(self)
        self.thrusters = links.thrust_output(self)
        self.scheduler = Scheduler(self)
        self.rates = Rates(self)
        self.dispatch = Dispatch(self)
        self.pilot_failsafe = PilotFailsafeCheck(self)
        calibration.SurfaceCommand(self)
        self.plugins = list(default_plugins() if plugins is None else plugins)
        self.installed: list[Plugin] = []
        self.step = Step(self)
        self.tick_hooks: list[tuple[str, TickHook]] = self.step.hooks
        self._stop = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._started = time.monotonic()

    # -- the host API (parts, plug-ins, the core's port) -----------------------------------
    def now(self) -> float:
        """The runtime's monotonic clock (the loop's), s."""
        return self._loop.time() if self._loop is not None else time.monotonic()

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
        """Tell the operator: STATUSTEXT, journal, Zenoh event, `systemctl status`."""
        status.say(self, text, severity, code)

    def status(self) -> dict[str, object]:
        """Counters and health for the status queryable."""
        return status.document(self, self._started, self.step.ticks,
                               self.pilot_failsafe.result, self.installed)

    def heartbeat(self) -> object:
        """Component 191's HEARTBEAT now."""
        return status.heartbeat(self)

    async def reload(self) -> None:
        """SIGHUP: re-read the config; safe changes apply, the rest are refused (logged)."""
        reload_config(self, self.config_path, self.overrides)

    def tick_once(self, now: float, late: float) -> None:
        """One control step: inputs → core → thrusters, recorder, events, hooks (`Step`)."""
        self.step(now, late)

    # -- life cycle ------------------------------------------------------------------------
    async def start(self) -> None:
        """Open the links, install the plug-ins, start the tasks (returns once running)."""
        self._loop = asyncio.get_running_loop()
        m = self.settings.mavlink
        self.autopilot, self.gcs = await links.open_links(self)
        self.recorder = open_recorder(self)
        for plugin in self.plugins:
            self.install(plugin)
        calibration.say_if_uncalibrated(self)
        log.info("fathom run: autopilot %s, ground station link on %s, %g Hz tick, sink %s",
                 links.bound(self.autopilot, m.autopilot_url), links.bound(self.gcs, m.gcs_url),
                 m.tick_hz, m.sink,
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
        status.goodbye(self)
        await asyncio.sleep(0.05)  # let the release leave the socket buffers
        for link in (self.autopilot, self.gcs):
            if link is not None:
                await link.close()
        if self.recorder is not None:
            self.recorder.close()
        for plugin in reversed(self.installed):
            await plugin.close()
        log.info("fathom run: stopped", extra={"event": "stopped", "fields": {}})
