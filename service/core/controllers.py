"""The three vertical controllers of SPEC §7; each maps (reference, estimate) to thrust T (N).

Every law is written as `T = law(reference, y, ẏ, δ̂, I)` with an explicit integral state I.
The integral is advanced only after the safety governor decided what thrust was applied, and
its anti-windup acts only on what the integral is responsible for (`guarded_rate`): while the
command is saturated the error term is not integrated in the saturated direction
(conditional integration), and back-calculation unwinds only the integral's own push toward
that direction, never past zero. A saturation caused by the feed-forward (r̈, δ̂, drag) thus
leaves the integral alone, instead of winding it the other way so the vehicle stops short and
creeps in once the reference arrives.

Bumpless transfer (`align`): the integral is seeded with what holding still needs (the δ̂
estimate), and the difference between the thrust already applied and what the law asks is
carried by a transfer offset that decays with time constant τ. Engaging or switching thus
never jumps the thrust, and no slow integral has to unwind a transfer bias.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

from mypy_extensions import mypyc_attr

from config.frozen import Frozen
from config.settings import PreciseGains, SimpleGains
from config.types import Reason
from config.vehicle import HeaveModel, ThrusterCurve
from service.core.envelope import Directive
from service.core.excitation import Excitation


def guarded_rate(error_rate: float, own: float, unmet: float, antiwindup: float) -> float:
    """dI/dt of an integral whose contribution to the demand is `own`, integrating
    `error_rate`, when `unmet` of the demand was not applied (wanted − applied, same units).

    Integrating on toward the saturated side is skipped, and the integral's own push that
    way is bled off at rate `antiwindup` — at most the unmet part, never beyond zero; the
    feed-forward's share of a saturation is not the integral's to absorb. `antiwindup` = 0
    is a plain integral.
    """
    if antiwindup <= 0.0 or unmet == 0.0:
        return error_rate
    rate = 0.0 if error_rate * unmet > 0.0 else error_rate
    if own * unmet > 0.0:
        rate -= antiwindup * math.copysign(min(abs(unmet), abs(own)), unmet)
    return rate


@dataclass(frozen=True)
class Feedback(Frozen):
    """What a controller needs each tick, in its own frame (depth or altitude)."""

    r: float  # filtered reference
    r_dot: float
    r_ddot: float
    y: float  # estimated depth z, or altitude h
    y_dot: float  # estimated ż, or ḣ
    delta_hat: float  # observer's buoyancy estimate δ̂ (m/s²)
    t: float = 0.0  # the tick's time (s): open-loop controllers are functions of it


@mypyc_attr(serializable=True, allow_interpreted_subclasses=True)
class Controller(ABC):
    """An integral controller with bumpless transfer and anti-windup on the integral's share."""

    name: str
    frame: str
    tracks_reference = True  # closed loop: the reference generator feeds it
    reasons = 0  # Reason bits every command of this controller carries

    def __init__(self, model: HeaveModel, transfer_s: float = 2.0) -> None:
        self.model = model
        self.transfer_s = transfer_s
        self.integral = 0.0
        self.offset = 0.0  # bumpless-transfer thrust offset (N), decays with τ = transfer_s

    @abstractmethod
    def law(self, fb: Feedback, integral: float) -> float:
        """Thrust the law asks for with integral state `integral` (no saturation)."""

    @abstractmethod
    def integral_rate(self, fb: Feedback, t_wanted: float, t_applied: float) -> float:
        """dI/dt: the error term, guarded against saturation (`guarded_rate`)."""

    @abstractmethod
    def integral_seed(self, fb: Feedback) -> float:
        """The integral that holds the vehicle still given the δ̂ estimate."""

    def thrust(self, fb: Feedback) -> float:
        """Thrust wanted now (N)."""
        return self.law(fb, self.integral) + self.offset

    def hands_back(self, t: float, env: Directive) -> tuple[str, int] | None:
        """Whether this controller yields to the law beneath it now: (why, severity) for
        the operator, or None (a closed-loop law never does)."""
        return None

    def advance(self, fb: Feedback, t_wanted: float, t_applied: float, dt: float) -> None:
        """Integrate over dt once the applied (saturated, governed) thrust is known."""
        self.integral += dt * self.integral_rate(fb, t_wanted, t_applied)
        self.offset *= math.exp(-dt / self.transfer_s) if self.transfer_s > 0.0 else 0.0

    def align(self, fb: Feedback, thrust: float) -> None:
        """Bumpless transfer: the next output equals `thrust`, then the law takes over."""
        self.integral = self.integral_seed(fb)
        self.offset = thrust - self.law(fb, self.integral)


