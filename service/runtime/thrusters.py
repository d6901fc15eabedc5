"""The thruster output: the core's command while active, otherwise the release as a level.

The release goes out as a burst once the autopilot hears us, then as 1 Hz re-assertions,
restarted whenever the autopilot comes back (reconnect, heartbeat after a gap, reboot), so a
release lost in an outage is sent again. Bounded, not forever: ArduSub counts every RC
override (a release too) and MANUAL_CONTROL as pilot input, so an endless release would hold
off its pilot-input failsafe for the real pilot (and a neutral z would fight a joystick).
"""

from __future__ import annotations

import math

from config.types import Command
from protocol.mavlink.sinks import make_sink
from service.runtime.host import Host

RELEASE_REPEATS = 3  # release messages at tick rate once the autopilot hears us (UDP may lose one)
RELEASE_REASSERT_S = 1.0  # then the release is re-asserted this often ...
RELEASE_REASSERTS = 5  # ... this many times (bounded: see the module's docstring)


def autopilot_heard(host: Host, now: float) -> bool:
    """Whether a message sent now reaches an autopilot we hear (link up, heartbeat fresh)."""
    link, hb = host.autopilot, host.inputs.decoder.last_heartbeat_t
    return bool(link is not None and link.connected and hb is not None
                and now - hb <= host.settings.safety.autopilot_timeout_s)


class Thrusters:
    """The sink of the autopilot link and the release level."""

    def __init__(self, host: Host) -> None:
        self.host = host
        self.sink = make_sink(host.settings.mavlink)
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
        if self.host.autopilot is not None:
            self.sink.send_release(self.host.autopilot)
        self.release_again()

    def release_burst(self) -> None:
        """The goodbye: RELEASE_REPEATS releases at once (service stopping)."""
        if self.host.autopilot is not None:
            for _ in range(RELEASE_REPEATS):
                self.sink.send_release(self.host.autopilot)

    def output(self, cmd: Command | None, faults: int) -> None:
        """The command while active and no runtime fault is latched, else the release level."""
        host = self.host
        link = host.autopilot
        if link is None:
            return
        if cmd is not None and cmd.active and not faults:
            self.sink.send(link, cmd.rpm_pct)
            self.release_again()
            return
        now = host.now()
        heard = autopilot_heard(host, now)
        if self._release_left > 0 and heard:
            self._release_left -= 1
        elif self._release_left + self._reassert_left > 0 and now >= self._reassert_next:
            if heard and self._release_left == 0:
                self._reassert_left -= 1
        else:
            return
        self.sink.send_release(link)
        self._reassert_next = now + RELEASE_REASSERT_S
