"""Plug-in: systemd's watchdog, pinged from the tick itself (WATCHDOG=1 at a quarter of
`$WATCHDOG_USEC`), so a stalled tick is a restart, not a silent hang. READY, RELOADING,
STOPPING and STATUS go through `Host.notifier` where they happen."""

from __future__ import annotations

from service.core.tick import TickOutput
from service.runtime.host import Host, PluginBase


class Watchdog(PluginBase):
    """WATCHDOG=1 from a tick hook, when systemd watches us."""

    name = "watchdog"

    def __init__(self) -> None:
        self._next = 0.0

    def install(self, host: Host) -> None:
        """The tick hook (none without `$NOTIFY_SOCKET` and `$WATCHDOG_USEC`)."""
        notifier = host.notifier
        interval = notifier.watchdog_interval_s() if notifier.enabled else None
        if interval is None:
            return
        period = max(interval / 4.0, 0.05)

        def ping(now: float, out: TickOutput) -> None:
            if now >= self._next:
                self._next = now + period
                notifier.watchdog()

        host.add_tick_hook("watchdog", ping)
