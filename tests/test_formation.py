"""Formation's pure logic (service/core/formation.py): prediction of a delayed, lossy leader,
the hold and its reasons, chains and cycles, the bumpless rejoin, and the mode in the core."""

from __future__ import annotations

import itertools
import math
import random
from dataclasses import replace

import pytest

from config.settings import FormationSettings, ReferenceSettings, Settings
from config.types import Measurement, Mode, Reason, Setpoint
from service.core import formation
from service.core.formation import FormationState, LeaderState, Plan
from service.core.reference import ReferenceGenerator, reference_limits
from service.core.tick import ControlCore, TickInputs

DT = 0.05
LIMITS = ReferenceSettings()  # the follower's own limits (0.4 m/s, 0.08 m/s²)
LEAD_LIMITS = replace(LIMITS, max_speed_mps=0.9 * LIMITS.max_speed_mps,
                      max_accel_mps2=0.9 * LIMITS.max_accel_mps2)
STEPS = ((0.0, 2.0), (5.0, 3.0), (25.0, 2.2), (45.0, 3.5), (70.0, 2.5))
FORM = FormationSettings(enabled=True, fleet=("a", "b", "c"), leader=1, offset_m=1.0)


def clamp(v: float) -> tuple[float, int]:
    """The envelope's depth range of the default settings, 0–20 m."""
    return min(max(v, 0.0), 20.0), (0 if 0.0 <= v <= 20.0 else int(Reason.REF_CLAMPED_SURFACE))


def target_at(t: float) -> float:
    """The leader's step profile."""
    return [z for t0, z in STEPS if t0 <= t][-1]


def message(gen: ReferenceGenerator, target: float, seq: int, received: float,
            delay: float, **kw: object) -> LeaderState:
    """The leader's formation message as the follower gets it."""
    plan = formation.plan_of(gen, target, DT)
    fields: dict[str, object] = dict(vehicle="a", seq=seq, received=received, delay_s=delay,
                                     frame="depth", plan=plan, z=gen.r, floor=None,
                                     engaged=True, failsafe=0, holding=False)
    fields.update(kw)
    return LeaderState(**fields)  # type: ignore[arg-type]


def fly(duration: float, *, rate_hz: float = 1.0, loss: float = 0.2, delay: float = 0.2,
        prediction: bool = True, cut: tuple[float, float] | None = None,
        seed: int = 3) -> dict[str, list[float]]:
    """A leader reference on the step profile and a follower's reference in formation, the
    messages at `rate_hz` with `loss` and `delay` (and no messages during `cut`)."""
    rng = random.Random(seed)
    f = replace(FORM, prediction=prediction)
    lead = ReferenceGenerator(LEAD_LIMITS)
    lead.reset(2.0)
    own = ReferenceGenerator(LIMITS)
    own.reset(3.0)
    fs = FormationState()
    in_flight: list[tuple[float, LeaderState]] = []
    events: list[str] = []
    out: dict[str, list[float]] = {k: [] for k in ("t", "err", "r", "r_dot", "bits")}
    next_send = 0.0
    for k in range(int(duration / DT)):
        now = k * DT
        lead.step(DT, target_at(now))
        if now >= next_send - 1e-9:
            next_send += 1.0 / rate_hz
            blocked = cut is not None and cut[0] <= now < cut[1]
            if not blocked and rng.random() >= loss:
                in_flight.append((now + delay, message(lead, target_at(now), k, 0.0, delay)))
        arrived = [m for t, m in in_flight if t <= now + 1e-9]
        in_flight = [(t, m) for t, m in in_flight if t > now + 1e-9]
        if arrived:
            fs.take(replace(arrived[-1], received=now), f.leader_name)
        _, bits = formation.steer(f, fs, own, now, DT, "b", clamp,
                                  lambda c, x, s: events.append(x))
        out["t"].append(now)
        out["err"].append(own.r - (lead.r + f.offset_m))
        out["r"].append(own.r)
        out["r_dot"].append(own.r_dot)
        out["bits"].append(bits)
    out["events"] = events  # type: ignore[assignment]
    return out


def rms(xs: list[float]) -> float:
    return math.sqrt(sum(x * x for x in xs) / len(xs))


def test_prediction_keeps_the_offset_through_delay_and_loss() -> None:
    with_p = fly(90.0)
    without = fly(90.0, prediction=False)
    settled = [e for t, e in zip(with_p["t"], with_p["err"], strict=True) if t > 20.0]
    settled_np = [e for t, e in zip(without["t"], without["err"], strict=True) if t > 20.0]
    assert rms(settled) < 0.02, rms(settled)  # reference against reference: near exact
    assert rms(settled_np) > 3 * rms(settled)
    assert max(abs(v) for v in with_p["r_dot"]) <= LIMITS.max_speed_mps * 1.02


