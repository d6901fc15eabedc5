"""The closed-loop hazard campaign (service/offline/hazards.py) and the hazards it found.

The campaign's 1,000 episodes run here, in CI; each hazard it found has its own in-process
test below that failed before its fix (issue #12).
"""

from __future__ import annotations

import math

import pytest

from config.load import load, with_overrides
from config.settings import Settings
from config.types import Measurement, Mode, Reason, Setpoint
from service.core.tick import ControlCore, TickInputs
from service.offline import hazards
from sim.world import SeaFloor
from tests.test_tick import Loop

SHIPPED = load("config/medusa.toml")


def test_a_thousand_episodes_break_no_invariant() -> None:
    """CI's campaign: zero violations of the world's invariants in 1,000 episodes."""
    found = hazards.Summary()
    for outcome in hazards.campaign(range(1000), SHIPPED):
        found.add(outcome)
    assert found.episodes == 1000
    assert all(n >= 40 for n in found.faults.values()), found.faults  # every kind, often
    assert found.failsafes > 100 and found.engaged_s > 10_000.0
    assert found.violations == [], "\n".join(
        f"seed {v.seed} t={v.t:.1f} {v.invariant}: {v.detail} "
        f"({hazards.draw(v.seed).describe()})" for v in found.violations)


def test_the_oracle_flags_a_dive_into_the_floor() -> None:
    """With the envelope's floor rules switched off, a target below the floor is a contact."""
    blind = with_overrides(SHIPPED, {"safety.min_altitude_m": 0.0,
                                     "safety.altitude_hysteresis_m": 0.0})
    ep = hazards.Episode(1, 40.0, 2.0, SeaFloor(depth=8.0), 5.0, 5.0, 30.0, (),
                         (hazards.Order(0.0, "mode", mode="precise"),
                          hazards.Order(0.5, "depth", 15.0), hazards.Order(1.0, "engage")))
    out = hazards.run_episode(ep, blind)
    assert [v.invariant for v in out.violations] == ["floor_contact"]
    assert not hazards.run_episode(ep, SHIPPED).violations


def test_episodes_are_reproducible_from_their_seed() -> None:
    a, b = hazards.draw(303), hazards.draw(303)
    assert a == b
    assert hazards.run_episode(a, SHIPPED).violations == \
        hazards.run_episode(b, SHIPPED).violations


# -- the hazards it found, one test each -------------------------------------------------
def _fused_at(floor: float, z: float = 5.0) -> tuple[ControlCore, float]:
    """A core holding depth z over a flat floor, its filters settled; returns (core, t)."""
    core = ControlCore(SHIPPED)
    t = 0.0
    for _ in range(100):
        core.tick(TickInputs(t, (Measurement(t, "depth", z),
                                 Measurement(t, "altitude", floor - z))))
        t += 0.1
    return core, t


@pytest.mark.parametrize("reading", [49.99, 655.35, 8.0])
def test_a_wrong_sounder_reading_does_not_move_the_floor(reading: float) -> None:
    """4999 cm on a 50 m sounder, 65535 cm, and +3 m for 1.5 s: the floor stays put."""
    core, t = _fused_at(10.0)
    events = []
    for _ in range(15):  # 1.5 s at 10 Hz
        out = core.tick(TickInputs(t, (Measurement(t, "depth", 5.0),
                                       Measurement(t, "altitude", reading))))
        events += [e.code for e in out.events]
        t += 0.1
    est = core.state.observer.estimate()
    assert est is not None and est.floor is not None
    assert abs(est.floor - 10.0) < 0.2
    assert core.state.observer.floor_channel.floor_resets == 0
    assert "floor_reset" not in events


def test_a_deeper_floor_is_confirmed_then_approached_at_the_rate_limit() -> None:
    core, t = _fused_at(10.0)
    codes: list[str] = []
    floors = []
    for _ in range(60):  # the floor really drops 3 m (a ledge), for 6 s
        out = core.tick(TickInputs(t, (Measurement(t, "depth", 5.0),
                                       Measurement(t, "altitude", 8.0))))
        codes += [e.code for e in out.events]
        est = core.state.observer.estimate()
        assert est is not None and est.floor is not None
        floors.append(est.floor)
        t += 0.1
    rate = SHIPPED.observer.floor_max_rate_mps
    assert floors[10] < 10.2  # held while unconfirmed (1.5 s)
    # never deeper than the rate limit allows from where the jump began (k ticks ago)
    assert all(f <= 10.0 + rate * 0.1 * (k + 1) + 0.1 for k, f in enumerate(floors))
    assert abs(floors[-1] - 13.0) < 0.2
    assert "floor_suspect" in codes and "floor_reset" in codes


def test_a_closer_floor_is_taken_after_max_rejects() -> None:
    core, t = _fused_at(10.0)
    for _ in range(12):
        core.tick(TickInputs(t, (Measurement(t, "depth", 5.0),
                                 Measurement(t, "altitude", 2.0))))
        t += 0.1
    est = core.state.observer.estimate()
    assert est is not None and est.floor is not None and abs(est.floor - 7.0) < 0.2
    assert core.state.observer.floor_channel.floor_resets == 1


