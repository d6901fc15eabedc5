"""The vehicle description: heave model (SPEC §2) and thruster curve (SPEC §3).

This is the physics both the brain (believed parameters) and the simulated world (true
parameters) use, so it lives below both. Pure functions, SI units, SPEC §1 signs:
depth z positive down, thrust T positive pushes down, command u in rpm % positive down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from config.frozen import Frozen
from config.schema import num

Speed = TypeVar("Speed", float, npt.NDArray[np.float64])  # one vehicle, or many at once


def heave_rk4_step(alpha: float, beta: float, z: Speed, w: Speed, h: float, f0: Speed,
                   f_half: Speed, f1: Speed, steps: int = 1) -> tuple[Speed, Speed]:
    """`steps` RK4 steps h of z¨ = α ż + β ż|ż| + f: the one heave integrator of the project.

    `f` is the rest of the acceleration (γ (T + F) + δ) at the stage times 0, h/2 and h, so a
    lagged thrust is sampled at its stages and a constant one passes the same value thrice;
    with `steps` > 1 the same f acts in every step (a held command: the plant's common case,
    integrated here in one call instead of one call per step). Works on floats (the world)
    and on numpy arrays of many vehicles (the identification's simulator) alike; returns
    (z, ż) after the steps.
    """
    half, sixth = 0.5 * h, h / 6.0
    for _ in range(steps):
        a1 = (alpha + beta * abs(w)) * w + f0
        w2 = w + half * a1
        a2 = (alpha + beta * abs(w2)) * w2 + f_half
        w3 = w + half * a2
        a3 = (alpha + beta * abs(w3)) * w3 + f_half
        w4 = w + h * a3
        a4 = (alpha + beta * abs(w4)) * w4 + f1
        z = z + sixth * (w + 2.0 * (w2 + w3) + w4)
        w = w + sixth * (a1 + 2.0 * (a2 + a3) + a4)
    return z, w


@dataclass(frozen=True)
class HeaveModel(Frozen):
    """z¨ = α ż + β ż|ż| + γ T + δ   (thesis eq. 3)."""

    alpha: float = num(-0.1300, -10.0, 0.0, "linear drag / (m + Ma), α", "1/s")
    beta: float = num(-2.4338, -100.0, 0.0, "quadratic drag / (m + Ma), β", "1/m")
    gamma: float = num(0.0202, 1e-4, 1.0, "1 / (m + Ma), γ", "1/kg")
    delta: float = num(-0.0222, -20.0, 20.0,
                       "net buoyancy (W + B)/(m + Ma), δ; positive sinks (SPEC §2)", "m/s²")
    mass: float = num(30.0, 0.1, 10000.0, "dry mass m, for the derived added mass", "kg")

    def acceleration(self, w: float, thrust: float) -> float:
        """Heave acceleration z¨ for heave velocity w (m/s) and thrust T (N)."""
        return self.alpha * w + self.beta * w * abs(w) + self.gamma * thrust + self.delta

    def hold_thrust(self) -> float:
        """Thrust that holds the vehicle still (z¨ = 0 at ż = 0): T = −δ/γ."""
        return -self.delta / self.gamma

    def scaled(self, alpha: float = 1.0, beta: float = 1.0, gamma: float = 1.0,
               delta: float = 1.0) -> HeaveModel:
        """The same vehicle with each parameter multiplied (mismatch experiments)."""
        return replace(self, alpha=self.alpha * alpha, beta=self.beta * beta,
                       gamma=self.gamma * gamma, delta=self.delta * delta)

    # Physical parameters derived from (α, β, γ, δ), SPEC §2.
    @property
    def total_mass(self) -> float:
        """m + Ma = 1/γ (kg)."""
        return 1.0 / self.gamma

    @property
    def added_mass(self) -> float:
        """Ma = 1/γ − m (kg)."""
        return 1.0 / self.gamma - self.mass

    @property
    def z_w(self) -> float:
        """Linear drag coefficient Zw = α/γ (kg/s)."""
        return self.alpha / self.gamma

    @property
    def z_ww(self) -> float:
        """Quadratic drag coefficient Zw|w| = β/γ (kg/m)."""
        return self.beta / self.gamma

    @property
    def net_buoyancy(self) -> float:
        """W + B = δ/γ (N), positive sinks."""
        return self.delta / self.gamma

    def terminal_speed(self, thrust: float) -> float:
        """Steady heave speed under a constant thrust (m/s, positive down)."""
        force = self.gamma * thrust + self.delta  # acceleration the drag must cancel
        if force == 0.0:
            return 0.0
        a, b = -self.beta, -self.alpha  # drag: b w + a w|w| = force
        sign = 1.0 if force > 0 else -1.0
        f = abs(force)
        if a == 0.0:
            return sign * f / b
        return sign * (-b + math.sqrt(b * b + 4.0 * a * f)) / (2.0 * a)


@dataclass(frozen=True)
class ThrusterCurve(Frozen):
    """Command ↔ thrust of the vertical thrusters (thesis eq. 5 and its inverse, eq. 9).

    T(u) = up_a u² + up_b u for u < 0 (pushing up, T < 0), down_a u² + down_b u for u ≥ 0.
    Each branch is a quadratic through the origin; the inverse solves the branch that matches
    the sign of T after saturating T to the range the commands can give. Within ±`dead_band`
    of neutral the thrusters give nothing (an ESC's dead band: ArduSub's ±25 µs is ±6.25 %),
    so the inverse never asks for a nonzero thrust from inside it: it lifts the command to
    the band's edge.
    """

    up_a: float = num(-8.9241e-3, -1.0, 1.0, "u² coefficient of the up branch (u < 0)", "N/%²")
    up_b: float = num(-2.2773e-3, -1.0, 1.0, "u coefficient of the up branch (u < 0)", "N/%")
    down_a: float = num(8.4661e-3, -1.0, 1.0, "u² coefficient of the down branch (u ≥ 0)",
                        "N/%²")
    down_b: float = num(18.9623e-3, -1.0, 1.0, "u coefficient of the down branch (u ≥ 0)", "N/%")
    u_min: float = num(-100.0, -100.0, 0.0, "most negative (upward) command", "%")
    u_max: float = num(100.0, 0.0, 100.0, "most positive (downward) command", "%")
    dead_band: float = num(0.0, 0.0, 50.0, "commands closer to neutral than this give no "
                                           "thrust (the ESC's dead band); a nonzero thrust is "
                                           "never commanded from inside it", "%")

    def thrust(self, u: float) -> float:
        """Thrust (N) produced by command u (rpm %); u is saturated to the range first."""
        u = min(max(u, self.u_min), self.u_max)
        if abs(u) < self.dead_band:
            return 0.0
        if u < 0.0:
            # The fitted up-branch crosses zero at u = −b/a ≈ −0.26 %: below that magnitude the
            # curve would push (a hair) downward, so clip it to zero to keep T(u) monotonic.
            return min(self.up_a * u * u + self.up_b * u, 0.0)
        return max(self.down_a * u * u + self.down_b * u, 0.0)

    @cached_property
    def t_min(self) -> float:
        """Most upward thrust (N, negative); cached, the governor asks every tick."""
        return self.thrust(self.u_min)

    @cached_property
    def t_max(self) -> float:
        """Most downward thrust (N, positive); cached, the governor asks every tick."""
        return self.thrust(self.u_max)

    def saturate(self, thrust: float) -> float:
        """Thrust clipped to what the thrusters can give; NaN is treated as no thrust."""
        if math.isnan(thrust):
            return 0.0
        return min(max(thrust, self.t_min), self.t_max)

    def command(self, thrust: float) -> float:
        """Command u (rpm %) for a demanded thrust (eq. 9): saturate, then invert the branch."""
        t = self.saturate(thrust)
        if t == 0.0:
            return 0.0
        a, b = (self.down_a, self.down_b) if t > 0.0 else (self.up_a, self.up_b)
        # a u² + b u − t = 0; for both branches the root on the branch's side is
        # u = (−b + √(b² + 4 a t)) / 2a (a > 0, t > 0 gives u > 0; a < 0, t < 0 gives u < 0).
        disc = max(b * b + 4.0 * a * t, 0.0)
        u = t / b if a == 0.0 else (-b + math.sqrt(disc)) / (2.0 * a)
        if abs(u) < self.dead_band:  # inside it nothing would come: the band's edge
            u = math.copysign(self.dead_band, u)
        return min(max(u, self.u_min), self.u_max)
