"""Throttle sharing: is what the autopilot takes as throttle what Fathom commanded?

ArduSub turns a ground station's MANUAL_CONTROL into overrides of channels 1–6, so a second
ground station with a joystick attached (QGroundControl and Cockpit send neutral sticks
continuously) silently replaces Fathom's channel-3 override: the vertical thrusters sat at
neutral for 10 s while Fathom was engaged. `ThrottleShare` compares the throttle channel the
autopilot reports (`RC_CHANNELS`, after overrides) with the PWMs Fathom sent over the last
`LAG_S`; `FOREIGN_REPORTS` foreign values within `FOREIGN_WINDOW_S` are another controller
on our channel (interleaved with ours, the latest message winning, or alone). Fathom then
yields — it disengages (its thrusters released, the pilot keeps the vehicle) and says who
took the channel: a neutral stick (`NEUTRAL_BAND_US` of neutral) or a pilot's throttle.
A report shows whichever override came last, so Fathom asks RC_CHANNELS out of step with its
tick (`messages.throttle_report_hz`, 7 Hz against 10 Hz): in step (ArduSub's 2 Hz) every
report sampled the same instant of the tick's period, and an override interleaved with ours
at our rate was seen in all of them or in none until the two streams drifted (over 90 s once).
Staying engaged would leave two controllers on one channel and the integral winding up
against a stick it cannot see. Only the rc_override sink is checked (docs/ground-station.md).

The comparison alone is not enough on ArduSub: it sends RC_CHANNELS on Fathom's link right
after handling Fathom's own override, so that link's reports always show Fathom's value while
the thrusters see the mix (measured: 1429…1441 on Fathom's link, 1500 on another). So the
other controller's own messages count too: a MANUAL_CONTROL, or an RC_CHANNELS_OVERRIDE that
sets the throttle channel, arriving on the autopilot link is never ours (Fathom never hears
what it sends) — ArduSub routes them to Fathom because they target its system id.
`FOREIGN_REPORTS` of either within `FOREIGN_WINDOW_S` are the verdict.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from config.settings import MavlinkSettings
from config.types import Severity
from service.core.tick import TickOutput
from service.runtime.host import Host, PluginBase

UINT16_MAX = 65535  # RC_CHANNELS_OVERRIDE: this channel untouched
LAG_S = 2.0  # a commanded PWM may show in RC_CHANNELS this late (2 Hz stream, a loaded link)
TOLERANCE_US = 12  # |reported − commanded| within this is ours
FOREIGN_REPORTS = 3  # this many foreign reports ...
FOREIGN_WINDOW_S = 3.0  # ... within this long are a verdict: a stick interleaved with our
# overrides shows in every other report at ArduSub's 2 Hz (the latest message wins), one or
# two stray reports are not enough
NEUTRAL_BAND_US = 25  # a foreign throttle this close to neutral is a neutral stick


@dataclass(frozen=True)
class Verdict:
    """Another source holds the throttle channel: its PWM and whether it is a neutral stick."""

    pwm: int
    neutral: bool

    def text(self, channel: int) -> str:
        """What the operator is told (≤ 50 characters)."""
        if self.neutral:
            return f"RC{channel} held neutral by another GCS: yielding"
        return f"pilot throttle RC{channel} {self.pwm} us: yielding"


class ThrottleShare:
    """Fathom's commanded PWMs against the throttle the autopilot reports; pure."""

    def __init__(self, settings: MavlinkSettings) -> None:
        self.settings = settings
        self._sent: deque[tuple[float, int]] = deque()
        self._foreign: deque[tuple[float, int]] = deque()
        self.verdicts = 0

    def commanded(self, now: float, pwm: int | None) -> None:
        """The PWM Fathom sent this tick, or None while released (nothing to compare)."""
        if pwm is None:
            self._sent.clear()
            self._foreign.clear()
            return
        self._sent.append((now, pwm))
        while self._sent and self._sent[0][0] < now - LAG_S:
            self._sent.popleft()

    def foreign_input(self, now: float, pwm: int) -> Verdict | None:
        """Another controller's input message for the throttle, as the PWM it asks for; a
        verdict once `FOREIGN_REPORTS` came within `FOREIGN_WINDOW_S` while we command."""
        if not self._sent or now - self._sent[-1][0] > LAG_S:
            self._foreign.clear()
            return None
        return self._foreign_seen(now, pwm)

    def _foreign_seen(self, now: float, pwm: int) -> Verdict | None:
        while self._foreign and self._foreign[0][0] < now - FOREIGN_WINDOW_S:
            self._foreign.popleft()
        self._foreign.append((now, pwm))
        if len(self._foreign) < FOREIGN_REPORTS:
            return None
        neutral = abs(pwm - self.settings.pwm_neutral) <= NEUTRAL_BAND_US  # the latest says
        self._foreign.clear()
        self._sent.clear()
        self.verdicts += 1
        return Verdict(pwm, neutral)

    def reported(self, now: float, pwm: int) -> Verdict | None:
        """The autopilot's throttle channel now; a verdict once `FOREIGN_REPORTS` foreign
        values came within `FOREIGN_WINDOW_S` (then the watch starts over), else None."""
        if not self._sent or now - self._sent[-1][0] > LAG_S:
            self._foreign.clear()
            return None
        lo = min(p for _, p in self._sent) - TOLERANCE_US
        hi = max(p for _, p in self._sent) + TOLERANCE_US
        if lo <= pwm <= hi:
            return None
        return self._foreign_seen(now, pwm)


