"""The identification manoeuvre flown by the control core itself: refusals, the band, the
envelope above it, and the bumpless hold when it ends (complete, operator, envelope)."""

import numpy as np
from test_tick import Loop, events

from config.load import with_overrides
from config.settings import Settings
from config.types import Reason, Setpoint
from service.core.excitation import ExcitationPlan


def engaged_at(z0: float, settings: Settings | None = None,
               floor: float | None = None) -> Loop:
    """A loop engaged and settled at depth z0."""
    loop = Loop(settings, z0=z0, floor=floor)
    loop.run(0.5)
    assert loop.core.engage(loop.t) is None
    assert loop.core.set_setpoint(loop.t, Setpoint("depth", z0)) is None
    loop.run(5.0)
    return loop


def texts(loop: Loop) -> list[str]:
    return [e.text for o in loop.outputs for e in o.events]


def test_refused_unless_engaged_in_a_depth_mode_with_a_band_inside_the_envelope() -> None:
    loop = Loop(z0=4.0)
    loop.run(0.5)
    plan = ExcitationPlan(duration_s=30.0)
    assert loop.core.start_manoeuvre(loop.t, plan) == "engage first: the manoeuvre flies engaged"
    assert loop.core.engage(loop.t) is None
    deep = ExcitationPlan(band_top_m=10.0, band_bottom_m=19.5)  # max depth 20, margin 1
    assert "band bottom 19.5 m beyond max depth" in str(loop.core.start_manoeuvre(loop.t, deep))
    assert loop.core.start_manoeuvre(loop.t, plan) is None
    assert loop.core.start_manoeuvre(loop.t, plan) == "a manoeuvre is flying: stop it first"
    alt = engaged_at(4.0, floor=12.0)
    assert alt.core.set_setpoint(alt.t, Setpoint("altitude", 6.0)) is None
    assert alt.core.start_manoeuvre(alt.t, plan) == "manoeuvre needs a depth mode"


def test_flies_the_prbs_in_the_band_then_holds_where_it_ended() -> None:
    loop = engaged_at(4.0)
    plan = ExcitationPlan(duration_s=120.0, band_top_m=2.0, band_bottom_m=7.0, seed=3)
    start = len(loop.outputs)
    assert loop.core.start_manoeuvre(loop.t, plan) is None
    loop.run(120.0)
    flying = loop.outputs[start:]
    rpm = np.array([o.command.rpm_pct for o in flying])
    z = np.array([o.record.estimate.z for o in flying if o.record.estimate is not None])
    assert all(o.record.reasons & Reason.MANOEUVRE for o in flying[:-2])
    assert rpm.min() < -10.0 and rpm.max() > 10.0  # both directions, open loop
    assert np.count_nonzero(np.diff(np.sign(rpm))) > 10  # many reversals
    assert z.min() > 0.5 and z.max() < 8.5  # the guard keeps it about the band
    loop.run(2.0)
    assert any(t.startswith("manoeuvre complete after 120 s") for t in texts(loop))
    end_depth = loop.core.target()
    assert end_depth is not None and 1.0 < end_depth < 8.0
    loop.run(30.0)  # back under the controller: holding where the manoeuvre ended
    last = loop.outputs[-50:]
    assert not any(o.record.reasons & Reason.MANOEUVRE for o in last)
    assert abs(loop.z - end_depth) < 0.15
    assert loop.core.engaged


def test_an_operator_setpoint_or_disengage_ends_it() -> None:
    loop = engaged_at(4.0)
    assert loop.core.start_manoeuvre(loop.t, ExcitationPlan(duration_s=300.0)) is None
    loop.run(10.0)
    assert loop.core.set_setpoint(loop.t, Setpoint("depth", 3.0)) is None
    assert not loop.core.manoeuvre_active
    loop.run(40.0)
    assert abs(loop.z - 3.0) < 0.1
    assert any(t.startswith("manoeuvre ended: new setpoint") for t in texts(loop))
    assert loop.core.start_manoeuvre(loop.t, ExcitationPlan(duration_s=300.0)) is None
    loop.run(3.0)
    loop.core.disengage(loop.t)
    loop.run(0.5)
    assert not loop.core.manoeuvre_active
    assert not loop.outputs[-1].command.active
    assert any(t.startswith("manoeuvre ended: disengaged") for t in texts(loop))
    assert loop.core.stop_manoeuvre(loop.t) is False  # nothing left to stop


def test_the_envelope_stays_above_it() -> None:
    """Near the floor in depth mode the bottom-clearance hold takes over and ends the run;
    the vertical-speed limit brakes the excitation's steps while it flies."""
    s = with_overrides(Settings(), {"safety.min_altitude_m": 3.0,
                                    "safety.max_vertical_speed_mps": 0.3})
    loop = engaged_at(4.0, s, floor=9.0)
    plan = ExcitationPlan(duration_s=300.0, band_top_m=2.0, band_bottom_m=8.0, seed=2)
    start = len(loop.outputs)
    assert loop.core.start_manoeuvre(loop.t, plan) is None
    loop.run(120.0)
    assert "manoeuvre" in events(loop)
    assert any(t.startswith("manoeuvre aborted: envelope holds clearance")
               for t in texts(loop)), texts(loop)
    assert not loop.core.manoeuvre_active and loop.core.engaged
    flown = loop.outputs[start:]
    assert max(abs(o.record.estimate.w) for o in flown if o.record.estimate) < 0.45
    assert 9.0 - loop.z > 2.0  # kept its clearance from the floor


def test_a_failsafe_aborts_it_and_releases() -> None:
    loop = engaged_at(4.0)
    assert loop.core.start_manoeuvre(loop.t, ExcitationPlan(duration_s=300.0)) is None
    loop.run(5.0)
    loop.depth_ok = False  # the depth sensor goes silent
    loop.run(3.0)
    assert not loop.core.engaged and not loop.core.manoeuvre_active
    assert not loop.outputs[-1].command.active
    assert any(t.startswith("manoeuvre aborted: failsafe") for t in texts(loop))
