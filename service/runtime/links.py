"""The two MAVLink links of `fathom run`: the autopilot's and the ground station's (signed
when configured), opened with component 191's identity; a listening link says the address it
bound, so a port 0 in the config (tests) is told as the port it got, as `fathom sitl` does."""

from __future__ import annotations

from protocol.mavlink.link import Link, open_link
from service.runtime.host import Host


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
    return autopilot, gcs
