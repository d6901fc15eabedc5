"""A release sent while the autopilot link is down is sent again when it comes back.

Issue #12, item 4: after a TCP outage that made Fathom fail safe, its release had gone into
the dead link and nothing was sent after the reconnect; the autopilot kept the last override
until its own input timeout. The release is now a level: re-asserted on every reconnect and
whenever the autopilot is heard again, counted only while it is heard.

A real `fathom sitl` + `fathom run` holding 4 m with non-zero thrust; the SITL holds the last
pilot input 30 s and has no pilot-input failsafe (the case where nothing but Fathom stops the
thrusters). The autopilot link runs through `tcp_proxy.TcpProxy`, which cuts it for longer
than the depth timeout and restores it. Truth: what the proxy forwarded to the SITL, and the
SITL's own SIM_U (rpm % acting on its thrusters).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from fault_rig import NEUTRAL_PCT
from tcp_proxy import proxied_rig

SETTLE_S = 12.0  # SITL s: engaged and holding
CUT_S = 5.0  # longer than the depth (1 s) and autopilot (3 s) timeouts
HOLD_S = 30.0  # the SITL's input hold: its own "timeout"
BACK_WITHIN_S = 8.0  # reconnect backoff ≤ 2 s, then the release; far below HOLD_S
RC_CHANNELS_OVERRIDE = "RC_CHANNELS_OVERRIDE"


@pytest.mark.e2e
def test_release_lost_in_a_tcp_outage_is_sent_after_the_reconnect(tmp_path: Path) -> None:
    sitl = ["--input-hold", str(HOLD_S), "--failsafe-timeout", "0"]
    with proxied_rig(tmp_path, "release", SETTLE_S, sitl=sitl) as (rig, proxy):
        assert rig.engaged_at is not None, rig.log("service")[-2000:]
        before = [u for _, u in rig.series("SIM_U", rig.t() - 3.0)]
        assert before and min(abs(u) for u in before) > 2.0, \
            f"no thrust to leave standing: {before}"

        t_cut = rig.t()
        proxy.cut()
        while rig.t() < t_cut + CUT_S:
            time.sleep(0.1)
        held = [u for _, u in rig.series("SIM_U", t_cut + CUT_S - 1.0)]
        assert held and min(abs(u) for u in held) > 2.0, "the SITL let go by itself"
        failsafe = rig.said("failsafe", after=t_cut)
        assert failsafe and failsafe[0][1] <= 2, [x[2] for x in rig.texts]

        restored, wall_restored = rig.t(), time.monotonic()
        proxy.restore()
        deadline = restored + BACK_WITHIN_S
        neutral_at = None
        while rig.t() < deadline and neutral_at is None:
            time.sleep(0.1)
            after = rig.series("SIM_U", restored)
            neutral_at = next((t for t, u in after if abs(u) <= NEUTRAL_PCT), None)
        releases = [m for _, m in proxy.up(RC_CHANNELS_OVERRIDE, since=wall_restored)
                    if m.chan3_raw == 0]
        assert releases, f"no release reached the SITL after the reconnect " \
                         f"({len(proxy.up(RC_CHANNELS_OVERRIDE, since=wall_restored))} overrides)"
        assert neutral_at is not None, \
            f"thrusters still at {rig.series('SIM_U', restored)[-1:]} {BACK_WITHIN_S:g} s " \
            f"after the reconnect (the SITL holds input {HOLD_S:g} s)"
        while rig.t() < neutral_at + 3.0:
            time.sleep(0.1)
        rig.assert_neutral(neutral_at, neutral_at + 3.0)  # and it stays released
