"""Scheduling: when the tick runs, on the loop's monotonic clock.

Fixed rate by default (missed slots keep the phase and report lateness); with
`[mavlink].tick_on_depth`, each tick runs as soon as a depth sample arrives once
`SYNC_SPACING` of a period has passed, the slot `SYNC_FALLBACK` periods after the last tick
being the fallback.
"""

from __future__ import annotations

import asyncio
import contextlib
import math

from service.runtime.host import Host

SYNC_SPACING = 0.9  # tick_on_depth: a sample may trigger a tick this far into its period
SYNC_FALLBACK = 1.5  # tick_on_depth: without a sample, tick this many periods after the last


class Scheduler:
    """The tick loop; `depth_arrived` is set by the autopilot link's dispatch."""

    def __init__(self, host: Host) -> None:
        self.host = host
        self.depth_arrived = asyncio.Event()
        self.max_late_s = 0.0

    async def run(self) -> None:
        """Tick forever (a supervised task)."""
        loop = asyncio.get_running_loop()
        m = self.host.settings.mavlink
        period = 1.0 / m.tick_hz
        sync = m.tick_on_depth
        slot = loop.time()
        last = slot
        while True:
            if sync:
                slot = last + SYNC_FALLBACK * period
                delay = last + SYNC_SPACING * period - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
                self.depth_arrived.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self.depth_arrived.wait(),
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
            self.host.step(now, late)
