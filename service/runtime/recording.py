"""The flight recorder of a running service: every message of both links (.tlog) and one
row per tick (`service.runtime.ticklog`), under [recorder].directory or the state directory."""

from __future__ import annotations

import logging
from pathlib import Path

from protocol.recorder import FlightRecorder
from service.runtime import ticklog
from service.runtime.host import Host

log = logging.getLogger("fathom.runtime")


def open_recorder(host: Host) -> FlightRecorder | None:
    """The recorder (None when disabled), hooked to what both links send."""
    r = host.settings.recorder
    if not r.enabled:
        return None
    directory = Path(r.directory).expanduser() if r.directory else \
        host.state_dir / "recordings"
    recorder = FlightRecorder(directory, ticklog.COLUMNS, r.max_bytes, r.keep_files)
    for link in (host.autopilot, host.gcs):
        if link is not None:
            link.on_sent = recorder.message
    log.info("recording to %s/%s.*", directory, recorder.session,
             extra={"event": "recording", "fields": {"directory": str(directory)}})
    return recorder