def test_a_stuck_sounder_is_ignored_once_the_vehicle_moved() -> None:
    loop = Loop(SHIPPED, z0=3.0, floor=None)
    loop.core.set_mode(0.0, Mode.DEPTH_PRECISE)
    loop.run(1.0)
    assert loop.core.engage(loop.t) is None
    loop.core.set_setpoint(loop.t, Setpoint("depth", 6.0))
    rejected0 = loop.core.state.observer.altitude_stats.rejected
    codes = []
    for _ in range(300):
        out = loop.core.tick(TickInputs(loop.t, (Measurement(loop.t, "depth", loop.z),
                                                 Measurement(loop.t, "altitude", 4.0))))
        codes += [e.text for e in out.events]
        loop.run(0.1)
    assert "altimeter frozen: readings ignored" in codes
    assert loop.core.state.observer.altitude_stats.rejected > rejected0


def test_frozen_depth_fails_safe_within_seconds_of_thrust() -> None:
    """Identical depth readings while the thrust would move the vehicle: failsafe in ~1 s,
    not depth_frozen_s (10 s); the true travel stays well below a metre."""
    loop = Loop(SHIPPED, z0=4.0)
    loop.core.set_mode(0.0, Mode.DEPTH_PRECISE)
    loop.run(2.0)
    assert loop.core.engage(loop.t) is None
    loop.run(10.0)
    z_frozen, t_frozen = loop.z, loop.t
    loop.core.set_setpoint(loop.t, Setpoint("depth", 8.0))
    while loop.core.engaged and loop.t < t_frozen + 10.0:
        loop.run(0.1, depth_value=z_frozen)
    assert loop.core.latched & Reason.DEPTH_FROZEN
    assert loop.t - t_frozen < 4.0
    assert abs(loop.z - z_frozen) < 0.6


def test_a_still_vehicle_with_a_coarse_sensor_is_not_frozen() -> None:
    loop = Loop(SHIPPED, z0=4.0)
    loop.core.set_mode(0.0, Mode.DEPTH_PRECISE)
    loop.run(2.0)
    assert loop.core.engage(loop.t) is None
    for _ in range(300):  # 30 s of a 10 cm quantised cell at a hold
        loop.run(0.1, depth_value=round(loop.z, 1))
    assert loop.core.engaged


@pytest.mark.parametrize("vz", [0.4, 1e30, -1e30])
def test_streamed_feed_forward_never_carries_past_z(vz: float) -> None:
    loop = Loop(SHIPPED, z0=1.0, floor=30.0)
    loop.run(1.0)
    assert loop.core.engage(loop.t) is None
    deepest = 0.0
    for _ in range(600):
        loop.core.set_setpoint(loop.t, Setpoint("depth", 3.0, vz))
        loop.run(0.1)
        deepest = max(deepest, loop.z)
    assert deepest < 3.05 and abs(loop.z - 3.0) < 0.02


def test_a_target_that_really_moves_is_still_followed() -> None:
    loop = Loop(SHIPPED, z0=1.0, floor=30.0)
    loop.run(1.0)
    assert loop.core.engage(loop.t) is None
    z = 1.0
    for _ in range(600):
        z = min(5.0, z + 0.03)
        loop.core.set_setpoint(loop.t, Setpoint("depth", z, 0.3))
        loop.run(0.1)
    assert abs(loop.z - 5.0) < 0.02


def test_a_rising_floor_is_outclimbed() -> None:
    """The floor rises 0.3 m/s under a vehicle holding clearance: the breach climbs at the
    envelope's speed, not at the reference's 0.08 m/s²."""
    floor = SeaFloor(kind="steps", depth=12.0, steps=((0.0, 8.0),), smooth_m=10.0,
                     speed_mps=0.5)
    ep = hazards.Episode(2, 60.0, 10.0, floor, 5.0, 10.0, 30.0, (),
                         (hazards.Order(0.0, "mode", mode="precise"),
                          hazards.Order(0.5, "depth", 10.4), hazards.Order(1.0, "engage")))
    slow = hazards.run_episode(ep, SHIPPED)
    assert slow.violations == []


def test_a_push_toward_the_surface_does_not_broach() -> None:
    settings: Settings = SHIPPED
    ep = hazards.Episode(3, 40.0, 1.2, SeaFloor(depth=20.0), 5.0, 5.0, 30.0,
                         (hazards.Fault("buoyancy", 5.0, 15.0, -30.0),),
                         (hazards.Order(0.0, "mode", mode="precise"),
                          hazards.Order(0.5, "depth", 1.2), hazards.Order(1.0, "engage")))
    out = hazards.run_episode(ep, settings)
    assert not [v for v in out.violations if v.invariant == "broach"]
    assert math.isfinite(out.engaged_s)
