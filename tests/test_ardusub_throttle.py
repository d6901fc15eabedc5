"""Throttle sharing (issue #16, item 6), the pure check: what the autopilot reports on the
throttle channel (RC_CHANNELS, after overrides) against the PWMs Fathom sent. A second ground
station's neutral stick, or a pilot's throttle, held for a second is a verdict; Fathom's own
PWMs arriving late are not."""

from __future__ import annotations

import pytest

from config.settings import MavlinkSettings
from service.runtime.throttle_watch import FOREIGN_WINDOW_S, ThrottleShare, Verdict

S = MavlinkSettings()


def _fly(share: ThrottleShare, t0: float, t1: float, ours: int, theirs: int | None
         ) -> list[Verdict]:
    """Fathom commands `ours` at 10 Hz; the autopilot reports `theirs` (ours when None) at
    2 Hz, one report late; the verdicts."""
    verdicts = []
    t, k = t0, 0
    while t < t1:
        share.commanded(t, ours)
        if k % 5 == 0:
            v = share.reported(t, ours if theirs is None else theirs)
            if v is not None:
                verdicts.append(v)
        t, k = t + 0.1, k + 1
    return verdicts


def test_our_own_throttle_reported_late_is_never_a_verdict() -> None:
    share = ThrottleShare(S)
    assert _fly(share, 0.0, 30.0, 1468, None) == []
    t = 30.0  # a command that changes fast, reported one report behind
    for k in range(100):
        pwm = 1400 + (k % 20) * 10
        share.commanded(t, pwm)
        if k % 5 == 0:
            assert share.reported(t, 1400 + max(k % 20 - 15, 0) * 10) is None  # 1.5 s late
        t += 0.1


def test_a_neutral_stick_from_another_ground_station_is_a_verdict() -> None:
    share = ThrottleShare(S)
    _fly(share, 0.0, 5.0, 1468, None)
    verdicts = _fly(share, 5.0, 5.0 + FOREIGN_WINDOW_S, 1468, 1500)  # within 1.5 s
    assert verdicts[:1] == [Verdict(1500, neutral=True)]  # (the plug-in disengages on it)
    assert verdicts[0].text(3) == "RC3 held neutral by another GCS: yielding"
    assert len(verdicts[0].text(18)) <= 50


def test_a_pilots_throttle_is_a_verdict_naming_its_pwm() -> None:
    share = ThrottleShare(S)
    _fly(share, 0.0, 5.0, 1468, None)
    verdicts = _fly(share, 5.0, 8.0, 1468, 1700)
    assert verdicts and verdicts[0] == Verdict(1700, neutral=False)
    assert verdicts[0].text(3) == "pilot throttle RC3 1700 us: yielding"


def test_a_stray_report_is_not_a_verdict() -> None:
    share = ThrottleShare(S)
    _fly(share, 0.0, 5.0, 1468, None)
    assert share.reported(5.0, 1500) is None
    assert share.reported(5.5, 1500) is None  # two in a row: still not a verdict
    assert _fly(share, 5.6, 10.0, 1468, None) == []
    assert share.reported(10.0, 1500) is None  # the next stray one, far later: still none


def test_a_stick_interleaved_with_our_overrides_is_a_verdict() -> None:
    """ArduSub keeps the latest of the two senders: every other 2 Hz report is the stick's
    (measured on the real ArduSub: 1500, 1457, 1500, 1464, …)."""
    share = ThrottleShare(S)
    _fly(share, 0.0, 5.0, 1468, None)
    verdicts = []
    for k in range(8):
        t = 5.0 + 0.5 * k
        for j in range(5):
            share.commanded(t + 0.1 * j, 1468)
        v = share.reported(t, 1500 if k % 2 == 0 else 1460)
        if v is not None:
            verdicts.append((k, v))
    assert verdicts and verdicts[0] == (4, Verdict(1500, neutral=True))  # 3rd foreign, 2 s


@pytest.mark.parametrize("pwm", [1500, 1700])
def test_released_nothing_is_compared(pwm: int) -> None:
    share = ThrottleShare(S)
    _fly(share, 0.0, 5.0, 1468, None)
    share.commanded(5.0, None)  # disengaged: the pilot's throttle is the pilot's business
    for k in range(40):
        assert share.reported(5.0 + 0.5 * k, pwm) is None


def test_another_controllers_messages_on_our_link_are_a_verdict() -> None:
    """ArduSub reports RC_CHANNELS on Fathom's link right after Fathom's own override, so the
    mix never shows there; the other controller's MANUAL_CONTROL, routed to us, does."""
    from protocol.mavlink.frames import new_mavlink
    from service.runtime.throttle_watch import input_pwm
    qgc = new_mavlink(255, 190)
    neutral = qgc.manual_control_encode(1, 0, 0, 500, 0, 0)
    up = qgc.manual_control_encode(1, 0, 0, 750, 0, 0)
    other = qgc.manual_control_encode(7, 0, 0, 900, 0, 0)  # another vehicle's
    override = qgc.rc_channels_override_encode(1, 1, *([65535] * 2 + [1300] + [65535] * 5))
    untouched = qgc.rc_channels_override_encode(1, 1, *([65535] * 8))
    assert (input_pwm(S, neutral), input_pwm(S, up)) == (1500, 1700)
    assert input_pwm(S, other) is None and input_pwm(S, untouched) is None
    assert input_pwm(S, override) == 1300
    share = ThrottleShare(S)
    verdicts = []
    for k in range(20):  # we command at 10 Hz, its joystick streams at 5 Hz
        t = 0.1 * k
        share.commanded(t, 1440)
        if k % 2 == 0 and (v := share.foreign_input(t, 1500)) is not None:
            verdicts.append((k, v))
    assert verdicts[:1] == [(4, Verdict(1500, neutral=True))]
    released = ThrottleShare(S)  # not commanding: the pilot flies, nothing to say
    assert all(released.foreign_input(0.1 * k, 1700) is None for k in range(20))