@mypyc_attr(serializable=True, allow_interpreted_subclasses=True)
class SimpleDepthController(Controller):
    """Controller A (thesis IV-A): T = −(kp e + ki ∫e + kd ż), e = z − r.

    The integral is kept in thrust units, I = ki ∫e. The derivative acts on the measured
    velocity, so a setpoint step never kicks the thrusters.
    """

    name = "simple"
    frame = "depth"

    def __init__(self, model: HeaveModel, gains: SimpleGains, transfer_s: float = 2.0) -> None:
        super().__init__(model, transfer_s)
        self.gains = gains

    def _feed_forward(self, fb: Feedback) -> float:
        return -fb.delta_hat / self.model.gamma if self.gains.use_delta_estimate else 0.0

    def law(self, fb: Feedback, integral: float) -> float:
        g = self.gains
        e = fb.y - fb.r
        return -(g.kp * e + integral + g.kd * fb.y_dot) + self._feed_forward(fb)

    def integral_rate(self, fb: Feedback, t_wanted: float, t_applied: float) -> float:
        # the integral pushes the thrust by −I: guard that push, then flip back
        g = self.gains
        return -guarded_rate(-g.ki * (fb.y - fb.r), -self.integral, t_wanted - t_applied,
                             g.antiwindup)

    def integral_seed(self, fb: Feedback) -> float:
        # hold: T = −δ̂/γ = −I + feed-forward
        return 0.0 if self.gains.use_delta_estimate else fb.delta_hat / self.model.gamma


@mypyc_attr(serializable=True, allow_interpreted_subclasses=True)
class _PreciseBase(Controller):
    """B and C: feedback linearisation of the same heave model, written once.

    In the controlled frame y (z, or h = f − z with ḣ = −ż) the law asks for the
    acceleration a = r̈ + kp (r − y) + kd (ṙ − ẏ) + I − α ẏ − β ẏ|ẏ| + s·δ̂ and gives
    T = −s·a/γ, with s = −1 in depth (z̈ = … + γT + δ) and s = +1 in altitude (ḧ = … − γT − δ).
    The integral is kept in acceleration units, I = ki ∫(r − y).
    """

    sign: float  # s: −1 depth, +1 altitude

    def __init__(self, model: HeaveModel, gains: PreciseGains, transfer_s: float = 2.0,
                 period_s: float = 0.0,
                 thrust_range: tuple[float, float] = (-math.inf, math.inf)) -> None:
        super().__init__(model, transfer_s)
        self.gains = gains
        self.period_s = period_s  # the tick period the thrust is held for (zero-order hold)
        self.thrust_range = thrust_range  # what the thrusters give: the speed it will reach

    def _leak(self) -> float:
        """With δ̂ cancelling constant forces the integral only trims; let it decay so the
        two do not both absorb a disturbance (the integral would overshoot and creep back)."""
        g = self.gains
        return g.integral_leak * self.integral if g.use_delta_estimate else 0.0

    def _acceleration(self, fb: Feedback, integral: float) -> float:
        g, m = self.gains, self.model
        d = fb.delta_hat if g.use_delta_estimate else 0.0
        v = fb.r_ddot + g.kp * (fb.r - fb.y) + g.kd * (fb.r_dot - fb.y_dot) + integral
        if self.period_s <= 0.0:
            w = fb.y_dot
        else:  # the drag cancelled is that of the middle of the period the thrust is held
            # for, where the vehicle will be — not of its start: under-compensating while
            # speeding up, over while braking (1 % of overshoot on a 1 m step). It reaches
            # ÿ = v, or what the thrusters give when v asks for more.
            y = fb.y_dot
            a0 = v - m.alpha * y - m.beta * y * abs(y) + self.sign * d
            lo, hi = self.thrust_range
            t = min(max(-self.sign * a0 / m.gamma, lo), hi)
            w = y + 0.5 * self.period_s * (v + (-self.sign * m.gamma * t - a0))
        return v - m.alpha * w - m.beta * w * abs(w) + self.sign * d

    def law(self, fb: Feedback, integral: float) -> float:
        return -self.sign * self._acceleration(fb, integral) / self.model.gamma

    def integral_rate(self, fb: Feedback, t_wanted: float, t_applied: float) -> float:
        # T = −s·a/γ: the acceleration the thrusters did not give, wanted − applied
        unmet = -self.sign * self.model.gamma * (t_wanted - t_applied)
        g = self.gains
        return (guarded_rate(g.ki * (fb.r - fb.y), self.integral, unmet, g.antiwindup)
                - self._leak())

    def integral_seed(self, fb: Feedback) -> float:
        # hold (ÿ = 0 at rest): −s·γT = s·δ̂ = I + s·δ̂ (δ̂ used) or I (not used)
        return 0.0 if self.gains.use_delta_estimate else self.sign * fb.delta_hat


