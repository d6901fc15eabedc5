"""Vertical formation (issue #17): follow a leader's predicted vertical state plus an offset.

Every vehicle publishes its reference as a rollable `Plan` (the smoothed output, the
time-optimal profile beneath it, its target and its limits) with a wall-clock stamp. A
follower turns the leader's newest plan into its own frame (depth, or altitude over each
vehicle's own floor), adds the offset, and rolls a copy of the leader's reference generator
forward to its own time: the leader's planned motion compensates the link's delay and the
messages lost between. Its own reference is that desired trajectory plus a catch-up error
driven to zero inside the speed and acceleration the leader leaves of the follower's own
limits, so a rejoin and a corrected prediction are bumpless. A leader that is unknown,
stale, skewed, in failsafe, not engaged or in a cycle is not followed: the follower brakes to
a hold and says why. The envelope stays above all of it (the tick's `clamp` and governor).
Pure: no clock, no I/O; times are the caller's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from mypy_extensions import mypyc_attr

from config.frozen import Frozen
from config.settings import FormationSettings, ReferenceSettings
from config.types import Frame, Reason, Severity
from service.core.reference import Limits, ReferenceGenerator

REPEAT_FRACTION = 0.25  # a new plan goes out at once and again this share of a period later
CHAIN_MAX = 16  # leaders named upstream at most (a longer chain is refused as a cycle)
_SLACK_FLOOR = 0.01  # the catch-up keeps at least this fraction of the follower's limits
Emit = Callable[[str, str, int], None]  # (code, text, severity)
Clamp = Callable[[float], tuple[float, int]]  # the envelope's range for a target


@dataclass(frozen=True)
class Plan(Frozen):
    """A reference as a plan another vehicle can roll forward: output (r, ṙ, r̈), the
    time-optimal profile beneath it (p, ṗ, p̈), its target, its limits and tick period."""

    r: float
    r_dot: float
    r_ddot: float
    p: float
    p_dot: float
    p_ddot: float
    target: float
    max_speed_mps: float
    max_accel_mps2: float
    smoothing_s: float
    dt: float  # the publisher's tick period (s): the roll steps on it
    # the per-direction limits the publisher's reference really runs within, in the plan's
    # frame (None, from an older publisher: max_speed_mps and max_accel_mps2 both ways)
    limits: Limits | None = None

    def mirrored(self, pivot: float) -> Plan:
        """The same plan in the other frame: x → pivot − x, rates negated (h = f − z), the
        limits' directions swapped."""
        return replace(self, r=pivot - self.r, r_dot=-self.r_dot, r_ddot=-self.r_ddot,
                       p=pivot - self.p, p_dot=-self.p_dot, p_ddot=-self.p_ddot,
                       target=pivot - self.target,
                       limits=None if self.limits is None else self.limits.flipped())

    def shifted(self, offset: float) -> Plan:
        """The plan moved by `offset` (the follower's desired trajectory)."""
        return replace(self, r=self.r + offset, p=self.p + offset,
                       target=self.target + offset)


@dataclass(frozen=True)
class LeaderState(Frozen):
    """One formation message of the leader as the follower received it."""

    vehicle: str
    seq: int
    received: float  # the follower's tick clock when it arrived (s)
    delay_s: float  # the follower's wall clock at arrival − the leader's stamp (delay + skew)
    frame: Frame  # the frame of `plan`
    plan: Plan
    z: float  # the leader's depth estimate (m)
    floor: float | None  # the leader's believed floor depth (m), None while unknown
    engaged: bool
    failsafe: int  # the leader's latched failsafe Reason bits (0: none)
    holding: bool  # its own formation lost its leader: it holds
    chain: tuple[str, ...] = ()  # its leaders upstream, nearest first


@dataclass(frozen=True)
class Published(Frozen):
    """What this vehicle tells the fleet of itself (the caller stamps and sends it)."""

    frame: Frame
    plan: Plan
    z: float
    floor: float | None
    engaged: bool
    failsafe: int
    holding: bool
    leader: str  # whom it follows ("" none)
    chain: tuple[str, ...]
    error: float | None  # its offset error (estimate − desired) while it follows

    def heard(self, vehicle: str, seq: int, received: float, delay_s: float) -> LeaderState:
        """This state as a follower gets it: from `vehicle`, arrived at `received`."""
        return LeaderState(vehicle, seq, received, delay_s, self.frame, self.plan, self.z,
                           self.floor, self.engaged, self.failsafe, self.holding, self.chain)


