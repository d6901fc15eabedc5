"""Thrust excitation for the identification manoeuvre: multi-level PRBS or chirp in a depth band.

Least squares on z¨ = α ż + β ż|ż| + γ T + δ (SPEC §4) needs thrust of both signs and heave
speeds over a range (α and β only separate when |ż| varies), so the PRBS steps alternate
direction with random levels and hold times long enough to approach terminal speed. A band
guard turns the vehicle around whenever it leaves [band_top_m, band_bottom_m], and the caller's
envelope (max depth, stale depth) stays in charge above this. Pure: no clock, no I/O; the
random sequence comes from a seed so a manoeuvre can be repeated exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from mypy_extensions import mypyc_attr

from config.frozen import Frozen

ExcitationKind = Literal["prbs", "chirp"]


GUARD_MIN_PCT = 25.0  # the band guard turns the vehicle with at least this command (rpm %)


@dataclass(frozen=True)
class ExcitationPlan(Frozen):
    """What the manoeuvre does (rpm %, seconds, metres)."""

    kind: ExcitationKind = "prbs"
    duration_s: float = 300.0
    band_top_m: float = 2.0  # shallowest depth the guard allows
    band_bottom_m: float = 8.0  # deepest depth the guard allows
    bias_pct: float = 0.0  # command added to every level (e.g. the hold command)
    level_min_pct: float = 10.0  # smallest PRBS step magnitude (slow drifts are where α shows)
    level_max_pct: float = 90.0  # largest PRBS step magnitude (and chirp amplitude)
    hold_min_s: float = 3.0
    hold_max_s: float = 10.0
    chirp_f0_hz: float = 0.02
    chirp_f1_hz: float = 0.3
    seed: int = 1

    def __post_init__(self) -> None:
        """Check the plan's ranges."""
        if not 0.0 <= self.band_top_m < self.band_bottom_m:
            raise ValueError(f"depth band must be 0 ≤ top < bottom; got {self.band_top_m}, "
                             f"{self.band_bottom_m}")
        if not 0.0 < self.level_min_pct <= self.level_max_pct <= 100.0:
            raise ValueError("levels must satisfy 0 < level_min ≤ level_max ≤ 100")
        if not 0.0 < self.hold_min_s <= self.hold_max_s:
            raise ValueError("holds must satisfy 0 < hold_min ≤ hold_max")
        if self.duration_s <= 0.0:
            raise ValueError("duration must be positive")


def band_refusal(plan: ExcitationPlan, max_depth_m: float, surface_margin_m: float) -> str | None:
    """Why the plan's band is outside the safety envelope (None: it fits): the band must end
    `surface_margin_m` above max depth, or the guard would turn the vehicle in the breach."""
    limit = max_depth_m - surface_margin_m
    if plan.band_bottom_m > limit:
        return (f"band bottom {plan.band_bottom_m:g} m beyond max depth - margin "
                f"({limit:g} m)")
    return None


@mypyc_attr(serializable=True)
@dataclass
class Excitation:
    """The command generator: `command(t, depth)` → rpm % (positive down), `done(t)`."""

    plan: ExcitationPlan
    guarding: int = 0  # −1 turned up at the bottom of the band, +1 turned down at the top
    guard_events: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)
    _switch_t: float = 0.0
    _level: float = 0.0
    _sign: float = 1.0

    def __post_init__(self) -> None:
        """Seed the generator; the first step dives into the band."""
        self._rng = np.random.default_rng(self.plan.seed)
        self._sign = 1.0  # start by diving into the band
        self._level = self._draw_level()
        self._switch_t = self._draw_hold()

    def _draw_level(self) -> float:
        """The next PRBS step magnitude."""
        p = self.plan
        return float(self._rng.uniform(p.level_min_pct, p.level_max_pct))

    def _draw_hold(self) -> float:
        """The next PRBS hold time."""
        p = self.plan
        return float(self._rng.uniform(p.hold_min_s, p.hold_max_s))

    def done(self, t: float) -> bool:
        """The manoeuvre's time is up."""
        return t >= self.plan.duration_s

    def _prbs(self, t: float) -> float:
        """The multi-level PRBS value at t (switching when its hold is over)."""
        if t >= self._switch_t:
            self._sign = -self._sign
            self._level = self._draw_level()
            self._switch_t = t + self._draw_hold()
        return self._sign * self._level

    def _chirp(self, t: float) -> float:
        """A linear chirp from chirp_f0_hz to chirp_f1_hz over the duration."""
        p = self.plan
        rate = (p.chirp_f1_hz - p.chirp_f0_hz) / p.duration_s
        phase = 2.0 * math.pi * (p.chirp_f0_hz * t + 0.5 * rate * t * t)
        return p.level_max_pct * math.sin(phase)

    def command(self, t: float, depth: float | None) -> float:
        """rpm % at time t given the latest depth (None: unknown, the guard cannot act)."""
        p = self.plan
        u = self._prbs(t) if p.kind == "prbs" else self._chirp(t)
        if depth is not None and math.isfinite(depth):
            margin = 0.1 * (p.band_bottom_m - p.band_top_m)
            if depth > p.band_bottom_m:
                self._turn(-1)
            elif depth < p.band_top_m:
                self._turn(+1)
            elif self.guarding and p.band_top_m + margin < depth < p.band_bottom_m - margin:
                self.guarding = 0  # back well inside: the sequence resumes
        if self.guarding:
            u = self.guarding * max(abs(u), p.level_min_pct, GUARD_MIN_PCT)
            if p.kind == "prbs":
                self._sign = float(self.guarding)  # the next step reverses from here
        return float(min(max(u + p.bias_pct, -100.0), 100.0))

    def _turn(self, direction: int) -> None:
        """Start (or keep) turning the vehicle back into the band."""
        if self.guarding != direction:
            self.guarding = direction
            self.guard_events += 1