def input_pwm(settings: MavlinkSettings, msg: Any) -> int | None:
    """The throttle PWM another controller's MANUAL_CONTROL or RC_CHANNELS_OVERRIDE asks
    for (MANUAL_CONTROL z: 500 neutral, 1000 full up, as ArduSub maps it); None when the
    message does not touch the throttle."""
    if msg.get_type() == "MANUAL_CONTROL":
        z = getattr(msg, "z", None)
        if not isinstance(z, int) or getattr(msg, "target", None) != settings.system_id:
            return None
        return round(settings.pwm_neutral + (z - 500) * settings.pwm_span / 500.0)
    pwm = getattr(msg, f"chan{settings.throttle_channel}_raw", None)
    if not isinstance(pwm, int) or pwm in (0, UINT16_MAX) or \
            getattr(msg, "target_system", None) != settings.system_id:
        return None
    return pwm


def commanded_pwm(settings: MavlinkSettings, out: TickOutput) -> int | None:
    """The throttle PWM the rc_override sink sends for this tick's command (None: released)."""
    cmd = out.command
    if not cmd.active or math.isnan(cmd.rpm_pct):
        return None
    u = min(max(cmd.rpm_pct, -100.0), 100.0)
    return round(settings.pwm_neutral - u * settings.pwm_span / 100.0)


class ThrottleWatch(PluginBase):
    """The plug-in: each tick's command in, each RC_CHANNELS in, a verdict disengages."""

    name = "throttle_watch"

    def __init__(self) -> None:
        self.share: ThrottleShare | None = None
        self.host: Host | None = None
        self.last: str | None = None

    def install(self, host: Host) -> None:
        """Watch only where it means something: the rc_override sink."""
        self.host = host
        if host.settings.mavlink.sink != "rc_override":
            return
        self.share = ThrottleShare(host.settings.mavlink)
        host.add_tick_hook(self.name, self._tick)
        host.dispatch.on_autopilot_message("RC_CHANNELS", self._rc_channels)
        for kind in ("MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"):
            host.dispatch.on_any_autopilot_message(kind, self._foreign_input)

    def _tick(self, now: float, out: TickOutput) -> None:
        if self.share is not None and self.host is not None:
            self.share.commanded(now, commanded_pwm(self.host.settings.mavlink, out))

    def _rc_channels(self, msg: Any, now: float) -> None:
        host, share = self.host, self.share
        if host is None or share is None:
            return
        channel = host.settings.mavlink.throttle_channel
        pwm = getattr(msg, f"chan{channel}_raw", None)
        if not isinstance(pwm, int) or pwm == 0:
            return  # channel not reported
        self._verdict(share.reported(now, pwm))

    def _foreign_input(self, msg: Any, now: float) -> None:
        if self.share is not None and self.host is not None:
            pwm = input_pwm(self.host.settings.mavlink, msg)
            if pwm is not None:
                self._verdict(self.share.foreign_input(now, pwm))

    def _verdict(self, verdict: Verdict | None) -> None:
        host = self.host
        if verdict is None or host is None:
            return
        self.last = verdict.text(host.settings.mavlink.throttle_channel)
        host.say(self.last, Severity.WARNING, "throttle_overridden")
        host.port.disengage("throttle overridden")

    def status(self) -> object | None:
        """Verdicts so far and the last one said."""
        if self.share is None:
            return None
        return {"overridden": self.share.verdicts, "last": self.last}
