"""The formation message on `fathom/<vehicle>/formation` (protocol/telemetry_schema.py) and its
translation into the core's LeaderState (service/runtime/formation.py)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from protocol.formation_link import Heard
from protocol.telemetry_schema import (
    FormationMessage,
    SchemaError,
    decode_formation,
    encode_formation,
)
from service.core.reference import Limits
from service.runtime.formation import leader_state

PLAN = (2.0, 0.1, 0.01, 2.1, 0.12, 0.0, 3.0, 0.36, 0.072, 1.0, 0.05)
MSG = FormationMessage(7, 1.7e9, False, PLAN, 2.01, 12.0, True, 0, False, "a", ("a", "x"),
                       0.03, "abcd1234")


def test_round_trip_keeps_every_field() -> None:
    back = decode_formation(encode_formation(MSG))
    assert back == MSG
    assert len(encode_formation(MSG)) < 300  # ~2 kbit/s at 1 Hz on the radio


def test_per_direction_limits_round_trip_and_an_older_message_still_decodes() -> None:
    lim = (0.73, 0.75, 1.56, 1.64, 1.64, 1.56, 0.05, 0.9)
    msg = replace(MSG, limits=lim)
    raw = encode_formation(msg)
    assert decode_formation(raw) == msg
    assert len(raw) < 360
    lead = leader_state("a", Heard(decode_formation(raw), wall=MSG.wall, mono=1.0))
    assert lead.plan.limits == Limits(*lim)
    old = json.loads(encode_formation(MSG))
    assert "q" not in old  # an older publisher's message: no limits, symmetric roll
    assert leader_state("a", Heard(decode_formation(json.dumps(old).encode()), wall=MSG.wall,
                                   mono=1.0)).plan.limits is None


@pytest.mark.parametrize(("change", "reason"), [
    ({"v": 2}, "version"),
    ({"p": [1.0] * 10}, "field"),
    ({"p": [1.0] * 7 + [0.0, 1.0, 1.0, 0.05]}, "range"),
    ({"z": 1e400}, "range"),
    ({"e": 1}, "field"),
    ({"c": ["a"] * 17}, "field"),
    ({"q": [1.0] * 7}, "field"),
    ({"q": [1.0] * 5 + [0.0, 0.0, 0.0]}, "range"),
])
def test_a_malformed_message_is_refused(change: dict[str, object], reason: str) -> None:
    d = json.loads(encode_formation(MSG))
    d.update(change)
    raw = json.dumps(d).replace("Infinity", "1e400").encode()
    with pytest.raises(SchemaError) as err:
        decode_formation(raw)
    assert err.value.reason == reason


def test_leader_state_measures_the_delay_on_the_wall_clocks() -> None:
    lead = leader_state("a", Heard(MSG, wall=MSG.wall + 0.25, mono=500.0))
    assert lead.delay_s == pytest.approx(0.25)
    assert lead.received == 500.0 and lead.frame == "depth"
    assert lead.plan.target == 3.0 and lead.floor == 12.0 and lead.chain == ("a", "x")


def test_the_console_shows_the_leader_and_the_offset_error() -> None:
    from service.console.model import FleetView
    from service.console.render import formation_line, plain

    view = FleetView()
    view.on_formation("a2", MSG, now=10.0)
    view.on_formation("a2", replace(MSG, seq=MSG.seq - 1, error=9.0), now=10.5)  # older: kept out
    form = view.snapshot(11.0)["vehicles"]["a2"]["formation"]  # type: ignore[index]
    assert form["leader"] == "a" and form["error"] == 0.03 and form["age_s"] == 1.0
    text = plain([formation_line(form, 100)])
    assert "leader a (a>x)" in text and "offset error +0.030 m" in text
    held = plain([formation_line(form | {"holding": True}, 100)])
    assert "HOLDING: leader lost" in held
