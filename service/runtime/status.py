"""Status: what the service says about itself — the operator's messages (STATUSTEXT, journal,
Zenoh event, `systemctl status`), the status document (Zenoh queryable), component 191's
HEARTBEAT, the link health of each telemetry sample, READY once both links are up and depth
arrived, and the goodbye when it stops."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Iterable
from typing import Any

from config.load import digest
from config.types import Reason, Severity
from protocol.mavlink import identity
from protocol.mavlink.link import Link
from protocol.telemetry_schema import (
    LINK_ALTIMETER,
    LINK_ARMED,
    LINK_AUTOPILOT,
    LINK_DEPTH,
    LINK_GCS,
    LinkHealth,
)
from service.runtime.host import Host, Plugin

log = logging.getLogger("fathom.runtime")

HEARTBEAT_PERIOD_S = 1.0


def say(host: Host, text: str, severity: int, code: str = "status") -> None:
    """Tell the operator: STATUSTEXT on the ground-station link, journal, Zenoh event."""
    level = logging.WARNING if severity <= Severity.WARNING else logging.INFO
    log.log(level, "%s", text, extra={"event": code, "fields": {"severity": severity}})
    if host.gcs is not None:
        statustext(host.gcs, text, severity)
    if host.telemetry is not None:
        host.telemetry.event(host.now(), code, text, severity)
    host.notifier.status(text)  # `systemctl status` shows the latest


def goodbye(host: Host) -> None:
    """The thrusters are released and the service stops: journal, ground station, Zenoh."""
    log.info("fathom stopping: thrusters released", extra={"event": "stopping", "fields": {}})
    if host.gcs is not None:
        statustext(host.gcs, "fathom stopping: thrusters released", Severity.NOTICE)
    if host.telemetry is not None:
        host.telemetry.event(host.now(), "stopping", "service stopping", Severity.NOTICE)


def document(host: Host, started: float, ticks: int, autopilot_failsafe: dict[str, object],
             plugins: Iterable[Plugin]) -> dict[str, object]:
    """Counters and health for the status queryable."""
    core = host.core
    cal = host.calibration
    out: dict[str, object] = {
        "uptime_s": round(time.monotonic() - started, 1),
        "config_digest": digest(host.settings), "engaged": core.engaged,
        "mode": int(core.mode), "faults": Reason.names(host.supervisor.faults),
        "ticks": ticks, "max_late_s": round(host.scheduler.max_late_s, 4),
        "surface_hpa": cal.hpa, "calibrated": cal.calibrated,
        "rate_requests": host.rates.requests, "inputs": dict(host.inputs.stats.__dict__),
        "commands": dict(host.commands.counts),
        "handler_errors": host.dispatch.handler_errors,
        "autopilot_failsafe": dict(autopilot_failsafe),
    }
    for name, link in (("autopilot", host.autopilot), ("gcs", host.gcs)):
        if link is not None:
            out[f"link_{name}"] = link.stats.as_dict()
    if host.recorder is not None:
        out["recorder"] = dict(host.recorder.stats.__dict__)
    for plugin in plugins:
        entry = plugin.status()
        if entry is not None:
            out[plugin.name] = entry
    return out


def heartbeat(host: Host) -> Any:
    """Component 191's HEARTBEAT (encoded with the ground-station link's encoder)."""
    core = host.core
    link = host.gcs or host.autopilot
    assert link is not None
    return identity.heartbeat(link.mav, int(core.mode), core.engaged,
                              critical=bool(host.supervisor.faults or core.latched))


def link_health(host: Host, now: float) -> LinkHealth:
    """Which links and sensors are fresh now (the telemetry sample's `link`)."""
    s = host.settings.safety
    decoder = host.inputs.decoder
    heard = host.dispatch.gcs_last_heard
    bits = 0
    hb = decoder.last_heartbeat_t
    if hb is not None and now - hb <= s.autopilot_timeout_s:
        bits |= LINK_AUTOPILOT
    if decoder.armed:
        bits |= LINK_ARMED
    if heard is not None and now - heard <= s.gcs_timeout_s:
        bits |= LINK_GCS
    d = decoder.last_depth_t
    if d is not None and now - d <= s.depth_timeout_s:
        bits |= LINK_DEPTH
    a = decoder.last_altitude_valid_t
    if a is not None and now - a <= s.altitude_timeout_s:
        bits |= LINK_ALTIMETER
    return LinkHealth(bits, math.nan if hb is None else now - hb,
                      math.nan if heard is None else now - heard)


def ready(host: Host) -> bool:
    """READY once both links are up and the first depth sample arrived (said once, with
    the surface pressure in force, and told to systemd)."""
    ap = host.autopilot
    if ap is None or host.gcs is None or not ap.connected or \
            host.inputs.decoder.last_depth_t is None:
        return False
    cal = host.calibration
    ours = host.settings.mavlink.depth_source == "pressure"  # else the autopilot's own depth
    text = (f"ready: depth from {host.inputs.decoder.depth_message}" if not ours else
            f"ready: surface {cal.hpa:.1f} hPa ({cal.source})" if cal.calibrated else
            "ready: depth uncalibrated (standard atmosphere)")
    host.say(identity.fit(text), Severity.INFO if cal.calibrated or not ours else
             Severity.WARNING, "ready")
    host.notifier.ready(text)
    return True


def statustext(link: Link, text: str, severity: int) -> None:
    """`text` as STATUSTEXT on `link` (MAVLink 2 chunks sharing one id when longer than 50)."""
    identity.send_statustext(link, text, severity, time.monotonic())


async def heartbeats(host: Host) -> None:
    """Component 191's HEARTBEAT on both links at 1 Hz (a supervised task)."""
    while True:
        for link in (host.gcs, host.autopilot):
            if link is not None:
                link.send(heartbeat(host))
        await asyncio.sleep(HEARTBEAT_PERIOD_S)
