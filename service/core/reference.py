"""Reference generator (SPEC §6): r, ṙ, r̈ toward a target within speed and acceleration limits.

The thesis smoothed steps with a fixed linear low-pass; this generator is the discrete
time-optimal profile instead: accelerate at the limit, cruise at the speed limit, and brake on
the discrete braking curve so the target is reached exactly, without overshoot, in the least
time the limits allow. The thrusters can then follow it, and `|ṙ| ≤ v_max`, `|r̈| ≤ a_max`
hold at every step for any sequence of targets and sample periods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from config.settings import ReferenceSettings

_SNAP = 1e-9  # below this distance and speed the reference sits on the target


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
    """State (r, ṙ, r̈) of the reference; `step` moves it one sample toward the target."""

    settings: ReferenceSettings
    r: float = 0.0
    r_dot: float = 0.0
    r_ddot: float = 0.0

    def reset(self, r: float, r_dot: float = 0.0) -> None:
        """Start from where the vehicle is (bumpless engage); speed clipped to the limit."""
        v_max = self.settings.max_speed_mps
        self.r, self.r_dot, self.r_ddot = r, max(-v_max, min(v_max, r_dot)), 0.0

    def step(self, dt: float, target: float, feed_forward_speed: float = 0.0) -> None:
        """Advance by dt toward `target`; `feed_forward_speed` lets a moving target lead."""
        if dt <= 0.0 or not math.isfinite(target):
            return
        v_max, a_max = self.settings.max_speed_mps, self.settings.max_accel_mps2
        error = target - self.r
        distance = abs(error)
        if distance < _SNAP and abs(self.r_dot) < _SNAP and feed_forward_speed == 0.0:
            self.r, self.r_dot, self.r_ddot = target, 0.0, 0.0
            return
        toward = math.copysign(1.0, error)
        approach = braking_speed(distance, toward * self.r_dot, a_max, dt)
        v_des = feed_forward_speed + toward * approach
        v_des = max(-v_max, min(v_max, v_des))
        accel = max(-a_max, min(a_max, (v_des - self.r_dot) / dt))
        v_next = max(-v_max, min(v_max, self.r_dot + accel * dt))
        r_next = self.r + (self.r_dot + v_next) * dt / 2.0  # exact for constant r̈ per step
        self.r_dot, self.r_ddot = v_next, accel
        if feed_forward_speed == 0.0 and (target - r_next) * error < 0.0:
            r_next = target  # rounding only: riding the braking curve lands on the target
        self.r = r_next
