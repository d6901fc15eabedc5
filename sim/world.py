"""The simulator's truth world: heave plant, thruster physics, sea floor, disturbances, sensors.

The plant is its own instance of the vehicle description (SPEC §2, §3) with the *true*
parameters; Fathom's core only ever sees it through the sensors below. Everything here is
deterministic: randomness comes from the `numpy.random.Generator` the caller passes in.

Signs follow SPEC §1: depth z positive down, altitude h = f − z positive up, thrust positive
pushes down, disturbance forces positive push down.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Generic, Literal, Protocol, TypeVar

import numpy as np

from config.vehicle import HeaveModel, ThrusterCurve, heave_rk4_step

MAX_STEP_S = 0.01  # the plant integrates with RK4 at ≥ 100 Hz whatever step the caller asks
CLEAR_M = 0.5  # beyond this (plus a step's travel) from the surface or floor, no clamp can act
FloorKind = Literal["flat", "steps", "slope", "rough"]


# -- sea floor ---------------------------------------------------------------------------
@dataclass(frozen=True)
class SeaFloor:
    """Sea-floor depth f (m, down) under the vehicle, which moves along track at `speed_mps`.

    kinds: ``flat`` (f = depth); ``steps`` (f starts at depth and becomes each `(x_m, depth_m)`
    of `steps` past x, with a raised-cosine ramp `smooth_m` long — the thesis's smoothed steps);
    ``slope`` (f = depth + grade·x); ``rough`` (flat plus a seeded sum of sinusoids of about
    `rough_wavelength_m` and total amplitude `roughness_m`). Roughness adds to any kind.
    """

    kind: FloorKind = "flat"
    depth: float = 10.0
    steps: tuple[tuple[float, float], ...] = ()
    smooth_m: float = 5.0
    grade: float = 0.0
    roughness_m: float = 0.0
    rough_wavelength_m: float = 8.0
    seed: int = 0
    speed_mps: float = 1.0
    _waves: tuple[tuple[float, float, float], ...] = field(init=False, repr=False,
                                                           compare=False, default=())

    def __post_init__(self) -> None:
        """Draw the roughness waves once, from the seed."""
        if self.kind == "rough" or self.roughness_m > 0.0:
            rng = np.random.default_rng(self.seed)
            n = 6
            k = 2.0 * math.pi / (self.rough_wavelength_m * rng.uniform(0.4, 2.0, n))
            phase = rng.uniform(0.0, 2.0 * math.pi, n)
            amp = rng.uniform(0.5, 1.0, n)
            amp *= self.roughness_m / amp.sum()
            waves = tuple((float(a), float(kk), float(p)) for a, kk, p in zip(amp, k, phase,
                                                                             strict=True))
            object.__setattr__(self, "_waves", waves)

    def depth_at_x(self, x: float) -> float:
        """Floor depth at along-track position x (m)."""
        f = self.depth
        if self.kind == "steps":
            for x0, level in self.steps:
                if x <= x0:
                    break
                s = 1.0 if self.smooth_m <= 0.0 else min((x - x0) / self.smooth_m, 1.0)
                f += (level - f) * 0.5 * (1.0 - math.cos(math.pi * s))
        elif self.kind == "slope":
            f += self.grade * x
        for a, k, p in self._waves:
            f += a * math.sin(k * x + p)
        return f

    def depth_at(self, t: float) -> float:
        """Floor depth under the vehicle at time t (s)."""
        return self.depth_at_x(self.speed_mps * t)


# -- disturbances ------------------------------------------------------------------------
class Force(Protocol):
    """What the plant asks of an external force: its value, and whether it changes inside a
    step (a steady one lets a held command integrate the step in one call)."""

    def force_at(self, t: float) -> float:
        """The force acting at time t (N, positive down)."""

    def steady(self, t0: float, t1: float) -> bool:
        """Whether the force keeps its value at t0 through (t0, t1]."""


@dataclass(frozen=True)
class Disturbance:
    """External vertical force (N, positive down): a step that starts and stays, a
    rectangular pulse (a push), and a buoyancy bias that is there from `bias_t`."""

    step_n: float = 0.0
    step_t: float = 0.0
    pulse_n: float = 0.0
    pulse_t: float = 0.0
    pulse_s: float = 1.0
    bias_n: float = 0.0
    bias_t: float = 0.0

    def force_at(self, t: float) -> float:
        """The force acting at time t (N)."""
        f = 0.0
        if self.step_n and t >= self.step_t:
            f += self.step_n
        if self.pulse_n and self.pulse_t <= t < self.pulse_t + self.pulse_s:
            f += self.pulse_n
        if self.bias_n and t >= self.bias_t:
            f += self.bias_n
        return f

    def steady(self, t0: float, t1: float) -> bool:
        """Whether the force keeps its value at t0 through (t0, t1]: no change of it inside."""
        edges = ((self.step_t,) if self.step_n else ()) + (
            (self.pulse_t, self.pulse_t + self.pulse_s) if self.pulse_n else ()) + (
            (self.bias_t,) if self.bias_n else ())
        return not any(t0 < e <= t1 for e in edges)


# -- attitude ----------------------------------------------------------------------------
@dataclass(frozen=True)
class AttitudeMotion:
    """Small wave-induced roll and pitch (rad) the plant rides on; heave is unaffected."""

    roll_amp: float = 0.03
    pitch_amp: float = 0.05
    roll_period_s: float = 6.0
    pitch_period_s: float = 8.5

    def roll_pitch(self, t: float) -> tuple[float, float]:
        """(roll, pitch) at time t."""
        return (self.roll_amp * math.sin(2.0 * math.pi * t / self.roll_period_s),
                self.pitch_amp * math.sin(2.0 * math.pi * t / self.pitch_period_s + 1.0))


# -- the plant ---------------------------------------------------------------------------
class Plant:
    """Truth heave plant (SPEC §2) driven through the thruster physics (SPEC §3).

    The rpm % command passes a dead zone (|u| below it gives no thrust), a transport delay,
    the thruster curve and a first-order thrust lag, then acts with the disturbance force on
    z¨ = α ż + β ż|ż| + γ (T + F) + δ, integrated with RK4 at ≥ 100 Hz. The surface
    (the vehicle floats at z = 0) and the sea floor are hard limits.
    """

    def __init__(self, model: HeaveModel, curve: ThrusterCurve, *, z0: float = 0.0,
                 w0: float = 0.0, lag_s: float = 0.0, delay_s: float = 0.0,
                 dead_zone_pct: float = 0.0, floor: SeaFloor | None = None,
                 disturbance: Force | None = None,
                 attitude: AttitudeMotion | None = None) -> None:
        """A plant at rest at z0 (clipped to the surface) with its thruster path empty."""
        self.model = model
        self.curve = curve
        self.lag_s = lag_s
        self.delay_s = delay_s
        self.dead_zone_pct = dead_zone_pct
        self.floor = floor
        self.disturbance = disturbance
        self.attitude_motion = attitude
        self.t = 0.0
        self.z = max(z0, 0.0)
        self.w = w0
        self.thrust = 0.0  # thrust the thrusters actually give now (N)
        self.rpm_pct = 0.0  # command acting on the thrusters now (after the delay)
        self.floor_contacts = 0  # substeps spent pressed on the floor
        self._queue: deque[tuple[float, float]] = deque()
        self._tc_u, self._tc = 0.0, 0.0  # last command mapped to thrust, and its thrust
        self._floor_cache = ((math.nan, 0.0), (math.nan, 0.0))

    def _thrust_demand(self, u: float) -> float:
        """Thrust the thrusters give for command u after the dead zone."""
        if u == self._tc_u:  # the command is held for many steps: map it once
            return self._tc
        self._tc_u = u
        self._tc = 0.0 if abs(u) < self.dead_zone_pct else self.curve.thrust(u)
        return self._tc

    def _floor_at(self, t: float) -> float:
        """Floor depth at t, remembering the last two instants (step ends are asked often)."""
        if t == self._floor_cache[0][0]:
            return self._floor_cache[0][1]
        if t == self._floor_cache[1][0]:
            return self._floor_cache[1][1]
        f = self.floor.depth_at(t)  # type: ignore[union-attr]
        self._floor_cache = (self._floor_cache[1], (t, f))
        return f

    def step(self, dt: float, rpm_pct: float) -> None:
        """Advance dt seconds with `rpm_pct` commanded from now on (zero-order hold).

        Per RK4 substep the command (after the delay) and the disturbance are constant; the
        lagged thrust is the exact first-order response T(s) = Tc + (T0 − Tc) e^(−s/lag),
        sampled at the RK4 stages.
        """
        if dt <= 0.0:
            return
        if not math.isfinite(rpm_pct):
            rpm_pct = 0.0
        self._queue.append((self.t + self.delay_s, rpm_pct))
        n = max(1, math.ceil(dt / MAX_STEP_S - 1e-9))
        h = dt / n
        m = self.model
        a, b, g, d = m.alpha, m.beta, m.gamma, m.delta
        lag = self.lag_s
        e_half = math.exp(-0.5 * h / lag) if lag > 0.0 else 0.0
        queue, dist, floor = self._queue, self.disturbance, self.floor
        t0 = self.t
        z, w, thr = self.z, self.w, self.thrust
        u_now = self.rpm_pct
        tc = self._thrust_demand(u_now)
        # the floor is checked per substep only when the vehicle is near it
        near_floor = floor is not None and z + abs(w) * dt + CLEAR_M >= min(
            self._floor_at(t0), self._floor_at(t0 + dt))
        if lag <= 0.0 and not near_floor and z > abs(w) * dt + CLEAR_M and (
                dist is None or dist.steady(t0, t0 + dt)):
            while queue and queue[0][0] <= t0 + 1e-9:
                u_now = queue.popleft()[1]
            tc = self._thrust_demand(u_now)
            if not queue or queue[0][0] > t0 + (n - 1) * h + 1e-9:
                # the common case: one held thrust and force over every substep, nothing to
                # clamp — the same substeps in one call (bit-identical to the loop below)
                k1 = g * (dist.force_at(t0) if dist is not None else 0.0) + d + g * tc
                self.z, self.w = heave_rk4_step(a, b, z, w, h, k1, k1, k1, n)
                self.thrust, self.rpm_pct = tc, u_now
                self.t = t0 + dt
                return
        for i in range(n):
            ts = t0 + i * h
            if queue and queue[0][0] <= ts + 1e-9:
                while queue and queue[0][0] <= ts + 1e-9:
                    u_now = queue.popleft()[1]
                tc = self._thrust_demand(u_now)
            k = g * (dist.force_at(ts) if dist is not None else 0.0) + d
            if lag > 0.0:  # thrust at the stage times 0, h/2, h
                t_mid = tc + (thr - tc) * e_half
                t_end = tc + (t_mid - tc) * e_half
                k1, k2, k4 = k + g * thr, k + g * t_mid, k + g * t_end
                thr = t_end
            else:
                thr = tc
                k1 = k2 = k4 = k + g * tc
            z, w = heave_rk4_step(a, b, z, w, h, k1, k2, k4)
            if z <= 0.0:  # the surface: the vehicle floats there
                z = 0.0
                w = max(w, 0.0)
            if near_floor:
                f = floor.depth_at(ts + h)  # type: ignore[union-attr]
                if z >= f:
                    z = f
                    w = min(w, 0.0)
                    self.floor_contacts += 1
        self.z, self.w, self.thrust, self.rpm_pct = z, w, thr, u_now
        self.t = t0 + dt

    def altitude(self) -> float | None:
        """True height above the floor h = f − z (m), None without a floor."""
        if self.floor is None:
            return None
        return self._floor_at(self.t) - self.z

    def floor_depth(self) -> float | None:
        """True floor depth under the vehicle now (m), None without a floor."""
        return None if self.floor is None else self._floor_at(self.t)

    def roll_pitch(self) -> tuple[float, float]:
        """True (roll, pitch) now (rad); level without an attitude motion."""
        if self.attitude_motion is None:
            return 0.0, 0.0
        return self.attitude_motion.roll_pitch(self.t)


# -- sensors -----------------------------------------------------------------------------
R = TypeVar("R")


@dataclass
class _Periodic(Generic[R]):
    """Sampling, dropouts and latency shared by every sensor.

    `sample(t, plant, rng)` is called as time advances (at least at the sensor's rate). When a
    sample is due it measures the plant's truth now; the reading is delivered `latency_s`
    later. It returns the reading delivered at this call, or None (nothing due, dropped).
    Outages are (start, end) windows of silence; `dropout_prob` drops single samples.
    """

    rate_hz: float = 5.0
    latency_s: float = 0.0
    dropout_prob: float = 0.0
    outages: tuple[tuple[float, float], ...] = ()
    phase_s: float = 0.0
    samples: int = field(default=0, init=False)
    dropped: int = field(default=0, init=False)
    _next_t: float | None = field(default=None, init=False, repr=False)
    _pipe: deque[tuple[float, R]] = field(default_factory=deque, init=False, repr=False)

    def _measure(self, plant: Plant, rng: np.random.Generator) -> R | None:
        """One reading of the plant's truth now (None: the sensor sees nothing)."""
        raise NotImplementedError

    def next_event_t(self) -> float | None:
        """When this sensor next has something to do (a sample or a delivery); None: now.

        A fast simulator steps the plant straight to these instants instead of polling.
        """
        if self._next_t is None:
            return None
        return min(self._next_t, self._pipe[0][0]) if self._pipe else self._next_t

    def _due(self, t: float) -> bool:
        """Whether a sample is due at t (and schedule the next one)."""
        if self._next_t is None:
            self._next_t = t + self.phase_s
        if t + 1e-9 < self._next_t:
            return False
        period = 1.0 / self.rate_hz
        self._next_t += period
        if self._next_t <= t:  # called too rarely: resynchronise rather than burst
            self._next_t = t + period
        return True

    def _silent(self, t: float, rng: np.random.Generator) -> bool:
        """Whether this sample is lost to an outage window or a dropout."""
        if self.outages and any(a <= t < b for a, b in self.outages):
            return True
        return self.dropout_prob > 0.0 and rng.random() < self.dropout_prob

    def sample(self, t: float, plant: Plant, rng: np.random.Generator) -> R | None:
        """The reading delivered at time t, or None."""
        if not self._pipe and self._next_t is not None and t + 1e-9 < self._next_t:
            return None  # the common case in a fast loop: nothing due, nothing in flight
        if self._due(t):
            self.samples += 1
            if self._silent(t, rng):
                self.dropped += 1
            else:
                reading = self._measure(plant, rng)
                if reading is not None:
                    self._pipe.append((t + self.latency_s, reading))
        out: R | None = None
        while self._pipe and self._pipe[0][0] <= t + 1e-9:
            out = self._pipe.popleft()[1]
        return out


@dataclass
class DepthSensor(_Periodic[float]):
    """Pressure depth cell: Gaussian noise, spikes, dropouts, quantisation, latency, NaNs.

    Readings are depth (m); an invalid reading is NaN. `bias_m` offsets every reading
    (a mis-zeroed cell); readings beyond `max_depth_m` are NaN (over range).
    """

    noise_m: float = 0.0
    spike_prob: float = 0.0
    spike_m: float = 2.0
    quantum_m: float = 0.0
    nan_prob: float = 0.0
    bias_m: float = 0.0
    max_depth_m: float = 300.0

    def _measure(self, plant: Plant, rng: np.random.Generator) -> float | None:
        """One reading of the plant now (noise, quantisation, validity)."""
        y = _noisy(plant.z + self.bias_m, self.noise_m, rng)
        if self.spike_prob > 0.0 and rng.random() < self.spike_prob:
            y += self.spike_m * (1.0 if rng.random() < 0.5 else -1.0)
        y = _quantised(y, self.quantum_m)
        if (self.nan_prob > 0.0 and rng.random() < self.nan_prob) or y > self.max_depth_m:
            y = math.nan
        return y



def _noisy(y: float, sigma: float, rng: np.random.Generator) -> float:
    """`y` plus Gaussian noise of σ `sigma` (no draw when it is zero, so a quiet sensor
    leaves the random stream untouched)."""
    return y + sigma * float(rng.standard_normal()) if sigma > 0.0 else y


def _quantised(y: float, quantum: float) -> float:
    """`y` rounded to the sensor's resolution `quantum` (unchanged when it is zero)."""
    return quantum * round(y / quantum) if quantum > 0.0 else y


@dataclass
class Altimeter(_Periodic[float]):
    """Downward echo sounder: slant range to the floor along the tilted beam (m).

    Noise, dropouts, latency; outside [min_range_m, max_range_m] or with probability
    `invalid_prob` the reading is invalid (NaN), as a DISTANCE_SENSOR with no echo.
    Nothing is read without a floor.
    """

    noise_m: float = 0.0
    min_range_m: float = 0.3
    max_range_m: float = 30.0
    invalid_prob: float = 0.0
    quantum_m: float = 0.0

    def _measure(self, plant: Plant, rng: np.random.Generator) -> float | None:
        """One reading of the plant now (noise, quantisation, validity)."""
        h = plant.altitude()
        if h is None:
            return None
        roll, pitch = plant.roll_pitch()
        y = _quantised(_noisy(h / max(math.cos(roll) * math.cos(pitch), 1e-3),
                              self.noise_m, rng), self.quantum_m)
        if not self.min_range_m <= y <= self.max_range_m or (
                self.invalid_prob > 0.0 and rng.random() < self.invalid_prob):
            y = math.nan
        return y


@dataclass
class AttitudeSensor(_Periodic[tuple[float, float]]):
    """Attitude (roll, pitch) in rad with Gaussian noise, for the altimeter's tilt."""

    rate_hz: float = 10.0
    noise_rad: float = 0.0

    def _measure(self, plant: Plant, rng: np.random.Generator) -> tuple[float, float] | None:
        """One reading of the plant now (noise, quantisation, validity)."""
        roll, pitch = plant.roll_pitch()
        if self.noise_rad > 0.0:
            roll += self.noise_rad * float(rng.standard_normal())
            pitch += self.noise_rad * float(rng.standard_normal())
        return roll, pitch


def tilt_compensate(slant_m: float, roll: float, pitch: float) -> float:
    """Vertical height from a downward beam's slant range: h = r cos(roll) cos(pitch)."""
    return slant_m * math.cos(roll) * math.cos(pitch)
