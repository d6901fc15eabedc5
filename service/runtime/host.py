"""What the runtime's parts and plug-ins see of the running service (typed, no import cycle).

The composition root (`service.runtime.app.Runtime`) satisfies `Host`; every part
(supervisor, scheduler, rates, dispatch, status) and every plug-in takes a `Host`
instead of the concrete class, so none of them imports the root. A plug-in is a `Plugin`:
registered explicitly by the root (or by a test's entry point), never found by name.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import TYPE_CHECKING, Any, Protocol

from config.settings import Settings

if TYPE_CHECKING:
    from pathlib import Path

    from protocol.mavlink.commands import CommandService
    from protocol.mavlink.link import Link
    from protocol.mavlink.signing import SigningGuard
    from protocol.mavlink.sinks import ThrustOutput
    from protocol.mavlink.surface import SurfaceCalibration
    from protocol.recorder import FlightRecorder
    from protocol.telemetry import TelemetryPublisher
    from service.core.profile import ProfileRunner
    from service.core.tick import ControlCore, TickOutput
    from service.runtime.dispatch import Dispatch
    from service.runtime.inputs import Inputs
    from service.runtime.notify import SystemdNotifier
    from service.runtime.port import CorePort
    from service.runtime.rates import Rates
    from service.runtime.scheduler import Scheduler
    from service.runtime.step import Step
    from service.runtime.supervisor import Supervisor


class TickHook(Protocol):
    """Called after every tick with its output; must not block; raising is a task fault."""

    def __call__(self, now: float, out: TickOutput, /) -> None:
        """React to one tick."""


class MessageHandler(Protocol):
    """A ground-station message; True when consumed. Raising is logged and counted only."""

    def __call__(self, msg: Any, now: float, /) -> bool | None:
        """Serve one message."""


TaskFactory = Callable[[], Coroutine[Any, Any, None]]


class Host(Protocol):
    """The running service as its parts and plug-ins use it."""

    settings: Settings
    persisted: dict[str, object]
    core: ControlCore
    port: CorePort
    commands: CommandService
    inputs: Inputs
    calibration: SurfaceCalibration
    state_dir: Path
    profile: ProfileRunner
    guard: SigningGuard | None
    autopilot: Link | None
    gcs: Link | None
    recorder: FlightRecorder | None
    telemetry: TelemetryPublisher | None
    notifier: SystemdNotifier
    supervisor: Supervisor
    thrusters: ThrustOutput
    scheduler: Scheduler
    rates: Rates
    dispatch: Dispatch
    step: Step

    def now(self) -> float:
        """The runtime's monotonic clock (the loop's), s."""

    def settings_changed(self, settings: Settings) -> None:
        """New settings in force (parameters, reload): what depends on them follows."""

    def say(self, text: str, severity: int, code: str = "status") -> None:
        """Tell the operator: STATUSTEXT, journal, Zenoh event, `systemctl status`."""

    def on_message(self, kind: str, handler: MessageHandler) -> None:
        """Serve messages of type `kind` ("*": all) from the ground-station link."""

    def add_tick_hook(self, name: str, hook: TickHook) -> None:
        """Call `hook(now, output)` after every tick."""

    def spawn(self, name: str, factory: TaskFactory) -> None:
        """A supervised background task (raising is a fault; restarted after 1 s)."""

    def tick_once(self, now: float, late: float) -> None:
        """One control step."""

    def status(self) -> dict[str, object]:
        """The status document."""


class Plugin(Protocol):
    """A feature plugged into the runtime: hooks, handlers, commands, tasks, a status entry."""

    name: str  # also its key in the status document

    def install(self, host: Host) -> None:
        """Register with the running service (called once, inside the event loop)."""

    def status(self) -> object | None:
        """Its entry in the status document, None for none."""

    async def close(self) -> None:
        """Release what it holds (service stopping)."""


class PluginBase:
    """What most plug-ins share: no status entry and nothing to release. A plug-in derives
    from it and writes `name` and `install`, overriding `status`/`close` only when it has
    something to say or to release."""

    name: str

    def status(self) -> object | None:
        """No entry."""
        return None

    async def close(self) -> None:
        """Nothing held."""
