"""The two MAVLink links of `fathom run`: the autopilot's and the ground station's (signed
when configured), opened with component 191's identity; a listening link says the address it
bound, so a port 0 in the config (tests) is told as the port it got, as `fathom sitl` does.
While the autopilot link has no peer (a `tcp:` autopilot not listening, a `udpin:` one not
heard yet) the service says so, at once and then every 10 s backing off to 60 s, and says
when it is connected again (`watch_autopilot`). The thrusters' output is the sink on the
autopilot link (`thrust_output`), sent only as a level while the autopilot is heard."""

from __future__ import annotations

import asyncio
import logging

from protocol.mavlink.link import Link, open_link
from protocol.mavlink.sinks import ThrustOutput, make_sink
from service.runtime.host import Host

log = logging.getLogger("fathom.runtime")

CONNECT_GRACE_S = 1.0  # a link that connects within this is not reported as not connected
NOT_CONNECTED_FIRST_S = 10.0  # "not connected" again after this, doubling ...
NOT_CONNECTED_MAX_S = 60.0  # ... up to this


def autopilot_heard(host: Host, now: float) -> bool:
    """Whether a message sent now reaches an autopilot we hear (link up, heartbeat fresh)."""
    link, hb = host.autopilot, host.inputs.decoder.last_heartbeat_t
    return bool(link is not None and link.connected and hb is not None
                and now - hb <= host.settings.safety.autopilot_timeout_s)


def thrust_output(host: Host) -> ThrustOutput:
    """The configured sink on the host's autopilot link, as the command/release level."""
    return ThrustOutput(make_sink(host.settings.mavlink), lambda: host.autopilot,
                        lambda now: autopilot_heard(host, now), lambda: host.now())


def bound(link: Link, url: str) -> str:
    """`url`, or for a listening link the address it bound (`udpin:127.0.0.1:PORT`)."""
    if link.local_address is None or link.endpoint.kind not in ("tcpin", "udpin"):
        return url
    host, port = link.local_address
    return f"{link.endpoint.kind}:{host}:{port}"


async def open_links(host: Host) -> tuple[Link, Link]:
    """Open the autopilot link, then the ground station's (messages to `host.dispatch`)."""
    m, guard = host.settings.mavlink, host.guard
    autopilot = await open_link(m.autopilot_url, source_system=m.system_id,
                                source_component=m.component_id,
                                on_message=host.dispatch.tap())
    autopilot.on_connect = host.thrusters.release_again  # a reconnect: release again
    gcs = await open_link(m.gcs_url, source_system=m.system_id,
                          source_component=m.component_id, on_message=host.dispatch.on_gcs,
                          signing_key=guard.key if guard is not None else None,
                          allow_unsigned=guard.allow_unsigned if guard else None)
    if guard is not None:
        guard.attach_link(gcs)
    url = bound(autopilot, m.autopilot_url)
    host.spawn("autopilot link", lambda: watch_autopilot(autopilot, url))
    return autopilot, gcs


async def watch_autopilot(link: Link, url: str) -> None:
    """Say `autopilot URL: not connected, retrying` while the link has no peer (after
    `CONNECT_GRACE_S`, then every `NOT_CONNECTED_FIRST_S` doubling to `NOT_CONNECTED_MAX_S`)
    and `autopilot URL: connected` when it gets one after that."""
    loop = asyncio.get_running_loop()
    await link.wait_connected(CONNECT_GRACE_S)
    said_down = False
    period = NOT_CONNECTED_FIRST_S
    next_say = loop.time()
    while True:  # a supervised task: it ends only when cancelled at stop
        if link.closed:
            await asyncio.sleep(1.0)
        elif link.connected:
            if said_down:
                log.info("autopilot %s: connected", url,
                         extra={"event": "autopilot_connected", "fields": {}})
            said_down = False
            period = NOT_CONNECTED_FIRST_S
            while link.connected:
                await asyncio.sleep(0.5)
            next_say = loop.time() + CONNECT_GRACE_S
        elif loop.time() >= next_say:
            log.warning("autopilot %s: not connected, retrying", url,
                        extra={"event": "autopilot_not_connected",
                               "fields": {"next_s": period}})
            said_down = True
            next_say = loop.time() + period
            period = min(period * 2.0, NOT_CONNECTED_MAX_S)
        else:
            await link.wait_connected(min(max(next_say - loop.time(), 0.1), 1.0))
