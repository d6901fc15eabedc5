"""Command microservice of component 191: COMMAND_LONG / COMMAND_INT → COMMAND_ACK.

Built in (INTERFACES §2): `MAV_CMD_COMPONENT_ARM_DISARM` (param1 1 engage / 0 disengage the
vertical controller), `MAV_CMD_DO_SET_MODE` (param2 = custom mode 0 off, 1 depth-simple,
2 depth-precise, 3 altitude, 4 formation), `MAV_CMD_DO_CHANGE_ALTITUDE` (param1 value, param2 frame:
GLOBAL_RELATIVE_ALT = −depth, GLOBAL_TERRAIN_ALT = altitude above the floor, LOCAL_NED =
depth; in COMMAND_INT the message's own frame field counts when param2 is 0),
`MAV_CMD_USER_1` (the identification manoeuvre: `manoeuvre_request`), `MAV_CMD_USER_2` (join
formation: param1 the leader's position in `[formation].fleet`, 0 keeps it; param2 the
offset m, NaN keeps it; docs/formation.md). Anyone may add
a command with `register(command_id, handler)` — the mission service registers
`MAV_CMD_MISSION_START` and `MAV_CMD_DO_PAUSE_CONTINUE` this way, the runtime the surface
calibration. A handler gets a `CommandRequest` and returns None (ACCEPTED) or a `Refusal`
whose kind picks the ACK result. Unknown commands get UNSUPPORTED. Every refusal is also said
in a STATUSTEXT (through `VehicleControl.status_text`). A handler that raises is FAILED.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from config.types import Severity
from protocol.mavlink.control_port import ManoeuvreRequest, Refusal, VehicleControl
from protocol.mavlink.defaults import MANOEUVRE_DEFAULTS
from protocol.mavlink.dialect import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_USER_1,
    MAV_CMD_USER_2,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    MAV_FRAME_LOCAL_NED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
)
from protocol.mavlink.identity import fit

log = logging.getLogger("fathom.commands")


RESULTS = {"denied": MAV_RESULT_DENIED, "temporarily_rejected": MAV_RESULT_TEMPORARILY_REJECTED,
           "failed": MAV_RESULT_FAILED, "unsupported": MAV_RESULT_UNSUPPORTED}


LEADER_MAX, OFFSET_MAX_M = 64, 1000.0  # [formation].leader and offset_m's ranges
MODES = (0, 1, 2, 3, 4)  # Fathom custom modes (INTERFACES §2; 4 formation, docs/formation.md)


@dataclass(frozen=True)
class CommandRequest:
    """One command as a handler sees it, whichever message carried it."""

    command: int
    params: tuple[float, float, float, float, float, float, float]  # param1..7 (x, y as
    # floats for COMMAND_INT: x·1e-7, y·1e-7 as the spec scales them, z as is)
    frame: int | None  # COMMAND_INT's frame field; None for COMMAND_LONG
    source_system: int
    source_component: int
    confirmation: int = 0


Handler = Callable[[CommandRequest], Refusal | None]


def target_frame(req: CommandRequest) -> tuple[str, float] | Refusal:
    """DO_CHANGE_ALTITUDE's (depth|altitude, value) from param1 and the frame (param2, or the
    COMMAND_INT frame field when param2 is 0)."""
    value, p2 = req.params[0], req.params[1]
    frame = int(p2) if math.isfinite(p2) and p2 == int(p2) and p2 != 0 else (
        req.frame if req.frame is not None else MAV_FRAME_GLOBAL)
    if not math.isfinite(value):
        return Refusal("denied", f"change altitude: value {value!r} is not a number")
    if frame in (MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        return "depth", -value
    if frame == MAV_FRAME_LOCAL_NED:
        return "depth", value
    if frame in (MAV_FRAME_GLOBAL_TERRAIN_ALT, MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
        return "altitude", value
    return Refusal("denied", f"change altitude: frame {frame} unsupported (1, 3 or 10)")


UNSUPPORTED_REPEAT_S = 60.0  # an unknown command is said once a minute, ACKed every time


class CommandService:
    """Answers commands addressed to (system_id, component_id) with a COMMAND_ACK."""

    def __init__(self, control: VehicleControl, system_id: int = 1,
                 component_id: int = 191,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.control = control
        self._clock = clock
        self._unsupported_said: dict[int, float] = {}
        self.system_id, self.component_id = system_id, component_id
        self.handlers: dict[int, Handler] = {
            MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            MAV_CMD_DO_SET_MODE: self._set_mode,
            MAV_CMD_DO_CHANGE_ALTITUDE: self._change_altitude,
            MAV_CMD_USER_1: self._manoeuvre,
            MAV_CMD_USER_2: self._formation,
        }
        self.counts: dict[str, int] = {"accepted": 0, "refused": 0, "unsupported": 0,
                                       "failed": 0}

    def register(self, command: int, handler: Handler) -> None:
        """Serve `command` with `handler` (replaces a previous one)."""
        self.handlers[command] = handler

    # -- the message side ------------------------------------------------------------------
    def for_us(self, msg: Any) -> bool:
        """A command addressed to our component (broadcast system ids too)."""
        return bool(msg.target_component == self.component_id
                    and msg.target_system in (0, self.system_id))

    @staticmethod
    def request(msg: Any) -> CommandRequest:
        """The request a COMMAND_LONG or COMMAND_INT carries."""
        if msg.get_type() == "COMMAND_INT":
            params = (float(msg.param1), float(msg.param2), float(msg.param3),
                      float(msg.param4), msg.x * 1e-7, msg.y * 1e-7, float(msg.z))
            frame: int | None = int(msg.frame)
            confirmation = 0
        else:
            params = (float(msg.param1), float(msg.param2), float(msg.param3),
                      float(msg.param4), float(msg.param5), float(msg.param6),
                      float(msg.param7))
            frame, confirmation = None, int(msg.confirmation)
        return CommandRequest(int(msg.command), params, frame, msg.get_srcSystem(),
                              msg.get_srcComponent(), confirmation)

    def handle(self, msg: Any, mav: Any, send: Callable[[Any], None]) -> bool:
        """Serve one COMMAND_LONG/COMMAND_INT for us and send the ACK through `send`
        (encoded with `mav`, the link's encoder); False when the message is not ours."""
        if msg.get_type() not in ("COMMAND_LONG", "COMMAND_INT") or not self.for_us(msg):
            return False
        req = self.request(msg)
        result = self.execute(req)
        send(mav.command_ack_encode(req.command, result, 0, 0, req.source_system,
                                    req.source_component))
        return True

    def execute(self, req: CommandRequest) -> int:
        """Run the handler of `req.command`; the MAV_RESULT, refusals said in a STATUSTEXT."""
        handler = self.handlers.get(req.command)
        if handler is None:
            self.counts["unsupported"] += 1
            # ground stations poll some commands (MAVProxy: 410 every few seconds); the ACK
            # answers each, the operator is told once a minute per command
            now, said = self._clock(), self._unsupported_said.get(req.command)
            if said is None or now - said >= UNSUPPORTED_REPEAT_S:
                self._unsupported_said[req.command] = now
                self.control.status_text(f"command {req.command} unsupported",
                                         Severity.WARNING)
            return MAV_RESULT_UNSUPPORTED
        try:
            refusal = handler(req)
        except Exception as exc:  # a handler bug must not take the link down
            log.exception("command %d handler raised", req.command)
            refusal = Refusal("failed", f"command {req.command} failed: {type(exc).__name__}")
        if refusal is None:
            self.counts["accepted"] += 1
            return MAV_RESULT_ACCEPTED
        self.counts["failed" if refusal.kind == "failed" else "refused"] += 1
        self.control.status_text(fit(refusal.text), Severity.WARNING)
        return RESULTS[refusal.kind]

    # -- the built-in commands -------------------------------------------------------------
    def _arm_disarm(self, req: CommandRequest) -> Refusal | None:
        p1 = req.params[0]
        if p1 == 1:
            return self.control.engage()
        if p1 == 0:
            return self.control.disengage("operator")
        return Refusal("denied", f"arm/disarm: param1 must be 0 or 1, got {p1:g}")

    def _set_mode(self, req: CommandRequest) -> Refusal | None:
        mode = req.params[1]
        if not math.isfinite(mode) or mode != int(mode) or int(mode) not in MODES:
            return Refusal("denied", f"mode {mode:g} unknown (0 off,1,2,3,4)")
        return self.control.set_mode(int(mode))

    def _change_altitude(self, req: CommandRequest) -> Refusal | None:
        target = target_frame(req)
        if isinstance(target, Refusal):
            return target
        frame, value = target
        return self.control.set_target("altitude" if frame == "altitude" else "depth", value)

    def _formation(self, req: CommandRequest) -> Refusal | None:
        lead, offset = req.params[0], req.params[1]
        if not (math.isfinite(lead) and lead == int(lead) and 0 <= lead <= LEADER_MAX):
            return Refusal("denied", f"formation: leader {lead:g} not 0 (keep) or 1..64")
        if not (math.isnan(offset) or abs(offset) <= OFFSET_MAX_M):
            return Refusal("denied", f"formation: offset {offset:g} beyond ±1000 m")
        return self.control.join_formation(int(lead) or None,
                                           None if math.isnan(offset) else offset)

    def _manoeuvre(self, req: CommandRequest) -> Refusal | None:
        action = req.params[0]
        if action == 0:
            return self.control.stop_manoeuvre()
        request = manoeuvre_request(req)
        if isinstance(request, Refusal):
            return request
        return self.control.start_manoeuvre(request)


MANOEUVRE_LIMITS = ((1.0, 7200.0), (0.0, 6000.0), (0.1, 6000.0), (1.0, 100.0), (1.0, 100.0),
                    (0.0, 1e6))
MANOEUVRE_NAMES = ("duration", "band top", "band bottom", "level min", "level max", "seed")


def manoeuvre_request(req: CommandRequest) -> ManoeuvreRequest | Refusal:
    """MAV_CMD_USER_1: param1 1 PRBS / 2 chirp (0 stops, handled by the caller), param2
    duration s, param3/4 band top/bottom m, param5/6 level min/max rpm %, param7 seed; a 0
    takes the default, anything else outside its range is DENIED, naming the parameter."""
    kind = {1.0: "prbs", 2.0: "chirp"}.get(req.params[0])
    if kind is None:
        return Refusal("denied", f"manoeuvre: param1 {req.params[0]:g}: 0 stop,1 prbs,2 chirp")
    values = []
    for raw, default, (lo, hi), name in zip(req.params[1:], MANOEUVRE_DEFAULTS,
                                             MANOEUVRE_LIMITS, MANOEUVRE_NAMES, strict=True):
        v = default if raw == 0 else raw
        if not (math.isfinite(v) and lo <= v <= hi):
            return Refusal("denied", fit(f"manoeuvre: {name} {raw:g} not in {lo:g}..{hi:g}"))
        values.append(v)
    duration, top, bottom, level_lo, level_hi, seed = values
    if not top < bottom or not level_lo <= level_hi:
        return Refusal("denied", "manoeuvre: need band top<bottom, level min<=max")
    return ManoeuvreRequest("prbs" if kind == "prbs" else "chirp", duration, top, bottom,
                            level_lo, level_hi, int(seed))
