"""The demo tells what the vehicle said, in order and once (issue #15): the SITL's failsafe
disarm, then the re-arm, then the engage — not a bare "engage: accepted" followed by stale
refusals."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

from protocol.mavlink.dialect import MAV_MODE_FLAG_SAFETY_ARMED
from service.demo.narrate import Narrator, armed


@dataclass
class Heard:
    heartbeat: Any = None
    texts: list[str] = field(default_factory=list)


def _hb(is_armed: bool) -> Any:
    return SimpleNamespace(base_mode=MAV_MODE_FLAG_SAFETY_ARMED if is_armed else 0)


def test_the_failsafe_disarm_the_rearm_and_the_engage_are_told_in_order() -> None:
    autopilot, service = Heard(_hb(True)), Heard(texts=["ready"])
    out: list[str] = []
    narrator = Narrator([("autopilot", autopilot, True), ("service", service, False)],
                        out.append)
    narrator.tell()  # armed at first sight (the SITL started --arm): nothing to say of it
    assert out == ["  service: ready"]
    autopilot.texts += ["Lost manual control", "Disarming motors"]
    autopilot.heartbeat = _hb(False)
    narrator.tell()
    out.append("  arm the autopilot (as its pilot): accepted")  # the demo's own line
    autopilot.heartbeat = _hb(True)
    service.texts.append("cannot engage: autopilot_disarmed")
    narrator.tell()
    out.append("  engage: accepted")
    narrator.tell()  # nothing new: nothing said twice
    assert out == ["  service: ready",
                   "  autopilot: Lost manual control", "  autopilot: Disarming motors",
                   "  autopilot: disarmed (its heartbeat)",
                   "  arm the autopilot (as its pilot): accepted",
                   "  autopilot: armed (its heartbeat)",
                   "  service: cannot engage: autopilot_disarmed",
                   "  engage: accepted"]


def test_a_disarmed_autopilot_at_first_sight_is_said() -> None:
    autopilot = Heard(_hb(False))
    out: list[str] = []
    Narrator([("autopilot", autopilot, True)], out.append).tell()
    assert out == ["  autopilot: disarmed (its heartbeat)"]
    assert armed(None) is None and armed(_hb(True)) is True
