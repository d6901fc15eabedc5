"""Plug-in: online identification ([identification]) — recursive least squares fed each
tick (`service.core.ident.online.TickIdentifier`): estimates in status, drift events; the
controllers change only with adapt_controller, bounded."""

from __future__ import annotations

from service.core.ident.online import TickIdentifier
from service.core.tick import TickOutput
from service.runtime.host import Host, PluginBase


class Identification(PluginBase):
    """The tick identifier; its status under "identification"."""

    name = "identification"

    def __init__(self) -> None:
        self.tracker: TickIdentifier | None = None

    def install(self, host: Host) -> None:
        """A tick hook feeding the identifier (when enabled)."""
        if not host.settings.identification.enabled:
            return
        ident = self.tracker = TickIdentifier(host.settings)

        def hook(now: float, out: TickOutput) -> None:
            events, adapted = ident.on_tick(now, host.step.measurements, out, host.settings)
            for event in events:
                host.say(event.text, event.severity, event.code)
            if adapted is not None:
                host.port.apply_settings(adapted)

        host.add_tick_hook("identification", hook)

    def status(self) -> object | None:
        """The estimate, its confidence and drift."""
        return None if self.tracker is None else self.tracker.status()
