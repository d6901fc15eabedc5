"""Command microservice: COMMAND_LONG/COMMAND_INT to 191 → the VehicleControl call → ACK."""

from __future__ import annotations

from typing import Any

from config.settings import Settings
from protocol.mavlink.commands import CommandService
from protocol.mavlink.control_port import ManoeuvreRequest, Refusal
from protocol.mavlink.dialect import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_USER_1,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
)
from protocol.mavlink.frames import new_mavlink


class Control:
    """Records what the commands asked for."""

    def __init__(self) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.texts: list[str] = []
        self.refuse: Refusal | None = None

    def engage(self) -> Refusal | None:
        self.calls.append(("engage",))
        return self.refuse

    def disengage(self, why: str) -> Refusal | None:
        self.calls.append(("disengage", why))
        return None

    def set_mode(self, mode: int) -> Refusal | None:
        self.calls.append(("mode", mode))
        return None

    def mode(self) -> int:
        return 2

    def set_target(self, frame: str, value: float, velocity: float | None = None
                   ) -> Refusal | None:
        self.calls.append(("target", frame, value))
        return self.refuse

    def start_manoeuvre(self, request: ManoeuvreRequest) -> Refusal | None:
        self.calls.append(("manoeuvre", request))
        return self.refuse

    def stop_manoeuvre(self) -> Refusal | None:
        self.calls.append(("manoeuvre stop",))
        return None

    def settings(self) -> Settings:
        return Settings()

    def apply_settings(self, settings: Settings) -> Refusal | None:
        return None

    def status_text(self, text: str, severity: int) -> None:
        self.texts.append(text)


GCS = new_mavlink(255, 190)
OURS = new_mavlink(1, 191)


def _long(cmd: int, *p: float, comp: int = 191) -> Any:
    params = [float(x) for x in p] + [0.0] * (7 - len(p))
    msg = GCS.command_long_encode(1, comp, cmd, 0, *params)
    msg.pack(GCS)
    return msg


def _int(cmd: int, frame: int, p1: float, p2: float, z: float = 0.0) -> Any:
    msg = GCS.command_int_encode(1, 191, frame, cmd, 0, 0, p1, p2, 0, 0, 0, 0, z)
    msg.pack(GCS)
    return msg


def _serve(svc: CommandService, msg: Any) -> int | None:
    acks: list[Any] = []
    if not svc.handle(msg, OURS, acks.append):
        return None
    [ack] = acks
    assert ack.target_system == 255 and ack.target_component == 190
    assert ack.command == msg.command
    return int(ack.result)


def test_arm_disarm_mode_and_targets() -> None:
    c = Control()
    svc = CommandService(c)
    assert _serve(svc, _long(MAV_CMD_COMPONENT_ARM_DISARM, 1)) == MAV_RESULT_ACCEPTED
    assert _serve(svc, _long(MAV_CMD_COMPONENT_ARM_DISARM, 0)) == MAV_RESULT_ACCEPTED
    assert _serve(svc, _long(MAV_CMD_DO_SET_MODE, 1, 3)) == MAV_RESULT_ACCEPTED
    assert _serve(svc, _long(MAV_CMD_DO_CHANGE_ALTITUDE, -2.5, 3)) == MAV_RESULT_ACCEPTED
    assert _serve(svc, _long(MAV_CMD_DO_CHANGE_ALTITUDE, 4.0, 1)) == MAV_RESULT_ACCEPTED
    assert _serve(svc, _long(MAV_CMD_DO_CHANGE_ALTITUDE, 3.0, 10)) == MAV_RESULT_ACCEPTED
    assert _serve(svc, _int(MAV_CMD_DO_CHANGE_ALTITUDE, 11, 2.0, 0)) == MAV_RESULT_ACCEPTED
    assert c.calls == [("engage",), ("disengage", "operator"), ("mode", 3),
                       ("target", "depth", 2.5), ("target", "depth", 4.0),
                       ("target", "altitude", 3.0), ("target", "altitude", 2.0)]
    assert c.texts == []


def test_refusals_each_with_a_statustext() -> None:
    c = Control()
    svc = CommandService(c)
    assert _serve(svc, _long(31000)) == MAV_RESULT_UNSUPPORTED
    assert _serve(svc, _long(MAV_CMD_DO_SET_MODE, 1, 9)) == MAV_RESULT_DENIED
    assert _serve(svc, _long(MAV_CMD_DO_CHANGE_ALTITUDE, 2.0, 5)) == MAV_RESULT_DENIED
    assert _serve(svc, _long(MAV_CMD_COMPONENT_ARM_DISARM, 2)) == MAV_RESULT_DENIED
    c.refuse = Refusal("temporarily_rejected", "cannot engage: depth_stale")
    assert _serve(svc, _long(MAV_CMD_COMPONENT_ARM_DISARM, 1)) == MAV_RESULT_TEMPORARILY_REJECTED
    c.refuse = Refusal("denied", "depth 99.00 m outside [0, 20] m")
    assert _serve(svc, _long(MAV_CMD_DO_CHANGE_ALTITUDE, 99.0, 1)) == MAV_RESULT_DENIED
    assert len(c.texts) == 6
    assert c.texts[0] == "command 31000 unsupported"
    assert c.texts[-1].startswith("depth 99.00 m outside")