def test_rolled_plan_is_the_leader_at_our_time() -> None:
    lead = ReferenceGenerator(LEAD_LIMITS)
    lead.reset(1.0)
    for _ in range(20):
        lead.step(DT, 3.0)
    msg = message(lead, 3.0, 1, received=10.0, delay=0.3)
    for _ in range(round((0.3 + 0.7) / DT)):  # the leader flies on for delay + 0.7 s
        lead.step(DT, 3.0)
    fs = FormationState()
    f = replace(FORM, offset_m=0.0)
    fs.take(msg, "a")
    _, d = formation._desired(f, fs, 10.7, DT)
    assert d[0] == pytest.approx(lead.r, abs=1e-6)
    assert d[1] == pytest.approx(lead.r_dot, abs=1e-6)


def _asymmetric_leader(frame: str) -> ReferenceGenerator:
    """A leader whose reference runs on capability fractions (asymmetric up/down) of the
    shipped vehicle, in `frame`."""
    s = Settings()
    s = replace(s, reference=replace(s.reference, speed_fraction=0.9, accel_fraction=0.9))
    lead = ReferenceGenerator(s.reference, limits=reference_limits(s, frame))  # type: ignore[arg-type]
    lim = lead.limits
    assert lim is not None and lim.speed_pos != lim.speed_neg  # the case of issue #17
    return lead


@pytest.mark.parametrize(("frame", "start", "goal"), [
    ("depth", 1.0, 5.0), ("depth", 5.0, 1.0), ("altitude", 2.0, 6.0), ("altitude", 6.0, 2.0)])
def test_an_asymmetric_leader_is_predicted_as_its_own_reference_runs(
        frame: str, start: float, goal: float) -> None:
    lead = _asymmetric_leader(frame)
    lead.reset(start)
    for _ in range(10):  # mid-acceleration when the message leaves
        lead.step(DT, goal)
    msg = message(lead, goal, 1, received=10.0, delay=0.3, frame=frame, floor=12.0)
    fs = FormationState()
    f = replace(FORM, offset_m=0.0, frame=frame)
    fs.take(msg, "a")
    t = 10.0
    for _ in range(round(0.3 / DT)):  # the leader flies on through the delay
        lead.step(DT, goal)
    worst = 0.0
    for _ in range(round(8.0 / DT)):  # accelerating, cruising, braking, arrived
        lead.step(DT, goal)
        t += DT
        _, d = formation._desired(f, fs, t, DT)
        worst = max(worst, abs(d[0] - lead.r), abs(d[1] - lead.r_dot))
    assert worst < 1e-6


def test_an_asymmetric_depth_leader_is_predicted_in_altitude_over_its_floor() -> None:
    lead = _asymmetric_leader("depth")
    lead.reset(2.0)
    for _ in range(10):
        lead.step(DT, 6.0)
    msg = message(lead, 6.0, 1, received=10.0, delay=0.0, floor=12.0)
    fs = FormationState()
    f = replace(FORM, offset_m=0.0, frame="altitude")
    fs.take(msg, "a")
    t = 10.0
    for _ in range(round(6.0 / DT)):
        lead.step(DT, 6.0)
        t += DT
        _, d = formation._desired(f, fs, t, DT)
        assert d[0] == pytest.approx(12.0 - lead.r, abs=1e-6)
        assert d[1] == pytest.approx(-lead.r_dot, abs=1e-6)


