"""The SITL's pilot-input failsafe as ArduSub's parameters (issue #12, item 13): FS_PILOT_INPUT,
FS_PILOT_TIMEOUT and RC_OVERRIDE_TIME answered and set over the parameter protocol, and the
failsafe acting as they say (0 off, 1 neutral but armed, 2 disarm)."""

from __future__ import annotations

from typing import Any

from test_autopilot import GCS, make, run_for, wire

from sim.autopilot import FS_DISABLED, FS_DISARM, FS_WARN


def values(msgs: list[Any]) -> dict[str, float]:
    return {m.param_id: m.param_value for m in msgs if m.get_type() == "PARAM_VALUE"}


def read(ap: Any, name: str) -> dict[str, float]:
    ap.handle(wire(GCS, GCS.param_request_read_encode(1, 1, name.encode(), -1)))
    return values([wire(ap.mav, m) for m in ap.outgoing()])


def set_param(ap: Any, name: str, value: float) -> dict[str, float]:
    ap.handle(wire(GCS, GCS.param_set_encode(1, 1, name.encode(), value, 9)))
    return values([wire(ap.mav, m) for m in ap.outgoing()])


def test_the_failsafe_parameters_are_readable_like_ardusubs() -> None:
    ap = make(armed=True)  # --failsafe-timeout 3 (default): ArduSub's defaults
    assert read(ap, "FS_PILOT_INPUT") == {"FS_PILOT_INPUT": FS_DISARM}
    assert read(ap, "FS_PILOT_TIMEOUT") == {"FS_PILOT_TIMEOUT": 3.0}
    assert read(ap, "RC_OVERRIDE_TIME") == {"RC_OVERRIDE_TIME": 0.5}
    assert read(ap, "NO_SUCH_PARAM") == {}  # ArduPilot stays silent
    ap.handle(wire(GCS, GCS.param_request_list_encode(1, 1)))
    listed = [wire(ap.mav, m) for m in ap.outgoing()]
    assert set(values(listed)) == {"FS_PILOT_INPUT", "FS_PILOT_TIMEOUT", "RC_OVERRIDE_TIME"}
    assert {m.param_count for m in listed} == {3}
    assert [m.param_index for m in listed] == [0, 1, 2]
    first = next(m for m in listed if m.param_id == "FS_PILOT_INPUT")
    assert first.param_type == 2  # MAV_PARAM_TYPE_INT8, sent as its value (ArduPilot's cast)
    ap.handle(wire(GCS, GCS.param_request_read_encode(1, 1, b"", 1)))
    assert values([wire(ap.mav, m) for m in ap.outgoing()]) == {"FS_PILOT_TIMEOUT": 3.0}


def test_failsafe_timeout_zero_is_fs_pilot_input_disabled() -> None:
    ap = make(armed=True, failsafe_s=0.0)
    assert read(ap, "FS_PILOT_INPUT") == {"FS_PILOT_INPUT": FS_DISABLED}
    run_for(ap, 10.0)
    assert ap.armed and not ap.failsafe


def test_param_set_changes_the_failsafe_and_refuses_what_ardusub_would_not_store() -> None:
    ap = make(armed=True)
    assert set_param(ap, "FS_PILOT_INPUT", 7.0) == {"FS_PILOT_INPUT": FS_DISARM}  # unchanged
    assert set_param(ap, "FS_PILOT_TIMEOUT", float("nan")) == {"FS_PILOT_TIMEOUT": 3.0}
    assert set_param(ap, "FS_PILOT_TIMEOUT", 1.0) == {"FS_PILOT_TIMEOUT": 1.0}
    run_for(ap, 0.1, rc_u=0.0)  # one pilot input at t=0: the failsafe watches from it
    run_for(ap, 0.8)
    assert ap.armed
    run_for(ap, 0.2)
    assert not ap.armed  # 1 s after the last input


def test_warn_only_goes_neutral_and_stays_armed_until_input_returns() -> None:
    ap = make(armed=True, failsafe_s=3.0)
    set_param(ap, "FS_PILOT_INPUT", FS_WARN)
    set_param(ap, "RC_OVERRIDE_TIME", -1.0)  # the override alone would be held for ever
    run_for(ap, 1.0, rc_u=40.0)
    out = run_for(ap, 2.9)
    assert ap.u > 39.0  # held: the input hold never ends
    out += run_for(ap, 0.2)
    assert ap.u == 0.0 and ap.armed and ap.failsafe
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert texts.count("Lost manual control") == 1
    run_for(ap, 0.5, rc_u=-20.0)
    assert ap.u < -19.0 and not ap.failsafe


def test_disabled_failsafe_holds_a_never_expiring_override_for_ever() -> None:
    ap = make(armed=True, failsafe_s=0.0)
    set_param(ap, "RC_OVERRIDE_TIME", -1.0)
    run_for(ap, 1.0, rc_u=50.0)
    run_for(ap, 20.0)
    assert ap.u > 49.0 and ap.armed  # what nothing but Fathom's release can stop
