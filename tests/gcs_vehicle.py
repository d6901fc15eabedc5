"""A stand-in Fathom component for `fathom gcs` tests: the real GCS microservices on a real
link, behind a minimal VehicleControl (no control core, no autopilot).

Run as `python tests/gcs_vehicle.py --gcs-url udpin:127.0.0.1:0 --state DIR [--key FILE]`:
a listening link prints `listening on udpin:127.0.0.1:PORT` (port 0 resolved, as `fathom
sitl` says its own), and `fathom gcs --url udpout:127.0.0.1:PORT` talks to it.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from gcs_fakes import FakeControl

from config.load import load, with_overrides
from protocol.mavlink.commands import RESULTS
from protocol.mavlink.control_port import Refusal
from protocol.mavlink.dialect import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_DO_SET_MODE,
    MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV_RESULT_ACCEPTED,
)
from protocol.mavlink.gcs_services import GcsServices, load_parameters, signing_guard
from protocol.mavlink.identity import heartbeat, statustext_frames
from protocol.mavlink.link import open_link
from service.core.profile import ProfileRunner


class StandIn(FakeControl):
    """FakeControl that speaks: status texts go out as STATUSTEXT; engage is tracked."""

    engaged = False
    live_mode = 2
    link = None

    def status_text(self, text: str, severity: int) -> None:
        super().status_text(text, severity)
        if self.link is not None:
            for frame in statustext_frames(self.link.mav, text, severity, 7):
                self.link.send(frame)

    def engage(self) -> Refusal | None:
        self.engaged = True
        return None

    def disengage(self, why: str) -> Refusal | None:
        self.engaged = False
        return None

    def set_mode(self, mode: int) -> Refusal | None:
        self.live_mode = mode
        return super().set_mode(mode)

    def mode(self) -> int:
        return self.live_mode


async def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gcs-url", required=True)
    ap.add_argument("--state", required=True)
    ap.add_argument("--key", default="")
    a = ap.parse_args()
    settings = with_overrides(load(), {"service.state_dir": a.state,
                                       "mavlink.signing_key_file": a.key})
    settings, persisted, _ = load_parameters(settings)
    control = StandIn(current=settings)
    runner = ProfileRunner()
    guard = signing_guard(settings)
    services: GcsServices | None = None

    def on_message(msg: object) -> None:
        now = time.monotonic()
        assert services is not None
        if services.handle(msg, now) or msg.get_type() != "COMMAND_LONG":  # type: ignore[attr-defined]
            return
        cmd, params = msg.command, [msg.param1, msg.param2]  # type: ignore[attr-defined]
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            refusal = control.engage() if params[0] == 1 else control.disengage("operator")
        elif cmd == MAV_CMD_DO_CHANGE_ALTITUDE:
            frame = "altitude" if params[1] == MAV_FRAME_GLOBAL_TERRAIN_ALT else "depth"
            refusal = control.set_target(frame, params[0])
        elif cmd == MAV_CMD_DO_SET_MODE:
            refusal = control.set_mode(int(params[1]))
        elif cmd in services.COMMANDS:
            refusal = services.command(cmd, params, now)
        else:
            refusal = Refusal("unsupported", f"command {cmd} unsupported")
        if refusal is not None:
            control.status_text(refusal.text, 4)
        result = MAV_RESULT_ACCEPTED if refusal is None else RESULTS[refusal.kind]
        link.send(link.mav.command_ack_encode(cmd, result,
                                              0, 0, msg.get_srcSystem(),  # type: ignore[attr-defined]
                                              msg.get_srcComponent()))  # type: ignore[attr-defined]

    link = await open_link(a.gcs_url, source_system=1, source_component=191,
                           on_message=on_message,
                           signing_key=guard.key if guard else None,
                           allow_unsigned=guard.allow_unsigned if guard else None)
    if guard is not None:
        guard.attach_link(link)
    if link.local_address is not None and link.endpoint.kind in ("udpin", "tcpin"):
        host, port = link.local_address
        print(f"listening on {link.endpoint.kind}:{host}:{port}", flush=True)
    control.link = link
    services = GcsServices(link.mav, link.send, control, runner, persisted, guard)
    last_hb = 0.0
    while True:
        now = time.monotonic()
        if now - last_hb >= 1.0:
            last_hb = now
            link.send(heartbeat(link.mav, control.live_mode, control.engaged, False))
        services.poll(now, None)
        await asyncio.sleep(0.05)


if __name__ == "__main__":
    asyncio.run(main())
