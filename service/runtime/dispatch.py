"""Dispatch: every message of the two links to where it is served.

The autopilot link feeds `Inputs` (a failure there is a fault: our view of the vehicle is
broken), wakes a depth-synchronised tick, serves commands to 191 (signed when a key is set:
the autopilot's router forwards anyone's frames), counts the rate ACKs and hears a ground
station behind the router. The ground-station link serves commands, then the plugged message
handlers; a handler that raises is logged and counted only — a malformed ground-station
message must not be able to drop the vehicle.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from config.types import Reason
from protocol.mavlink.autopilot import AutopilotTap
from protocol.mavlink.dialect import MAV_TYPE_GCS
from service.runtime.host import Host, MessageHandler

log = logging.getLogger("fathom.runtime")


class Dispatch:
    """The links' `on_message`, the plugged handlers and the ground station's liveness."""

    def __init__(self, host: Host) -> None:
        self.host = host
        self.handlers: dict[str, list[MessageHandler]] = {}
        self.autopilot_handlers: dict[str, list[MessageHandler]] = {}
        self.routed_handlers: dict[str, list[MessageHandler]] = {}
        self.handler_errors = 0
        self.gcs_last_heard: float | None = None
        self._tap: AutopilotTap | None = None

    def on_message(self, kind: str, handler: MessageHandler) -> None:
        """Serve messages of type `kind` ("*": all) from the ground-station link."""
        self.handlers.setdefault(kind, []).append(handler)

    def on_autopilot_message(self, kind: str, handler: MessageHandler) -> None:
        """Also hand the autopilot's own messages of type `kind` to `handler` (decoded)."""
        self.autopilot_handlers.setdefault(kind, []).append(handler)

    def on_any_autopilot_message(self, kind: str, handler: MessageHandler) -> None:
        """Hand every message of type `kind` the autopilot link carries, whoever sent it
        (the autopilot routes other parties' messages to us), to `handler`."""
        self.routed_handlers.setdefault(kind, []).append(handler)

    def _record(self, msg: Any) -> None:
        if self.host.recorder is not None:
            self.host.recorder.message(msg.get_msgbuf())

    def tap(self) -> AutopilotTap:
        """The autopilot link's `on_message`: protocol decodes first, the measurement goes to
        the tick's buffer, the message on to `autopilot_served`."""
        host = self.host
        return AutopilotTap(host.inputs.decoder, host.now, host.inputs.buffer.put,
                            self.autopilot_served, self._autopilot_broke)

    def on_autopilot(self, msg: Any) -> None:
        """A message from the autopilot link, through the same tap the link uses."""
        if self._tap is None:
            self._tap = self.tap()
        self._tap(msg)

    def _autopilot_broke(self, msg: Any, exc: BaseException) -> None:
        self._record(msg)
        self.host.supervisor.fault("autopilot inputs", exc)  # our view is broken: fail safe

    def autopilot_served(self, msg: Any, now: float) -> None:
        """A decoded autopilot message: recorded; wakes a depth-synchronised tick; commands
        to 191 served (signed when a key is set); rate ACKs counted; a ground station
        behind the router heard."""
        host = self.host
        self._record(msg)
        kind = msg.get_type()
        if kind == host.inputs.decoder.depth_message:
            host.scheduler.depth_arrived.set()
        for handler in self.routed_handlers.get(kind, ()):
            handler(msg, now)
        for handler in self.autopilot_handlers.get(kind, ()):
            m = host.settings.mavlink
            if (msg.get_srcSystem(), msg.get_srcComponent()) == \
                    (m.system_id, m.autopilot_component_id):
                handler(msg, now)
        guard = host.guard
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            link = host.autopilot
            assert link is not None
            send: Callable[[Any], None] = link.send
            if guard is not None and host.commands.for_us(msg):
                # the autopilot's router forwards anyone's frames to 191: with a key, a
                # command through it must be signed like one on the ground-station link
                why = guard.verify(msg.get_msgbuf(), msg.get_srcSystem(),
                                   msg.get_srcComponent())
                if why is not None:
                    guard.refuse(why)  # counted; told by the ground-station services
                    return

                def send(reply: Any) -> None:
                    guard.send_signed(link, reply)
            host.commands.handle(msg, link.mav, send)
        elif kind == "COMMAND_ACK" and host.rates.is_ack(msg):
            pass
        elif self.is_gcs_heartbeat(msg) and (guard is None or guard.verify(
                msg.get_msgbuf(), msg.get_srcSystem(), msg.get_srcComponent()) is None):
            self.gcs_last_heard = now  # a ground station behind the autopilot's router

    def is_gcs_heartbeat(self, msg: Any) -> bool:
        """A HEARTBEAT of type GCS from `[mavlink].gcs_system_id` (any system when 0): the
        only thing that says the ground station is there — a radio's RADIO_STATUS or
        another vehicle's heartbeat does not (the caller checks the signature)."""
        if msg.get_type() != "HEARTBEAT" or msg.type != MAV_TYPE_GCS:
            return False
        want = self.host.settings.mavlink.gcs_system_id
        return not want or msg.get_srcSystem() == want

    def on_gcs(self, msg: Any) -> None:
        """A message from the ground-station link."""
        host = self.host
        now = host.now()
        self._record(msg)
        if self.is_gcs_heartbeat(msg) and (host.guard is None or msg.get_signed()):
            self.gcs_last_heard = now  # signed: the link's decoder checked key and replay
        assert host.gcs is not None
        try:
            if host.commands.handle(msg, host.gcs.mav, host.gcs.send):
                return
            for handler in self.handlers.get(msg.get_type(), []) + self.handlers.get("*", []):
                if handler(msg, now):
                    return
        except Exception:
            self.handler_errors += 1
            log.exception("handler for %s raised", msg.get_type())

    def gcs_fault(self, now: float) -> int:
        """`Reason.GCS_LOST` once a heard ground station is silent for `gcs_timeout_s`."""
        last = self.gcs_last_heard
        if last is not None and now - last > self.host.settings.safety.gcs_timeout_s:
            return int(Reason.GCS_LOST)
        return 0
