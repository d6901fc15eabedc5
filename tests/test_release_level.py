"""The release as a level (issue #12, item 4), in-process with recording links: counted only
while the autopilot is heard, started over when it comes back, and bounded — ArduSub takes
each release as pilot input, so an endless one would mask its pilot-input failsafe."""

from __future__ import annotations

from pathlib import Path

from test_runtime import Loop, holding

from protocol.mavlink.sinks import RELEASE_REASSERTS, RELEASE_REPEATS


def releases(loop: Loop, since: int) -> int:
    return sum(1 for m in loop.ap.of("RC_CHANNELS_OVERRIDE")[since:] if m.chan3_raw == 0)


def test_a_release_into_a_dead_link_is_sent_again_when_the_autopilot_is_back(
        tmp_path: Path) -> None:
    loop = holding(tmp_path, 10.0)
    loop.ap.connected = False  # the TCP link drops: sends go nowhere
    loop.depth_fault = "silent"
    mark = len(loop.ap.of("RC_CHANNELS_OVERRIDE"))
    loop.run(6.0)  # depth stale → failsafe → release into the dead link
    assert not loop.rt.core.engaged
    assert releases(loop, mark) >= 1
    loop.ap.connected = True  # reconnected: the link's on_connect hook
    loop.rt.thrusters.release_again()
    loop.depth_fault = None
    mark = len(loop.ap.of("RC_CHANNELS_OVERRIDE"))
    loop.run(1.0)
    assert releases(loop, mark) >= RELEASE_REPEATS  # at once, not a second later


def test_the_release_is_bounded_and_restarts_after_a_heartbeat_gap(tmp_path: Path) -> None:
    loop = holding(tmp_path, 10.0)
    assert loop.rt.port.disengage("test") is None
    mark = len(loop.ap.of("RC_CHANNELS_OVERRIDE"))
    loop.run(15.0)
    assert releases(loop, mark) == RELEASE_REPEATS + RELEASE_REASSERTS
    mark = len(loop.ap.of("RC_CHANNELS_OVERRIDE"))
    loop.run(10.0)
    assert releases(loop, mark) == 0  # then silent: the pilot's failsafe is not masked
    loop.rt.autopilot_back()  # the autopilot heard again after a gap or a reboot
    loop.run(10.0)
    assert releases(loop, mark) == RELEASE_REPEATS + RELEASE_REASSERTS
