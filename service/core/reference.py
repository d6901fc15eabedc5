"""Reference generator (SPEC §6): r, ṙ, r̈ toward a target within speed and acceleration limits.

The thesis smoothed steps with a fixed linear low-pass; this generator plans the discrete
time-optimal profile instead: accelerate at the limit, cruise at the speed limit, and brake on
the discrete braking curve so the target is reached exactly, without overshoot, in the least
time the limits allow. A bang-bang acceleration would step the precise controller's r̈
feed-forward (a_max/γ ≈ 4 N on Medusa), so the profile then passes through a first-order
smoother of time constant τ. Its kernel is non-negative with unit gain, so it keeps every
bound of the profile: `|ṙ| ≤ v_max`, `|r̈| ≤ a_max`, no overshoot, at every step, for any
sequence of targets and sample periods — and r̈ becomes continuous (jerk ≤ 2·a_max/τ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from config.settings import ReferenceSettings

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

    def reset(self, r: float, r_dot: float = 0.0) -> None:
        """Start from where the vehicle is (bumpless engage); speed clipped to the limit."""
        v_max = self.settings.max_speed_mps
        v = max(-v_max, min(v_max, r_dot))
        self.r, self.r_dot, self.r_ddot = r, v, 0.0
        self.p, self.p_dot, self.p_ddot = r, v, 0.0

    def step(self, dt: float, target: float) -> None:
        """Advance by dt toward `target`. A target's claimed speed (SET_POSITION_TARGET vz) is
        not used: the profile already runs at the largest speed from which it still stops on
        the target, so a lead could only carry it past (issue #12)."""
        if dt <= 0.0 or not math.isfinite(target):
            return
        self._plan(dt, target)
        tau = self.settings.smoothing_s
        c = 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)
        self.r += c * (self.p - self.r)
        self.r_dot += c * (self.p_dot - self.r_dot)
        self.r_ddot += c * (self.p_ddot - self.r_ddot)
        if self.p == target and abs(self.r - target) < _SETTLED and abs(self.r_dot) < _SETTLED:
            self.r, self.r_dot, self.r_ddot = target, 0.0, 0.0

    def _plan(self, dt: float, target: float) -> None:
        """One step of the time-optimal profile (p, ṗ, p̈) toward the target."""
        v_max, a_max = self.settings.max_speed_mps, self.settings.max_accel_mps2
        error = target - self.p
        distance = abs(error)
        if distance < _SNAP and abs(self.p_dot) < _SNAP:
            self.p, self.p_dot, self.p_ddot = target, 0.0, 0.0
            return
        toward = math.copysign(1.0, error)
        approach = braking_speed(distance, toward * self.p_dot, a_max, dt)
        v_des = max(-v_max, min(v_max, toward * approach))
        accel = max(-a_max, min(a_max, (v_des - self.p_dot) / dt))
        v_next = max(-v_max, min(v_max, self.p_dot + accel * dt))
        r_next = self.p + (self.p_dot + v_next) * dt / 2.0  # exact for constant r̈ per step
        self.p_dot, self.p_ddot = v_next, accel
        if (target - r_next) * error < 0.0:
            r_next = target  # rounding only: riding the braking curve lands on the target
        self.p = r_next
