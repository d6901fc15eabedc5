"""Reference generator (SPEC §6): r, ṙ, r̈ toward a target within speed and acceleration limits.

The thesis smoothed steps with a fixed linear low-pass; this generator plans the discrete
time-optimal profile instead: accelerate at the limit, cruise at the speed limit, and brake on
the discrete braking curve so the target is reached exactly, without overshoot, in the least
time the limits allow. A bang-bang acceleration would step the precise controller's r̈
feed-forward (a_max/γ ≈ 4 N on Medusa), so the profile then passes through a first-order
smoother of time constant τ. Its kernel is non-negative with unit gain, so it keeps every
bound of the profile: `|ṙ| ≤ v_max`, `|r̈| ≤ a_max`, no overshoot, at every step, for any
sequence of targets and sample periods — and r̈ becomes continuous (jerk ≤ 2·a_max/τ).

Each step first flies the period just ended at the acceleration decided at its start, then
decides the acceleration of the coming period: r̈ is what the thrusters will hold from now
(zero-order hold), and a new target starts the profile at this tick, not a period before it.
Read the other way round the feed-forward lagged its reference by a tick — 0.15 m/s of speed
error at the start of every step at 1.5 m/s², worth 2–5 % of overshoot on a 1 m step.

The limits (`Limits`) may be the vehicle's own (`[reference]` speed_fraction, accel_fraction,
config/capability.py): then they differ up and down, and speeding up the acceleration is the
fraction of what full thrust gives less the drag at the profile's speed, so the feed-forward
r̈ + drag − δ never asks more than the thrusters have (a share 1 − fraction is left for the
feedback); braking uses the fraction of full thrust the other way at rest (drag only helps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mypy_extensions import mypyc_attr

from config.capability import Capability, capability
from config.frozen import Frozen
from config.settings import ReferenceSettings, Settings
from config.types import Frame

_SNAP = 1e-9  # below this distance and speed the profile sits on the target
_SETTLED = 1e-6  # below this the smoothed output joins the profile on the target


def braking_speed(distance: float, speed: float, a_max: float, dt: float) -> float:
    """Largest speed at the end of this step from which braking at a_max still stops in
    `distance` (measured from the start of the step; `speed` is the speed now, toward it).

    Motion is integrated exactly for a constant acceleration per step (what the thrusters
    do under a zero-order hold). Braking from v' = (n + f)·a·dt moves a·dt²·(n²/2 + n·f + f/2)
    and this step moves (v + v')·dt/2; the total is linear in f on each n, so solve exactly.
    """
    budget = distance - speed * dt / 2.0
    if budget <= 0.0:
        return 0.0
    half = a_max * dt * dt / 2.0
    n = math.floor((-half + math.sqrt(half * half + 4.0 * half * budget)) / (2.0 * half))
    n = max(n, 0)
    f = (budget - half * n * n - n * a_max * dt * dt / 2.0) / (a_max * dt * dt * (n + 1))
    return (n + min(max(f, 0.0), 1.0)) * a_max * dt


@dataclass(frozen=True)
class Limits(Frozen):
    """The reference's limits per direction of r (pos: r increasing, neg: decreasing)."""

    speed_pos: float
    speed_neg: float
    accel_pos: float  # speeding up from rest toward pos
    accel_neg: float
    brake_pos: float  # braking a motion toward pos (constant: the braking curve's)
    brake_neg: float
    drag_linear: float = 0.0  # speeding up at speed s loses drag_linear s + drag_quad s²
    drag_quad: float = 0.0

    @classmethod
    def of(cls, settings: ReferenceSettings, cap: Capability | None = None,
           frame: Frame = "depth") -> Limits:
        """The limits `settings` give; fractions need the vehicle's capability `cap`, in the
        frame's directions (depth grows down, altitude up)."""
        v, a = settings.max_speed_mps, settings.max_accel_mps2
        fv, fa = settings.speed_fraction, settings.accel_fraction
        if cap is None or (fv <= 0.0 and fa <= 0.0):
            return cls(v, v, a, a, a, a)
        sp, sn = (fv * cap.speed_down, fv * cap.speed_up) if fv > 0.0 else (v, v)
        if fa > 0.0:
            ap, an = fa * cap.accel_down, fa * cap.accel_up
            lims = cls(sp, sn, ap, an, an, ap, fa * cap.drag_linear, fa * cap.drag_quad)
        else:
            lims = cls(sp, sn, a, a, a, a)
        return lims.flipped() if frame == "altitude" else lims  # altitude: r up is pos

    def flipped(self) -> Limits:
        """The same limits for r → −r (the other frame: depth grows down, altitude up)."""
        return Limits(self.speed_neg, self.speed_pos, self.accel_neg, self.accel_pos,
                      self.brake_neg, self.brake_pos, self.drag_linear, self.drag_quad)

    def as_tuple(self) -> tuple[float, ...]:
        """The fields in declaration order (the wire's order of a plan's limits)."""
        return (self.speed_pos, self.speed_neg, self.accel_pos, self.accel_neg,
                self.brake_pos, self.brake_neg, self.drag_linear, self.drag_quad)

    def speed(self, direction: float) -> float:
        """Top speed toward `direction` (its sign)."""
        return self.speed_pos if direction > 0.0 else self.speed_neg

    def speeding(self, direction: float, speed: float) -> float:
        """Acceleration allowed speeding up toward `direction` at `speed` (≥ 0) that way."""
        a = self.accel_pos if direction > 0.0 else self.accel_neg
        return max(a - self.drag_linear * speed - self.drag_quad * speed * speed, 0.0)

    def brake(self, direction: float) -> float:
        """Deceleration allowed braking a motion toward `direction`."""
        return self.brake_pos if direction > 0.0 else self.brake_neg


def reference_limits(settings: Settings, frame: Frame) -> Limits:
    """The limits of the reference in `frame` under `settings` (the vehicle's capability
    when `[reference]` gives fractions of it)."""
    ref = settings.reference
    cap = None
    if ref.speed_fraction > 0.0 or ref.accel_fraction > 0.0:
        cap = capability(settings.vehicle.model, settings.vehicle.thrusters)
    return Limits.of(ref, cap, frame)


@mypyc_attr(serializable=True)
@dataclass
class ReferenceGenerator:
    """Output (r, ṙ, r̈) and planned profile (p, ṗ, p̈); `step` moves one sample on."""

    settings: ReferenceSettings
    r: float = 0.0
    r_dot: float = 0.0
    r_ddot: float = 0.0
    p: float = 0.0
    p_dot: float = 0.0
    p_ddot: float = 0.0
    limits: Limits | None = None  # None: max_speed_mps and max_accel_mps2 of the settings
    _aim: float = 0.0  # the target p̈ was decided for (where the profile lands)

    def _limits(self) -> Limits:
        if self.limits is not None:
            return self.limits
        s = self.settings
        return Limits(s.max_speed_mps, s.max_speed_mps, s.max_accel_mps2, s.max_accel_mps2,
                      s.max_accel_mps2, s.max_accel_mps2)

    def reset(self, r: float, r_dot: float = 0.0) -> None:
        """Start from where the vehicle is (bumpless engage); speed clipped to the limit."""
        lim = self._limits()
        v = max(-lim.speed_neg, min(lim.speed_pos, r_dot))
        self.r, self.r_dot, self.r_ddot = r, v, 0.0
        self.p, self.p_dot, self.p_ddot = r, v, 0.0
        self._aim = r

    def step(self, dt: float, target: float) -> None:
        """Advance by dt toward `target`. A target's claimed speed (SET_POSITION_TARGET vz) is
        not used: the profile already runs at the largest speed from which it still stops on
        the target, so a lead could only carry it past (issue #12)."""
        if dt <= 0.0 or not math.isfinite(target):
            return
        self._fly(dt)
        self._aim = target
        if abs(target - self.p) < _SNAP and abs(self.p_dot) < _SNAP:
            self.p, self.p_dot, self.p_ddot = target, 0.0, 0.0  # on the target, at rest
        else:
            self.p_ddot = self._accel(dt, target)
        tau = self.settings.smoothing_s
        c = 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)
        self.r += c * (self.p - self.r)
        self.r_dot += c * (self.p_dot - self.r_dot)
        self.r_ddot += c * (self.p_ddot - self.r_ddot)
        if self.p == target and abs(self.r - target) < _SETTLED and abs(self.r_dot) < _SETTLED:
            self.r, self.r_dot, self.r_ddot = target, 0.0, 0.0

    def _accel(self, dt: float, target: float) -> float:
        """The profile's acceleration over the next dt from (p, ṗ) toward the target."""
        lim = self._limits()
        error = target - self.p
        distance = abs(error)
        toward = math.copysign(1.0, error)
        approach = braking_speed(distance, toward * self.p_dot, lim.brake(toward), dt)
        v_des = toward * min(approach, lim.speed(toward))
        want = (v_des - self.p_dot) / dt
        if self.p_dot == 0.0 or want * self.p_dot > 0.0:  # speeding up (or from rest):
            # the drag at the speed this step can end at (r̈ and ṙ are read together)
            ahead = abs(self.p_dot) + lim.speeding(want, 0.0) * dt
            a_max = lim.speeding(want, min(ahead, lim.speed(want)))
        else:  # braking the motion (and, crossing rest within the step, speeding up after)
            a_max = lim.brake(self.p_dot)
            if abs(want) * dt > abs(self.p_dot):
                a_max = min(a_max, lim.speeding(want, lim.speeding(want, 0.0) * dt))
        return max(-a_max, min(a_max, want))

    def _fly(self, dt: float) -> None:
        """The period just ended, flown at the acceleration decided at its start (what the
        thrusters held): a new target starts the profile now, not a period ago."""
        if self.p_ddot == 0.0 and self.p_dot == 0.0:
            return
        lim = self._limits()
        aim = self._aim
        v_next = max(-lim.speed_neg, min(lim.speed_pos, self.p_dot + self.p_ddot * dt))
        r_next = self.p + (self.p_dot + v_next) * dt / 2.0  # exact for constant p̈ per period
        if (aim - r_next) * (aim - self.p) < 0.0:
            r_next = aim  # rounding only: riding the braking curve lands on the target
        self.p, self.p_dot = r_next, v_next
        if abs(aim - self.p) < _SNAP and abs(self.p_dot) < _SNAP:
            self.p, self.p_dot = aim, 0.0
