"""Thruster sinks: how a command u (rpm %, positive down) reaches the autopilot (INTERFACES §2).

`rc_override`: RC_CHANNELS_OVERRIDE on the throttle channel only, PWM = neutral − u·span/100
(ArduSub: 1500 − 4u, lower PWM descends), every other channel "untouched"; released with 0
(65534 for channels 9–18, the MAVLink "release" of the extension channels).
`manual_control`: MANUAL_CONTROL with x = y = r = 0 and z = 500 − 5u (z < 500 descends);
released by a neutral z = 500, after which the sink stays silent.

`ThrustOutput` is the thruster output as a level: the core's command while active and no
runtime fault is latched, otherwise the release — sent as a burst once the autopilot hears us,
then re-asserted at 1 Hz for a few seconds, and started over whenever the autopilot comes back
(reconnect, heartbeat after a gap, reboot), so a release lost in an outage is sent again. Not
for ever: ArduSub counts every RC override (a release too) and MANUAL_CONTROL as pilot input,
so an endless release would hold off its pilot-input failsafe for the real pilot (and a
neutral z would fight a joystick).

ArduSub takes both only from its GCS system id, so each message is sent with
`link.send_as(msg, sink.source_system, sink.source_component)`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

from config.settings import MavlinkSettings
from config.types import Command
from protocol.mavlink.dialect import mavlink2

UINT16_MAX = 65535          # RC override: leave the channel untouched (channels 1–8)
RELEASE_EXT = 65534         # RC override: release channels 9–18 (0 means untouched there)
GCS_COMPONENT = mavlink2.MAV_COMP_ID_MISSIONPLANNER  # 190, what ground stations send as
CHANNELS = 18
MANUAL_NEUTRAL = 500
RELEASE_REPEATS = 3  # release messages at tick rate once the autopilot hears us (UDP may lose one)
RELEASE_REASSERT_S = 1.0  # then the release is re-asserted this often ...
RELEASE_REASSERTS = 5  # ... this many times (bounded: see the module's docstring)


class Sender(Protocol):
    """What a sink needs of a link (`protocol.mavlink.link.Link`)."""

    def send_as(self, msg: Any, source_system: int, source_component: int) -> None:
        """Send under another source id."""


def _clamp_u(u: float) -> float:
    """u limited to [−100, 100]; NaN is no command."""
    if math.isnan(u):
        return 0.0
    return min(max(u, -100.0), 100.0)


class _GcsSink:
    """What both sinks share: they speak as the GCS (`sink_system_id`, component 190) with
    their own encoder; a sink writes `encode` and `release`."""

    name: str

    def __init__(self, settings: MavlinkSettings) -> None:
        self.settings = settings
        self.source_system = settings.sink_system_id
        self.source_component = GCS_COMPONENT
        self._mav = mavlink2.MAVLink(None, settings.sink_system_id, GCS_COMPONENT)

    def encode(self, u: float) -> Any:
        """The message that commands u."""
        raise NotImplementedError

    def release(self) -> list[Any]:
        """Messages that hand the thrust back to the autopilot (on disengage)."""
        raise NotImplementedError

    def send(self, link: Sender, u: float) -> None:
        """Command u through `link` as the GCS."""
        link.send_as(self.encode(u), self.source_system, self.source_component)

    def send_release(self, link: Sender) -> None:
        """Release through `link` as the GCS."""
        for msg in self.release():
            link.send_as(msg, self.source_system, self.source_component)


class RcOverrideSink(_GcsSink):
    """RC_CHANNELS_OVERRIDE on one throttle channel."""

    name = "rc_override"

    def pwm(self, u: float) -> int:
        """Throttle PWM (µs) for command u: neutral − u·span/100."""
        s = self.settings
        return round(s.pwm_neutral - _clamp_u(u) * s.pwm_span / 100.0)

    def _override(self, value: int) -> Any:
        s = self.settings
        chans = [UINT16_MAX] * 8 + [0] * (CHANNELS - 8)  # untouched, both encodings
        chans[s.throttle_channel - 1] = value
        return self._mav.rc_channels_override_encode(
            s.system_id, s.autopilot_component_id, *chans)

    def encode(self, u: float) -> Any:
        """The message that commands u."""
        return self._override(self.pwm(u))

    def release(self) -> list[Any]:
        """Messages that hand the channel back to the autopilot (on disengage)."""
        ch = self.settings.throttle_channel
        return [self._override(0 if ch <= 8 else RELEASE_EXT)]


class ManualControlSink(_GcsSink):
    """MANUAL_CONTROL with only z (vertical) non-neutral."""

    name = "manual_control"

    @staticmethod
    def z(u: float) -> int:
        """MANUAL_CONTROL z for command u: 500 − 5u, within 0..1000."""
        return round(MANUAL_NEUTRAL - 5.0 * _clamp_u(u))

    def _manual(self, z: int) -> Any:
        return self._mav.manual_control_encode(self.settings.system_id, 0, 0, z, 0, 0)

    def encode(self, u: float) -> Any:
        """The message that commands u."""
        return self._manual(self.z(u))

    def release(self) -> list[Any]:
        """One neutral message; the runtime repeats it a bounded number of times, then stops
        (the autopilot's pilot input ends)."""
        return [self._manual(MANUAL_NEUTRAL)]


Sink = RcOverrideSink | ManualControlSink


def make_sink(settings: MavlinkSettings) -> Sink:
    """The sink the settings select (`mavlink.sink`)."""
    if settings.sink == "manual_control":
        return ManualControlSink(settings)
    return RcOverrideSink(settings)


class ThrustOutput:
    """The sink on the autopilot link as a level: the command, or the bounded release.

    `link()` is the autopilot link (None before it opens), `heard(now)` whether a message
    sent now reaches an autopilot we hear, `clock()` the runtime's monotonic clock."""

    def __init__(self, sink: Sink, link: Callable[[], Sender | None],
                 heard: Callable[[float], bool], clock: Callable[[], float]) -> None:
        self.sink, self.link, self.heard, self.clock = sink, link, heard, clock
        self._release_left = RELEASE_REPEATS  # a fresh start releases what a crash left
        self._reassert_left = RELEASE_REASSERTS
        self._reassert_next = -math.inf

    def release_again(self) -> None:
        """(Re)start the release: RELEASE_REPEATS at tick rate, then RELEASE_REASSERTS at
        1 Hz, counted only while the autopilot is heard (a new command restarts it too)."""
        self._release_left, self._reassert_left = RELEASE_REPEATS, RELEASE_REASSERTS
        self._reassert_next = -math.inf

    def release_now(self) -> None:
        """One release at once, and the level started over (a fault)."""
        link = self.link()
        if link is not None:
            self.sink.send_release(link)
        self.release_again()

    def release_burst(self) -> None:
        """The goodbye: RELEASE_REPEATS releases at once (service stopping)."""
        link = self.link()
        if link is not None:
            for _ in range(RELEASE_REPEATS):
                self.sink.send_release(link)

    def output(self, cmd: Command | None, faults: int) -> None:
        """The command while active and no runtime fault is latched, else the release level."""
        link = self.link()
        if link is None:
            return
        if cmd is not None and cmd.active and not faults:
            self.sink.send(link, cmd.rpm_pct)
            self.release_again()
            return
        now = self.clock()
        heard = self.heard(now)
        if self._release_left > 0 and heard:
            self._release_left -= 1
        elif self._release_left + self._reassert_left > 0 and now >= self._reassert_next:
            if heard and self._release_left == 0:
                self._reassert_left -= 1
        else:
            return
        self.sink.send_release(link)
        self._reassert_next = now + RELEASE_REASSERT_S


def rpm_from_rc_override(msg: Any, channel: int, neutral: int, span: int) -> float | None:
    """Inverse of the rc_override mapping (the SITL side): u from the channel, or None when
    the channel is untouched (UINT16_MAX, or 0 on 9–18) and 0.0 when released."""
    raw = int(getattr(msg, f"chan{channel}_raw"))
    if raw == UINT16_MAX or (channel > 8 and raw == 0):
        return None
    if raw == 0 or raw == RELEASE_EXT:
        return 0.0
    return _clamp_u((neutral - raw) * 100.0 / span)


def rpm_from_manual_control(msg: Any) -> float:
    """Inverse of the manual_control mapping (the SITL side): u = (500 − z)/5."""
    return _clamp_u((MANUAL_NEUTRAL - float(msg.z)) / 5.0)