@mypyc_attr(serializable=True, allow_interpreted_subclasses=True)
class PreciseDepthController(_PreciseBase):
    """Controller B (thesis eq. 14):
    T = (1/γ)(r̈ + kp (r − z) + kd (ṙ − ż) + ki ∫(r − z) − α ż − β ż|ż| − δ̂)."""

    name = "precise"
    frame = "depth"
    sign = -1.0


@mypyc_attr(serializable=True, allow_interpreted_subclasses=True)
class PreciseAltitudeController(_PreciseBase):
    """Controller C (thesis eq. 21), in the altitude frame h = f − z (ḣ = −ż):
    T = −(1/γ)(r̈ + kp (r − h) + kd (ṙ − ḣ) + ki ∫(r − h) − α ḣ − β ḣ|ḣ| + δ̂)."""

    name = "altitude"
    frame = "altitude"
    sign = 1.0


def make_controller(name: str, model: HeaveModel, gains: SimpleGains | PreciseGains,
                    transfer_s: float = 2.0, period_s: float = 0.0,
                    thrust_range: tuple[float, float] = (-math.inf, math.inf)) -> Controller:
    """The controller called `name` (simple, precise, altitude) with its gains; `period_s`
    is the tick period its thrust is held for, `thrust_range` what the thrusters give."""
    if name == "simple" and isinstance(gains, SimpleGains):
        return SimpleDepthController(model, gains, transfer_s)
    if name == "precise" and isinstance(gains, PreciseGains):
        return PreciseDepthController(model, gains, transfer_s, period_s, thrust_range)
    if name == "altitude" and isinstance(gains, PreciseGains):
        return PreciseAltitudeController(model, gains, transfer_s, period_s, thrust_range)
    raise ValueError(f"controller {name!r} with {type(gains).__name__}: no such controller")


@mypyc_attr(serializable=True, allow_interpreted_subclasses=True)
class ManoeuvreController(Controller):
    """The identification manoeuvre as one more controller: open-loop thrust from the
    excitation (rpm % through the thruster curve), while the closed-loop law it replaces is
    kept aligned to the applied thrust, so the hold after it is bumpless."""

    name = "manoeuvre"
    frame = "depth"
    tracks_reference = False
    reasons = int(Reason.MANOEUVRE)

    def __init__(self, inner: Controller, excitation: Excitation, t0: float,
                 thrusters: ThrusterCurve) -> None:
        super().__init__(inner.model, inner.transfer_s)
        self.inner = inner
        self.excitation = excitation
        self.t0 = t0
        self.thrusters = thrusters

    def elapsed(self, t: float) -> float:
        """Seconds flown at time t."""
        return t - self.t0

    def hands_back(self, t: float, env: Directive) -> tuple[str, int] | None:
        """The envelope takes the thrusters or the target, or the excitation is over."""
        if env.thrust is not None:
            return "aborted: envelope breach", 4
        if env.target is not None or env.at_floor_stop:  # bottom clearance, or the floor
            return "aborted: envelope holds clearance", 4  # guard holding a descent above it
        if self.excitation.done(t - self.t0):
            return "complete", 5
        return None

    def thrust(self, fb: Feedback) -> float:
        """The excitation's thrust at fb.t, its band guard fed the depth fb.y."""
        return self.thrusters.thrust(self.excitation.command(fb.t - self.t0, fb.y))

    def advance(self, fb: Feedback, t_wanted: float, t_applied: float, dt: float) -> None:
        """The law beneath follows the applied thrust (bumpless hand-back)."""
        self.inner.align(fb, t_applied)

    def align(self, fb: Feedback, thrust: float) -> None:
        """Alignment is the law's beneath."""
        self.inner.align(fb, thrust)

    def law(self, fb: Feedback, integral: float) -> float:
        """Not a law of (reference, estimate): `thrust` is the excitation."""
        return self.inner.law(fb, integral)

    def integral_rate(self, fb: Feedback, t_wanted: float, t_applied: float) -> float:
        """No integral of its own."""
        return 0.0

    def integral_seed(self, fb: Feedback) -> float:
        """No integral of its own."""
        return 0.0
