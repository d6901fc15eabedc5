"""Rates: ask the autopilot for the sensor streams the tick needs, and keep them coming.

Asked at start, whenever the autopilot comes back (first heard, after a gap, a reboot, a
reconnect), and again when depth arrives at less than `RATE_MIN_FRACTION` of the asked rate.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from protocol.mavlink.autopilot import is_rate_ack, rate_requests
from service.runtime.host import Host

log = logging.getLogger("fathom.runtime")

RATE_CHECK_PERIOD_S = 5.0  # how often delivered sensor rates are checked
RATE_MIN_FRACTION = 0.5  # below this share of the asked rate, the rates are asked again


class Rates:
    """SET_MESSAGE_INTERVAL requests to the autopilot and the delivery check."""

    def __init__(self, host: Host) -> None:
        self.host = host
        self.requests = 0
        self.acks = 0
        self._depth_count_mark = (time.monotonic(), 0)
        self._reconnects_seen = 0

    def request(self) -> None:
        """Ask the autopilot for the sensor rates we need (start, reboot, slow delivery)."""
        link = self.host.autopilot
        if link is None:
            return
        m = self.host.settings.mavlink
        for msg in rate_requests(link.mav, m):
            link.send(msg)
        self.requests += 1
        log.info("asked the autopilot for %g Hz sensor streams", m.sensor_rate_hz,
                 extra={"event": "rates_requested", "fields": {"count": self.requests}})

    def is_ack(self, msg: Any) -> bool:
        """A COMMAND_ACK of our SET_MESSAGE_INTERVAL from the autopilot (counted)."""
        if not is_rate_ack(msg, self.host.settings.mavlink):
            return False
        self.acks += 1
        return True

    async def keep(self) -> None:
        """Ask again after a reconnect, or when delivery falls far below the asked rate."""
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(1.0)
            link = self.host.autopilot
            if link is None:
                continue
            now = loop.time()
            if link.stats.reconnects != self._reconnects_seen:
                self._reconnects_seen = link.stats.reconnects
                self.request()
                self._depth_count_mark = (now, self.host.inputs.stats.depth)
                continue
            t0, n0 = self._depth_count_mark
            if now - t0 < RATE_CHECK_PERIOD_S:
                continue
            stats = self.host.inputs.stats
            n = stats.depth + stats.depth_invalid
            self._depth_count_mark = (now, n)
            hb = self.host.inputs.decoder.last_heartbeat_t
            rate = self.host.settings.mavlink.sensor_rate_hz
            if hb is not None and now - hb < 2.0 and n - n0 < RATE_MIN_FRACTION * rate * (now - t0):
                log.info("depth at %.1f Hz, asked %.1f Hz", (n - n0) / (now - t0), rate)
                self.request()
