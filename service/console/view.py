"""The console's panels as text for another program (`fathom demo`): a subscriber joined to
one service over Zenoh (it connects to the service's endpoint, or listens on a loopback port
the OS picks for the service to connect to) and the fleet model it feeds, rendered as
`fathom console --once` prints them."""

from __future__ import annotations

import time

from config.settings import TelemetrySettings
from service.console.model import FleetView
from service.console.render import plain, snapshot_lines
from service.console.subscriber import ConsoleSubscriber, console_config

WINDOW_S = 120.0  # the plot's time window
MAX_WIDTH = 110
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"


class PanelView:
    """The shore console's model and rendering, subscribed to one endpoint over Zenoh."""

    def __init__(self, telemetry: TelemetrySettings, endpoint: str | None = None,
                 window_s: float = WINDOW_S) -> None:
        """Connect to `endpoint`; None: listen on 127.0.0.1, port 0 (`endpoint` once open)."""
        self.window_s = window_s
        self.view = FleetView(window_s=window_s, stale_s=2.0)
        listen, connect = ([], [endpoint]) if endpoint else ([LOOPBACK_ANY_PORT], [])
        self.sub = ConsoleSubscriber(self.view, console_config(telemetry, "peer", listen,
                                                               connect))
        self.endpoint = endpoint or ""
        self.opened = False

    def open(self) -> str:
        """Join the session; the reason it failed ('' when open). A failure only loses the
        view, never the caller's work."""
        try:
            self.sub.open()
        except Exception as exc:  # zenoh raises its own, undocumented types
            return str(exc)
        self.opened = True
        if not self.endpoint:
            bound = self.sub.listening()
            if not bound:
                self.close()
                return "zenoh did not say which port it bound"
            self.endpoint = bound[0]
        return ""

    def render(self, width: int) -> str:
        """The console's panels as plain text, at most `width` (and 110) columns."""
        if not self.opened:
            return ""
        self.sub.query_status()
        snap = self.view.snapshot(time.monotonic())
        hist = {n: self.view.history(n) for n in self.view.names()}
        return plain(snapshot_lines(snap, hist, min(width, MAX_WIDTH), 4, self.window_s))

    def close(self) -> None:
        """Leave the session."""
        if self.opened:
            self.sub.close()
            self.opened = False