def test_leader_lost_holds_says_why_and_rejoins_bumplessly() -> None:
    out = fly(100.0, loss=0.0, cut=(30.0, 60.0))
    events: list[str] = out["events"]  # type: ignore[assignment]
    assert any("hold: a stale" in e for e in events), events
    assert events[-1] == "formation: following a"
    held = [r for t, r, b in zip(out["t"], out["r"], out["bits"], strict=True)
            if b & Reason.LEADER_LOST]
    assert held and max(held[len(held) // 2:]) - min(held[len(held) // 2:]) < 1e-6
    steps = [abs(b - a) for a, b in itertools.pairwise(out["r"])]
    assert max(steps) <= LIMITS.max_speed_mps * DT * 1.05  # no jump, leaving or rejoining
    late = [e for t, e in zip(out["t"], out["err"], strict=True) if t > 90.0]
    assert max(abs(e) for e in late) < 0.02


@pytest.mark.parametrize(("change", "why"), [
    (dict(delay_s=-2.0), "a clock skew 2.0 s"),
    (dict(failsafe=int(Reason.DEPTH_STALE)), "a in failsafe"),
    (dict(engaged=False), "a not engaged"),
    (dict(chain=("c", "b")), "cycle b>a>c>b refused"),
    (dict(frame="altitude"), "a floor unknown"),
])
def test_an_unfit_leader_is_not_followed(change: dict[str, object], why: str) -> None:
    lead = ReferenceGenerator(LEAD_LIMITS)
    lead.reset(2.0)
    fs = FormationState()
    fs.take(replace(message(lead, 2.0, 1, 0.0, 0.1), **change), "a")
    assert formation.problem(FORM, fs, 0.1, "b") == why


def test_no_leader_waiting_stale_and_a_changed_leader() -> None:
    fs = FormationState()
    assert formation.problem(replace(FORM, leader=0), fs, 0.0, "b") == "no leader set"
    assert formation.problem(FORM, fs, 0.0, "b") == "waiting for a"
    lead = ReferenceGenerator(LEAD_LIMITS)
    fs.take(message(lead, 0.0, 1, 0.0, 0.2), "a")
    assert formation.problem(FORM, fs, 4.7, "b") is None
    assert formation.problem(FORM, fs, 4.9, "b") == "a stale 5.1 s"
    fs.take(None, "c")  # FTH_FORM_LEAD now names c: a's state is forgotten
    assert formation.problem(replace(FORM, leader=3), fs, 3.0, "b") == "waiting for c"


def test_altitude_formation_mirrors_the_leaders_depth_plan_over_its_floor() -> None:
    plan = Plan(4.0, 0.1, 0.01, 4.2, 0.12, 0.0, 5.0, 0.4, 0.08, 1.0, DT)
    lead = LeaderState("a", 1, 0.0, 0.0, "depth", plan, 4.0, 10.0, True, 0, False)
    f = replace(FORM, frame="altitude", offset_m=0.5)
    d = formation.desired_plan(f, lead)
    assert (d.r, d.r_dot, d.p, d.target) == pytest.approx((6.5, -0.1, 6.3, 5.5))


def test_chain_is_published_upstream() -> None:
    lead = ReferenceGenerator(LEAD_LIMITS)
    msg = message(lead, 0.0, 1, 0.0, 0.1, chain=("x",))
    assert formation.chain_of("b", msg) == ("a", "x")
    assert formation.chain_of("b", None) == ()


# -- the mode in the core -----------------------------------------------------------------
def core_settings(**form: object) -> Settings:
    s = Settings()
    return replace(s, vehicle=replace(s.vehicle, name="b"),
                   formation=replace(FORM, **form))  # type: ignore[arg-type]


def test_formation_mode_is_refused_without_a_leader_or_when_disabled() -> None:
    assert ControlCore(core_settings(leader=0)).set_mode(0.0, Mode.FORMATION) == \
        "no leader: set FTH_FORM_LEAD"
    assert ControlCore(core_settings(enabled=False)).set_mode(0.0, Mode.FORMATION) == \
        "formation disabled: [formation].enabled"
    assert ControlCore(core_settings()).set_mode(0.0, Mode.FORMATION) is None


def test_core_in_formation_follows_the_leader_and_a_setpoint_leaves_it() -> None:
    core = ControlCore(core_settings(offset_m=0.5))
    assert core.set_mode(0.0, Mode.FORMATION) is None
    lead = ReferenceGenerator(LEAD_LIMITS)
    lead.reset(2.0)
    z = 2.0
    for k in range(200):
        now = k * DT
        core.tick(TickInputs(now, (Measurement(now, "depth", z + 0.002 * (k % 2)),)))
    assert core.engage(10.0) is None
    out = None
    for k in range(200, 1400):
        now = k * DT
        lead.step(DT, 3.0)
        msg = message(lead, 3.0, k // 20, received=now, delay=0.0) if k % 20 == 0 else None
        depth = Measurement(now, "depth", z + 0.002 * (k % 2))  # a perfect, live depth cell
        out = core.tick(TickInputs(now, (depth,), leader=msg))
        z = out.record.reference.r if out.record.reference else z  # a perfect vehicle
    assert out is not None and out.record.reference is not None
    assert out.record.reference.r == pytest.approx(3.5, abs=0.01)
    assert core.mode is Mode.FORMATION
    assert core.set_setpoint(70.0, Setpoint("depth", 3.0)) is None
    assert core.mode is not Mode.FORMATION


def test_a_new_offset_is_re_predicted_at_once_and_joined_within_the_limits() -> None:
    lead = ReferenceGenerator(LEAD_LIMITS)
    lead.reset(2.0)
    own = ReferenceGenerator(LIMITS)
    own.reset(3.0)
    fs = FormationState()
    f = FORM
    rs: list[float] = []
    for k in range(1200):
        now = k * DT
        if k == 400:
            f = replace(FORM, offset_m=2.0)  # FTH_FORM_OFFSET set in flight
        if k % 20 == 0:
            fs.take(message(lead, 2.0, k, now, 0.0), "a")
        formation.steer(f, fs, own, now, DT, "b", clamp, lambda c, x, s: None)
        rs.append(own.r)
    assert fs.desired is not None and fs.desired.r == pytest.approx(4.0)
    assert rs[-1] == pytest.approx(4.0, abs=1e-3)
    steps = [abs(b - a) for a, b in itertools.pairwise(rs)]
    assert max(steps) <= LIMITS.max_speed_mps * DT * 1.02
