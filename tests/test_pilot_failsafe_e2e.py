"""The autopilot's pilot-input failsafe is what stops the thrusters when Fathom dies (issue #12,
item 13): Fathom reads ArduSub's FS_PILOT_INPUT / FS_PILOT_TIMEOUT at start and says loudly
when they would leave its last command on; killed with SIGKILL mid-dive, the SITL's thrusters
go neutral within FS_PILOT_TIMEOUT (read from the SITL over the parameter protocol).

Real `fathom sitl` + `fathom run` pairs (`fault_rig.Rig`). The SITL's failsafe options map to
ArduSub's parameters: `--failsafe-timeout 0` is FS_PILOT_INPUT = 0, `--failsafe-timeout S` is
FS_PILOT_INPUT = 2 (disarm) with FS_PILOT_TIMEOUT = S, `--input-hold S` is RC_OVERRIDE_TIME.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import wait_for
from fault_rig import NEUTRAL_PCT, Rig, Row, running
from runtime_harness import ask_sitl

START_S = 90.0  # wall s for a rig to come up on a loaded machine
CHECKED = "autopilot pilot-input failsafe"  # the service's log line when the check passed


@contextlib.contextmanager
def rig_with(tmp: Path, name: str, sitl: list[str]) -> Iterator[Rig]:
    """A running rig whose SITL has these failsafe options; yields once it is engaged."""
    rig = Rig(Row(name, sitl=sitl), tmp)
    with running({name: rig}, 0.0):
        wait_for(lambda: rig.poll_ready() and rig.engaged_at is not None, START_S,
                 f"{name} engaged")
        yield rig


def sitl_param(port: int, name: str) -> float:
    """One of the SITL's parameters, read as a ground station would (PARAM_REQUEST_READ)."""
    m = ask_sitl(port, lambda mav: mav.param_request_read_send(1, 1, name.encode(), -1),
                 "PARAM_VALUE", lambda m: bool(m.param_id == name), name, 10.0, (249, 1))
    return float(m.param_value)


@pytest.mark.e2e
def test_a_disabled_autopilot_failsafe_is_said_at_critical_severity(tmp_path: Path) -> None:
    with rig_with(tmp_path, "disabled", ["--failsafe-timeout", "0"]) as rig:
        wait_for(lambda: rig.said("FS_PILOT_INPUT=0"), 15.0, "the warning")
        [(_, severity, text)] = rig.said("FS_PILOT_INPUT=0")
        assert severity <= 2, text
        assert "thrust stays" in text


@pytest.mark.e2e
def test_a_slow_autopilot_failsafe_is_warned_and_the_default_is_not(tmp_path: Path) -> None:
    with rig_with(tmp_path, "slow", ["--failsafe-timeout", "10", "--input-hold", "0.5"]) as slow, \
            rig_with(tmp_path, "default", ["--failsafe-timeout", "3"]) as default:
        wait_for(lambda: slow.said("FS_PILOT_TIMEOUT"), 15.0, "the slow-timeout warning")
        [(_, severity, text)] = slow.said("FS_PILOT_TIMEOUT")
        assert severity == 4 and "10 s > 3 s" in text, text
        wait_for(lambda: CHECKED in default.log("service"), 15.0, "the check of the default")
        assert not default.said("FS_PILOT"), [x[2] for x in default.texts]
        assert "FS_PILOT_INPUT=2" in default.log("service") or \
            "'FS_PILOT_INPUT': 2.0" in default.log("service")


@pytest.mark.e2e
def test_kill_9_mid_dive_the_autopilot_goes_neutral_within_fs_pilot_timeout(
        tmp_path: Path) -> None:
    # the override alone would be held 30 s (RC_OVERRIDE_TIME): only the failsafe stops it
    with rig_with(tmp_path, "kill9", ["--failsafe-timeout", "3", "--input-hold", "30"]) as rig:
        timeout = sitl_param(rig.port, "FS_PILOT_TIMEOUT")
        assert sitl_param(rig.port, "FS_PILOT_INPUT") == 2.0 and timeout == 3.0
        rig._command(186, 8.0, 1)  # DO_CHANGE_ALTITUDE 8 m: mid-dive, thrusting down
        wait_for(lambda: any(u > 10.0 for _, u in rig.series("SIM_U", rig.t() - 0.5)), 20.0,
             "the dive")
        assert rig.service is not None
        killed = rig.t()
        rig.service.send_signal(signal.SIGKILL)
        rig.service.wait(10)
        wait_for(lambda: rig.t() > killed + timeout + 2.0, 30.0, "the autopilot's timeout")
        after = rig.series("SIM_U", killed)
        neutral = next((t for t, u in after if abs(u) <= NEUTRAL_PCT), None)
        assert neutral is not None and neutral <= killed + timeout + 0.5, \
            f"thrusters at {after[-1:]} {timeout:g} s after the kill"
        assert any(u > 10.0 for t, u in after if t < killed + timeout - 0.5), \
            "the SITL went neutral before its failsafe: the test proves nothing"
        rig.assert_neutral(neutral, rig.t())
        assert rig.said("FS_PILOT") == [], [x[2] for x in rig.texts]