def test_only_our_component_and_registered_handlers() -> None:
    c = Control()
    svc = CommandService(c)
    assert _serve(svc, _long(MAV_CMD_COMPONENT_ARM_DISARM, 1, comp=1)) is None  # autopilot's
    seen: list[Any] = []

    def start(req: Any) -> Refusal | None:
        seen.append(req.params[0])
        return None

    def broken(req: Any) -> Refusal | None:
        raise ValueError("bug")

    svc.register(300, start)
    svc.register(193, broken)
    assert _serve(svc, _long(300, 2)) == MAV_RESULT_ACCEPTED and seen == [2.0]
    assert _serve(svc, _long(193, 1)) == MAV_RESULT_FAILED
    assert svc.counts == {"accepted": 1, "refused": 0, "unsupported": 0, "failed": 1}


def test_a_polled_unknown_command_is_acked_each_time_but_said_once_a_minute() -> None:
    c = Control()
    now = [0.0]
    svc = CommandService(c, clock=lambda: now[0])
    for _ in range(5):  # MAVProxy polls MAV_CMD_GET_HOME_POSITION (410) every few seconds
        assert _serve(svc, _long(410)) == MAV_RESULT_UNSUPPORTED
        now[0] += 3.0
    assert c.texts == ["command 410 unsupported"]
    assert _serve(svc, _long(411)) == MAV_RESULT_UNSUPPORTED  # another command: said
    now[0] += 60.0
    assert _serve(svc, _long(410)) == MAV_RESULT_UNSUPPORTED
    assert c.texts == ["command 410 unsupported", "command 411 unsupported",
                       "command 410 unsupported"]
    assert svc.counts["unsupported"] == 7


def test_a_broadcast_command_is_left_to_the_component_that_serves_it() -> None:
    # MAVProxy polls MAV_CMD_GET_HOME_POSITION (410) addressed to component 0 (everyone):
    # the autopilot answers it; Fathom neither ACKs nor says anything (docs/ground-station.md)
    c = Control()
    svc = CommandService(c)
    for _ in range(3):
        assert _serve(svc, _long(410, comp=0)) is None
    assert c.texts == [] and svc.counts["unsupported"] == 0
    assert _serve(svc, _long(410)) == MAV_RESULT_UNSUPPORTED  # addressed to 191: answered
    assert c.texts == ["command 410 unsupported"]


def test_the_identification_manoeuvre_command() -> None:
    """MAV_CMD_USER_1: zeros take the documented defaults, each parameter outside its range
    is DENIED naming it, and the vehicle's own refusal passes through with its reason."""
    c = Control()
    svc = CommandService(c)
    assert _serve(svc, _long(MAV_CMD_USER_1, 1)) == MAV_RESULT_ACCEPTED
    assert _serve(svc, _long(MAV_CMD_USER_1, 2, 120, 3, 6, 20, 60, 7)) == MAV_RESULT_ACCEPTED
    assert _serve(svc, _long(MAV_CMD_USER_1, 0)) == MAV_RESULT_ACCEPTED
    assert c.calls == [("manoeuvre", ManoeuvreRequest("prbs", 600.0, 2.0, 8.0, 10.0, 90.0, 1)),
                       ("manoeuvre", ManoeuvreRequest("chirp", 120.0, 3.0, 6.0, 20.0, 60.0, 7)),
                       ("manoeuvre stop",)]
    assert _serve(svc, _long(MAV_CMD_USER_1, 3)) == MAV_RESULT_DENIED
    assert _serve(svc, _long(MAV_CMD_USER_1, 1, 99999)) == MAV_RESULT_DENIED
    assert _serve(svc, _long(MAV_CMD_USER_1, 1, 60, 5, 4)) == MAV_RESULT_DENIED
    assert _serve(svc, _long(MAV_CMD_USER_1, 1, 60, 2, 8, 50, float("nan"))) == \
        MAV_RESULT_DENIED
    assert c.texts == ["manoeuvre: param1 3: 0 stop,1 prbs,2 chirp",
                       "manoeuvre: duration 99999 not in 1..7200",
                       "manoeuvre: need band top<bottom, level min<=max",
                       "manoeuvre: level max nan not in 1..100"]
    c.refuse = Refusal("temporarily_rejected", "engage first: the manoeuvre flies engaged")
    assert _serve(svc, _long(MAV_CMD_USER_1, 1)) == MAV_RESULT_TEMPORARILY_REJECTED
    assert c.texts[-1] == "engage first: the manoeuvre flies engaged"