@mypyc_attr(serializable=True)
@dataclass
class FormationState:
    """What formation mode remembers between ticks."""

    leader: LeaderState | None = None  # the newest message of the configured leader
    fresh: bool = False  # `leader` came since the last steer
    roll: ReferenceGenerator | None = None  # the desired trajectory, rolled on
    desired: Plan | None = None  # the plan `roll` started from (the newest message's)
    desired_for: tuple[float, str] = (0.0, "")  # the (offset, frame) `desired` was made for
    roll_t: float = 0.0  # the tick time `roll` stands at
    last_d: tuple[float, float, float] | None = None  # desired (y, ẏ, ÿ) at the last tick
    catchup: ReferenceGenerator | None = None  # own reference − desired, driven to zero
    following: bool = False  # the leader is followed (else held, or not yet joined)
    hold: float | None = None  # the hold target while the leader is not followed
    why: str = ""  # why not following (said once per cause)

    def take(self, leader: LeaderState | None, name: str | None) -> None:
        """Keep the newest message of leader `name` (another vehicle's is ignored)."""
        if leader is None or leader.vehicle != name:
            if self.leader is not None and self.leader.vehicle != name:
                self.leader, self.roll = None, None  # the leader changed: forget the old one
            return
        if self.leader is None or leader.seq != self.leader.seq or (
                leader.received != self.leader.received):
            self.leader, self.fresh = leader, True

    def leave(self) -> None:
        """Formation mode ends (or the envelope takes over): the next join starts afresh."""
        self.catchup, self.following, self.hold, self.why = None, False, None, ""


def age(leader: LeaderState, now: float) -> float:
    """How old the leader's state is at our tick time `now` (delay + time since arrival)."""
    return leader.delay_s + (now - leader.received)


def chain_of(own: str, leader: LeaderState | None) -> tuple[str, ...]:
    """The leaders upstream of `own` (nearest first) as this vehicle publishes them."""
    if leader is None:
        return ()
    return ((leader.vehicle, *leader.chain))[:CHAIN_MAX]


def problem(f: FormationSettings, fs: FormationState, now: float, own: str) -> str | None:
    """Why the leader cannot be followed now (None: it can), in one short line."""
    name = f.leader_name
    if name is None:
        return "no leader set"
    if name == own:
        return f"{own} cannot lead itself"
    lead = fs.leader
    if lead is None:
        return f"waiting for {name}"
    upstream = chain_of(own, lead)
    if own in upstream or len(lead.chain) >= CHAIN_MAX:
        return f"cycle {own}>{'>'.join(upstream)} refused"
    if lead.delay_s < -f.max_skew_s:
        return f"{name} clock skew {-lead.delay_s:.1f} s"
    a = age(lead, now)
    if a > f.max_age_s:
        return f"{name} stale {a:.1f} s"
    if lead.failsafe:
        return f"{name} in failsafe"
    if not lead.engaged:
        return f"{name} not engaged"
    needs_floor = lead.frame != f.frame or (f.frame == "altitude" and not f.prediction)
    if needs_floor and lead.floor is None:
        return f"{name} floor unknown"
    return None


def desired_plan(f: FormationSettings, lead: LeaderState) -> Plan:
    """The leader's plan in our frame plus our offset (`problem` checked the floor)."""
    plan = lead.plan
    if lead.frame != f.frame:
        assert lead.floor is not None
        plan = plan.mirrored(lead.floor)
    return plan.shifted(f.offset_m)


def unpredicted(f: FormationSettings, lead: LeaderState) -> float:
    """Without prediction: the leader's last estimate in our frame plus our offset."""
    y = lead.z if f.frame == "depth" else (lead.floor or 0.0) - lead.z
    return y + f.offset_m


def generator_of(plan: Plan) -> ReferenceGenerator:
    """A reference generator in the plan's state with the plan's limits (per direction
    when the publisher sent them, so an asymmetric leader is rolled as it runs)."""
    gen = ReferenceGenerator(ReferenceSettings(plan.max_speed_mps, plan.max_accel_mps2,
                                               plan.smoothing_s), limits=plan.limits)
    gen.r, gen.r_dot, gen.r_ddot = plan.r, plan.r_dot, plan.r_ddot
    gen.p, gen.p_dot, gen.p_ddot = plan.p, plan.p_dot, plan.p_ddot
    return gen


