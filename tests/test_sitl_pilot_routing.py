"""The SITL's pilot-input routing and RC_CHANNELS in-process (issue #16): like ArduPilot, it
passes on another system's MANUAL_CONTROL and component-0 RC override (Fathom hears a second
ground station's stick), not its own system's nor an override to component 1; RC_CHANNELS
reports the input driving channel 3 now, neutral otherwise."""

from __future__ import annotations

from typing import Any

from config.settings import Settings
from protocol.mavlink.frames import new_mavlink
from sim.autopilot import SitlAutopilot, SitlOptions, _default_world
from sim.faults import FaultSet

GCS = new_mavlink(255, 190)
FATHOM = new_mavlink(1, 191)
DECODER = new_mavlink()


def wire(mav: Any, msg: Any) -> Any:
    """Pack as `mav` and decode: the message as the autopilot receives it."""
    return DECODER.decode(bytearray(msg.pack(mav)))


def make() -> SitlAutopilot:
    return SitlAutopilot(Settings(), _default_world(), FaultSet(()), SitlOptions(armed=True))


def test_another_systems_stick_is_routed_and_our_own_or_the_autopilots_is_not() -> None:
    ap = make()
    assert ap.routes(wire(GCS, GCS.manual_control_encode(1, 0, 0, 500, 0, 0)))
    assert ap.routes(wire(GCS, GCS.rc_channels_override_encode(1, 0, 0, 0, 1500, 0, 0, 0, 0,
                                                               0)))
    assert not ap.routes(wire(GCS, GCS.rc_channels_override_encode(1, 1, 0, 0, 1500, 0, 0, 0,
                                                                   0, 0)))
    assert not ap.routes(wire(GCS, GCS.manual_control_encode(7, 0, 0, 500, 0, 0)))
    assert not ap.routes(wire(FATHOM, FATHOM.manual_control_encode(1, 0, 0, 500, 0, 0)))
    assert ap.routes(wire(GCS, GCS.command_long_encode(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)))


def rc3(ap: SitlAutopilot, seconds: float, stick: Any = None) -> list[int]:
    """Channel 3 of the RC_CHANNELS sent over `seconds`, `stick` sent at 10 Hz meanwhile."""
    out = []
    for k in range(round(seconds / 0.01)):
        if stick is not None and k % 10 == 0:
            ap.handle(wire(GCS, stick))
        ap.advance(0.01)
        out += [m.chan3_raw for m in (wire(ap.mav, x) for x in ap.outgoing())
                if m.get_type() == "RC_CHANNELS"]
    return out


def test_rc_channels_report_the_input_that_drives_channel_3_and_neutral_without() -> None:
    ap = make()
    idle = rc3(ap, 1.0)
    assert len(idle) >= 2 and set(idle) == {1500}  # 2 Hz, nothing drives it
    up = GCS.rc_channels_override_encode(1, 1, 0, 0, 1700, 0, 0, 0, 0, 0)
    assert set(rc3(ap, 1.0, up)) == {1700}
    neutral = GCS.manual_control_encode(1, 0, 0, 500, 0, 0)
    assert rc3(ap, 1.0, neutral)[-1] == 1500  # the latest input wins
    assert set(rc3(ap, 1.0, up)) == {1700}
    assert rc3(ap, 2.0)[-1] == 1500  # held RC_OVERRIDE_TIME (0.5 s), then neutral
