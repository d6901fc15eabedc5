"""One control step: the tick buffer's measurements (protocol's `MeasurementBuffer`) → the
pure core's tick → the thrusters (protocol's `ThrustOutput`: command or release level), the
recorder, the operator's events, READY, the tick hooks. A tick or hook that raises is a
supervised fault (the thrusters are released at once)."""

from __future__ import annotations

from collections.abc import Callable

from config.types import Measurement
from service.core.formation import LeaderState
from service.core.tick import TickInputs, TickOutput
from service.runtime import status, ticklog
from service.runtime.host import Host, TickHook


class Step:
    """The tick as the runtime runs it, and what the last one saw and produced."""

    def __init__(self, host: Host) -> None:
        self.host = host
        self.hooks: list[tuple[str, TickHook]] = []
        self.last: TickOutput | None = None
        self.measurements: tuple[Measurement, ...] = ()  # the last tick's
        self.ticks = 0
        self.ready = False
        # the formation plug-in's newest leader state for a tick at `now` (None: no formation)
        self.leader: Callable[[float], LeaderState | None] = lambda now: None

    def __call__(self, now: float, late: float) -> None:
        """One control step at `now` (`late` s behind its slot)."""
        host = self.host
        out: TickOutput | None = None
        if host.supervisor.raised:
            host.supervisor.tick_begins()
        try:
            self.measurements = host.inputs.buffer.take()
            faults = host.supervisor.faults | host.dispatch.gcs_fault(now)
            out = host.core.tick(TickInputs(now, self.measurements, host.inputs.autopilot(),
                                            faults, late, self.leader(now)))
        except Exception as exc:
            host.supervisor.fault("tick", exc)
        host.thrusters.output(out.command if out is not None else None, host.supervisor.faults)
        if out is None:
            return
        self.ticks += 1
        self.last = out
        if host.recorder is not None:
            host.recorder.tick(ticklog.row(out, late))
        for event in out.events:
            host.say(event.text, event.severity, event.code)
        if not self.ready:
            self.ready = status.ready(host)
        for name, hook in self.hooks:
            try:
                hook(now, out)
            except Exception as exc:
                host.supervisor.fault(name, exc)