def plan_of(gen: ReferenceGenerator, target: float, dt: float) -> Plan:
    """The plan a generator stands at (what a vehicle publishes of its reference)."""
    s = gen.settings
    return Plan(gen.r, gen.r_dot, gen.r_ddot, gen.p, gen.p_dot, gen.p_ddot, target,
                s.max_speed_mps, s.max_accel_mps2, s.smoothing_s, dt, gen.limits)


def roll_to(gen: ReferenceGenerator, t0: float, t: float, target: float,
            dt: float) -> tuple[float, tuple[float, float, float]]:
    """Step `gen` from time t0 on the plan's period up to t (the last fraction as a shorter
    step, so it stands at t); the time it stands at and its (y, ẏ, ÿ) there. A t before
    t0 is extrapolated back at constant r̈ and leaves `gen` where it was."""
    if t < t0:
        h = t - t0
        return t0, (gen.r + gen.r_dot * h + 0.5 * gen.r_ddot * h * h,
                    gen.r_dot + gen.r_ddot * h, gen.r_ddot)
    while t0 + dt <= t + 1e-9:
        gen.step(dt, target)
        t0 += dt
    if t - t0 > 1e-9:
        gen.step(t - t0, target)
        t0 = t
    return t0, (gen.r, gen.r_dot, gen.r_ddot)


