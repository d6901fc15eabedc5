"""Plug-ins on Zenoh: the per-tick telemetry sample (with the link health) and the online
identifier's estimates, both through the publisher's bounded queue (never blocking the tick);
operator events reach Zenoh through `Host.say`."""

from __future__ import annotations

import asyncio

from protocol.telemetry import TelemetryPublisher
from service.core.tick import TickOutput
from service.runtime import status
from service.runtime.host import Host, PluginBase
from service.runtime.identification import Identification
from service.runtime.telemetry_adapter import identification_from_estimate, sample_from_record


class Telemetry(PluginBase):
    """The Zenoh publisher ([telemetry]): a sample per tick, events, the status queryable."""

    name = "telemetry"

    def __init__(self) -> None:
        self.publisher: TelemetryPublisher | None = None

    def install(self, host: Host) -> None:
        """Start the publisher (when enabled) and offer each tick's sample."""
        if not host.settings.telemetry.enabled:
            return
        pub = self.publisher = TelemetryPublisher(host.settings, host.status)
        pub.start()
        host.telemetry = pub

        def offer(now: float, out: TickOutput) -> None:
            pub.offer(sample_from_record(out.record, status.link_health(host, now)))

        host.add_tick_hook("zenoh telemetry", offer)

    async def close(self) -> None:
        """Flush and close the session off the loop."""
        if self.publisher is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.publisher.close)


class IdentificationTelemetry(PluginBase):
    """The estimates on `fathom/<vehicle>/identification` at [telemetry].identification_hz;
    built only when one is due. Installed after `Telemetry` and `Identification`."""

    name = "identification telemetry"

    def __init__(self, ident: Identification) -> None:
        self.ident = ident

    def install(self, host: Host) -> None:
        """A tick hook when both the publisher and the identifier run."""
        pub, tracker = host.telemetry, self.ident.tracker
        if pub is None or tracker is None:
            return

        def offer(now: float, out: TickOutput) -> None:
            est = tracker.last
            if est is not None and pub.identification_due(now):
                pub.offer_identification(
                    identification_from_estimate(est, tracker.identifier.rows))

        host.add_tick_hook("zenoh identification", offer)
