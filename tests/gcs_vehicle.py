"""A stand-in Fathom component for `fathom gcs` tests: the real GCS microservices on a real
link, behind a minimal VehicleControl (no control core, no autopilot).

Run as `python tests/gcs_vehicle.py --gcs-url udpout:127.0.0.1:P --state DIR [--key FILE]`.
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
from protocol.mavlink.control_port import Refusal
from protocol.mavlink.gcs_services import GcsServices, load_parameters, signing_guard
from protocol.mavlink.link import open_link
from protocol.mavlink.messages import statustext_frames
from service.core.profile import ProfileRunner

ACK = {"denied": 2, "temporarily_rejected": 1, "failed": 4, "unsupported": 3}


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
        if cmd == 400:
            refusal = control.engage() if params[0] == 1 else control.disengage("operator")
        elif cmd == 186:
            frame = "altitude" if params[1] == 10 else "depth"
            refusal = control.set_target(frame, params[0])
        elif cmd == 176:
            refusal = control.set_mode(int(params[1]))
        elif cmd in services.COMMANDS:
            refusal = services.command(cmd, params, now)
        else:
            refusal = Refusal("unsupported", f"command {cmd} unsupported")
        if refusal is not None:
            control.status_text(refusal.text, 4)
        link.send(link.mav.command_ack_encode(cmd, 0 if refusal is None else ACK[refusal.kind],
                                              0, 0, msg.get_srcSystem(),  # type: ignore[attr-defined]
                                              msg.get_srcComponent()))  # type: ignore[attr-defined]

    link = await open_link(a.gcs_url, source_system=1, source_component=191,
                           on_message=on_message,
                           signing_key=guard.key if guard else None,
                           allow_unsigned=guard.allow_unsigned if guard else None)
    if guard is not None:
        guard.attach_link(link)
    control.link = link
    services = GcsServices(link.mav, link.send, control, runner, persisted, guard)
    last_hb = 0.0
    while True:
        now = time.monotonic()
        if now - last_hb >= 1.0:
            last_hb = now
            status = 4 if control.engaged else 3
            link.send(link.mav.heartbeat_encode(18, 8, 0, control.live_mode, status))
        services.poll(now, None)
        await asyncio.sleep(0.05)


if __name__ == "__main__":
    asyncio.run(main())