def _desired(f: FormationSettings, fs: FormationState, now: float,
             dt: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The desired (y, ẏ, ÿ) at the previous tick and now, under the newest prediction."""
    lead = fs.leader
    assert lead is not None
    plan = fs.desired
    if fs.fresh or fs.roll is None or plan is None or fs.desired_for != (f.offset_m, f.frame):
        # re-predict from the newest message (or for a new offset or frame)
        plan = fs.desired = desired_plan(f, lead)
        fs.desired_for = (f.offset_m, f.frame)
        fs.roll, fs.fresh = generator_of(plan), False
        start = now - max(age(lead, now), 0.0)
        fs.roll_t, prev = roll_to(fs.roll, start, now - dt, plan.target, plan.dt)
    else:
        prev = fs.last_d if fs.last_d is not None else roll_to(
            fs.roll, fs.roll_t, now - dt, plan.target, plan.dt)[1]
    fs.roll_t, d = roll_to(fs.roll, fs.roll_t, now, plan.target, plan.dt)
    fs.last_d = d
    return prev, d


def _hold(ref: ReferenceGenerator, clamp: Clamp) -> tuple[float, int]:
    """Where braking at the limit from the reference's speed stops, inside the envelope."""
    a = own_limits(ref).brake(ref.r_dot)
    return clamp(ref.r + ref.r_dot * abs(ref.r_dot) / (2.0 * a))


def _from_output(ref: ReferenceGenerator) -> None:
    """Let the time-optimal profile start from the output (continuous after formation)."""
    ref.p, ref.p_dot, ref.p_ddot = ref.r, ref.r_dot, ref.r_ddot


def own_limits(ref: ReferenceGenerator) -> Limits:
    """The limits our reference runs within (the vehicle's own when configured so)."""
    return ref.limits if ref.limits is not None else Limits.of(ref.settings)


def steer(f: FormationSettings, fs: FormationState, ref: ReferenceGenerator, now: float,
          dt: float, own: str, clamp: Clamp, emit: Emit) -> tuple[float, int]:
    """One tick of formation on the reference `ref`: follow the desired trajectory, or brake
    to a hold and say why; the target shown and its Reason bits."""
    why = problem(f, fs, now, own)
    if why is not None:
        if fs.hold is None or why != fs.why:
            if fs.hold is None:
                _from_output(ref)
                fs.hold = _hold(ref, clamp)[0]
            emit("formation", f"formation hold: {why}"[:50], Severity.WARNING)
        fs.catchup, fs.following, fs.why = None, False, why
        ref.step(dt, fs.hold)
        return fs.hold, Reason.LEADER_LOST
    prev, d = _desired(f, fs, now, dt)
    lead = fs.leader
    assert lead is not None
    if not fs.following:
        emit("formation", f"formation: following {lead.vehicle}"[:50], Severity.NOTICE)
        fs.following, fs.hold, fs.why, fs.catchup = True, None, "", None
    if not f.prediction:
        target, bits = clamp(unpredicted(f, lead))
        ref.step(dt, target)
        return target, bits
    target, bits = clamp(d[0])
    lim = own_limits(ref)
    speed, accel = _band(lim)
    if bits or not (-speed[1] < d[1] < speed[0] and -accel[1] < d[2] < accel[0]):
        # beyond the envelope or our own limits: chase it with the plain generator
        if fs.catchup is not None:
            _from_output(ref)
        fs.catchup = None
        ref.step(dt, target)
        return target, bits
    _catch_up(f, lim, fs, ref, prev, d, dt)
    return d[0], 0


def _band(lim: Limits) -> tuple[tuple[float, float], tuple[float, float]]:
    """((speed up r, speed down r), (r̈ up, r̈ down)) our reference may have: r̈ > 0 is
    speeding toward r's positive side or braking a motion toward its negative side."""
    return ((lim.speed_pos, lim.speed_neg),
            (min(lim.accel_pos, lim.brake_neg), min(lim.accel_neg, lim.brake_pos)))


def catch_up_limits(lim: Limits, d: tuple[float, float, float]) -> Limits:
    """What the desired motion (ḋ, d̈) leaves of our limits to the error e = r − d, each
    way: r = d + e stays inside them (a floor keeps a little authority at the edge)."""
    (vp, vn), (ap, an) = _band(lim)
    fv, fa = _SLACK_FLOOR * min(vp, vn), _SLACK_FLOOR * min(ap, an)
    up, down = max(ap - d[2], fa), max(an + d[2], fa)
    return Limits(max(vp - d[1], fv), max(vn + d[1], fv), up, down, down, up)


def _catch_up(f: FormationSettings, lim: Limits, fs: FormationState, ref: ReferenceGenerator,
              prev: tuple[float, float, float], d: tuple[float, float, float],
              dt: float) -> None:
    """Own reference = desired + an error driven to zero within what the desired motion
    leaves of our limits; the error starts from the reference (bumpless)."""
    e = fs.catchup
    if e is None:
        e = fs.catchup = ReferenceGenerator(replace(ref.settings,
                                                    smoothing_s=f.catch_up_smoothing_s))
    # the error the reference stands at under the newest prediction: a corrected prediction
    # or a new offset moves the whole error state (output and profile), so it is planned
    jr, jv, ja = (ref.r - prev[0] - e.r, ref.r_dot - prev[1] - e.r_dot,
                  ref.r_ddot - prev[2] - e.r_ddot)
    e.r, e.r_dot, e.r_ddot = e.r + jr, e.r_dot + jv, e.r_ddot + ja
    e.p, e.p_dot, e.p_ddot = e.p + jr, e.p_dot + jv, e.p_ddot + ja
    e.limits = catch_up_limits(lim, d)
    e.step(dt, 0.0)
    ref.r, ref.r_dot, ref.r_ddot = d[0] + e.r, d[1] + e.r_dot, d[2] + e.r_ddot
    _from_output(ref)


def published(fs: FormationState, ref: ReferenceGenerator, in_formation: bool,
              target: float | None, dt: float) -> Plan:
    """The plan this vehicle publishes: the desired trajectory it converges on while it
    follows (so a chain rolls its leader's plan on), else its own reference."""
    if in_formation and fs.following and fs.roll is not None and fs.desired is not None:
        return plan_of(fs.roll, fs.desired.target, dt)
    return plan_of(ref, ref.r if target is None or not math.isfinite(target) else target, dt)


def plan_target(fs: FormationState, ref: ReferenceGenerator, in_formation: bool,
                target: float | None) -> float:
    """The target of the plan `published` would give, without building it (the publishing
    schedule asks every tick)."""
    if in_formation and fs.following and fs.roll is not None and fs.desired is not None:
        return fs.desired.target
    return ref.r if target is None or not math.isfinite(target) else target


@mypyc_attr(serializable=True)
@dataclass
class Schedule:
    """When a vehicle publishes its formation state: every period, and at once when its
    plan's target changes (a new setpoint, or a follower's new desired trajectory) with one
    repeat a quarter period later, so the fleet learns of a new plan one radio delay later,
    not up to a period after it, even when the first copy is lost."""

    period: float
    on_change: bool = True
    due: float = -math.inf
    target: float | None = None

    def now_due(self, now: float, target: float) -> bool:
        """Whether to publish at `now` the plan with `target` (if so, it counts as sent)."""
        changed = self.on_change and self.target is not None and (
            abs(target - self.target) > 1e-6)
        self.target = target
        if changed:
            self.due = now + REPEAT_FRACTION * self.period
            return True
        if now < self.due - 1e-9:
            return False
        self.due = self.due + self.period if now - self.due < self.period else now + self.period
        return True

