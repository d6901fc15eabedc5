"""Online identification: RLS fed from the tick's depth samples and applied thrust.

`OnlineIdentifier` makes regression rows on a uniform grid and raises one event per drift from
the configured model (hysteresis); `TickIdentifier` is the service's once-per-tick adapter. It
reads only the tick's command (any value with a `command`), so it sits below the tick.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
import numpy.typing as npt

from config.settings import IdentificationSettings, Settings
from config.types import Command, Event, Measurement
from config.vehicle import HeaveModel
from service.core.ident.kernels import Kernels, kernels, window_samples
from service.core.ident.regression import (
    PARAMS,
    interval_means,
    model_of,
    regression_rows,
    theta_of,
)
from service.core.ident.rls import RecursiveLeastSquares

Vector = npt.NDArray[np.float64]

# Online spike guard: a depth sample further than this from the line through the last two is
# a spike (real heave cannot bend that fast); after SPIKE_RUN in a row it is a real jump.
SPIKE_FLOOR_M, MAX_ACCEL, SPIKE_RUN = 0.25, 3.0, 3
STALE_S = 10.0  # depth silent this long: the row schedule skips ahead


class Commanded(Protocol):
    """What the identifier reads of a tick's output: the command it sent."""

    @property
    def command(self) -> Command:
        """The thruster command of the tick."""


# -- online identification --------------------------------------------------------------------
@dataclass(frozen=True)
class OnlineEstimate:
    """What the online identifier believes now (telemetry and events)."""

    t: float
    theta: tuple[float, float, float, float]
    stderr: tuple[float, float, float, float]
    confident: tuple[bool, bool, bool, bool]  # 2σ inside the drift threshold
    drift: float  # largest deviation of a confident parameter, in thresholds (1 = threshold)
    drifting: bool
    data_s: float  # seconds of accepted rows


@dataclass(frozen=True)
class OnlineUpdate:
    """What one `advance` produced."""

    estimate: OnlineEstimate | None
    events: tuple[Event, ...] = ()
    adapted: HeaveModel | None = None  # a bounded model for the controllers, when configured


def drift_thresholds(settings: IdentificationSettings, model: HeaveModel) -> Vector:
    """Per-parameter drift threshold: relative for α, β, γ, absolute for δ."""
    rel = settings.drift_relative
    return np.array([rel * abs(model.alpha), rel * abs(model.beta), rel * abs(model.gamma),
                     settings.drift_delta])


def bounded_model(settings: IdentificationSettings, configured: HeaveModel,
                  theta: Vector, use: npt.NDArray[np.bool_]) -> HeaveModel:
    """Estimates (where `use`) clamped to the adaptation bounds around the configured model."""
    base = theta_of(configured)
    rel = settings.adapt_relative
    span = np.array([rel * abs(base[0]), rel * abs(base[1]), rel * abs(base[2]),
                     settings.adapt_delta])
    out = np.where(use, np.clip(theta, base - span, base + span), base)
    return model_of(out, configured.mass)


@dataclass
class OnlineIdentifier:
    """Feeds RLS from raw depth samples and applied thrust; says when the model has drifted.

    Depth samples (any rate, irregular) are interpolated onto a uniform grid at `update_hz`;
    thrust is held between ticks. A row is made once the window around its centre is covered;
    rows whose window touches unknown thrust (not engaged), a gap or the surface are skipped.
    """

    settings: IdentificationSettings
    model: HeaveModel  # the configured model: prior, drift reference and adaptation centre
    rls: RecursiveLeastSquares = field(init=False)
    kern: Kernels = field(init=False)
    h: float = field(init=False)  # grid step (s)
    threshold: Vector = field(init=False)
    _depth: deque[tuple[float, float]] = field(default_factory=deque)
    _thrust: deque[tuple[float, float, bool]] = field(default_factory=deque)
    _next: float | None = None  # centre time of the next row
    _rows: int = 0
    _over_since: float | None = None
    _drifting: bool = False
    _last_adapt_t: float | None = None
    _adapted: HeaveModel | None = None
    _spikes: int = 0  # consecutive samples rejected as spikes
    spikes: int = 0  # all samples rejected as spikes

    def __post_init__(self) -> None:
        """Kernels, prior and thresholds from the settings."""
        s = self.settings
        self.h = 1.0 / s.update_hz
        self.kern = kernels(window_samples(s.window_s, self.h), s.polyorder, self.h)
        theta0 = theta_of(self.model)
        prior = np.array([abs(self.model.alpha), abs(self.model.beta), abs(self.model.gamma),
                          0.1])
        self.rls = RecursiveLeastSquares.from_prior(theta0, prior, 0.05, s.forgetting)
        self.threshold = drift_thresholds(s, self.model)

    @property
    def rows(self) -> int:
        """Regression rows taken so far."""
        return self._rows

    @property
    def half_span(self) -> float:
        """Seconds from a row's centre to the edge of the samples it needs."""
        return (self.kern.span // 2 + 1) * self.h

    def add_depth(self, t: float, z: float) -> bool:
        """One depth sample (m, down) at time t; False when it was taken for a spike."""
        if not math.isfinite(z):
            return False
        if self._depth and t <= self._depth[-1][0]:
            return False  # out of order or duplicate: the grid needs increasing time
        if len(self._depth) >= 2 and self._spikes < SPIKE_RUN:
            (t1, z1), (t2, z2) = self._depth[-2], self._depth[-1]
            dt = t - t2
            predicted = z2 + (z2 - z1) * dt / max(t2 - t1, 1e-6)
            if abs(z - predicted) > SPIKE_FLOOR_M + MAX_ACCEL * dt * dt:
                self._spikes += 1
                self.spikes += 1
                return False
        self._spikes = 0
        self._depth.append((t, z))
        if self._next is None:
            self._next = math.ceil((t + self.half_span) / self.h) * self.h
        return True

    def add_thrust(self, t: float, thrust: float, known: bool = True) -> None:
        """The thrust applied from time t on; `known` False when the service is not in charge."""
        self._thrust.append((t, thrust, known and math.isfinite(thrust)))

    def advance(self, now: float) -> OnlineUpdate:
        """Make every row the samples so far allow; returns the estimate and any events."""
        events: list[Event] = []
        adapted: HeaveModel | None = None
        made = False
        if self._next is not None and now - self._next > STALE_S + 2.0 * self.half_span:
            # depth has been silent: no row before now can be complete, skip ahead so the
            # buffers stay short (the gap check would refuse those rows anyway)
            self._next = math.ceil((now - 2.0 * self.half_span) / self.h) * self.h
        while (self._next is not None and self._depth
               and self._depth[-1][0] >= self._next + self.half_span):
            row = self._row(self._next)
            self._next += self.h
            if row is None:
                continue
            phi, y = row
            if self.rls.update(phi, y):
                self._rows += 1
                made = True
        self._trim()
        if not made:
            return OnlineUpdate(self.estimate(now) if self._rows else None)
        est = self.estimate(now)
        events.extend(self._drift_events(now, est))
        adapted = self._adapt(now, est, events)
        return OnlineUpdate(replace(est, drifting=self._drifting), tuple(events), adapted)

    def _grid_depth(self, grid: Vector) -> Vector | None:
        """Depth interpolated onto `grid`; None when the samples miss part of it or gap."""
        ts = np.array([s[0] for s in self._depth])
        zs = np.array([s[1] for s in self._depth])
        if ts[0] > grid[0] or ts[-1] < grid[-1]:
            return None
        idx = np.searchsorted(ts, grid)
        lo = np.clip(idx - 1, 0, ts.size - 1)
        hi = np.clip(idx, 0, ts.size - 1)
        if float(np.max(ts[hi] - ts[lo])) > 3.0 * self.h + 1e-9:
            return None  # a gap: do not invent depth across it
        z: Vector = np.interp(grid, ts, zs)
        return z

    def _grid_thrust(self, grid: Vector) -> Vector | None:
        """Mean thrust per grid interval, or None when any of it was not ours to know."""
        if not self._thrust or self._thrust[0][0] > grid[0]:
            return None
        ts = np.array([s[0] for s in self._thrust])
        first = int(np.searchsorted(ts, grid[0], side="right")) - 1
        last = int(np.searchsorted(ts, grid[-1] + self.h, side="left"))
        if not all(self._thrust[i][2] for i in range(first, min(last, len(self._thrust)))):
            return None  # the service was not in charge of the thrusters for part of it
        values = np.array([s[1] for s in self._thrust])
        return interval_means(ts, values, grid, self.h)

    def _row(self, centre: float) -> tuple[Vector, float] | None:
        """The regression row centred at `centre`, or None when it cannot be made."""
        half = self.kern.span // 2
        grid = centre + self.h * np.arange(-half, half + 1, dtype=float)
        z = self._grid_depth(grid)
        thrust = self._grid_thrust(grid)
        if z is None or thrust is None or float(np.min(z)) < self.settings.min_depth_m:
            return None
        rows = regression_rows(z, thrust, self.kern)
        if rows.y.size != 1:
            return None
        return rows.h[0], float(rows.y[0])

    def _trim(self) -> None:
        """Forget samples no future row needs."""
        if self._next is None:
            while len(self._thrust) > 1:  # no depth yet: only the thrust in force matters
                self._thrust.popleft()
            return
        keep = self._next - self.half_span - 2.0 * self.h
        while len(self._depth) > 2 and self._depth[1][0] < keep:
            self._depth.popleft()
        while len(self._thrust) > 1 and self._thrust[1][0] <= keep:
            self._thrust.popleft()

    def estimate(self, now: float) -> OnlineEstimate:
        """The current estimate, its confidence and its drift from the configured model."""
        theta = self.rls.theta
        std = self.rls.stderr
        confident = 2.0 * std < self.threshold
        dev = np.abs(theta - theta_of(self.model)) / self.threshold
        warm = self._rows * self.h >= self.settings.warmup_s
        drift = float(np.max(np.where(confident, dev, 0.0))) if warm else 0.0
        return OnlineEstimate(
            t=now, theta=(float(theta[0]), float(theta[1]), float(theta[2]), float(theta[3])),
            stderr=(float(std[0]), float(std[1]), float(std[2]), float(std[3])),
            confident=(bool(confident[0]), bool(confident[1]), bool(confident[2]),
                       bool(confident[3])),
            drift=drift, drifting=self._drifting, data_s=self._rows * self.h)

    def _drift_events(self, now: float, est: OnlineEstimate) -> list[Event]:
        """One event when a drift has persisted for `drift_hold_s`, one when it clears."""
        s = self.settings
        if not self._drifting:
            if est.drift <= 1.0:
                self._over_since = None
                return []
            if self._over_since is None:
                self._over_since = now
            if now - self._over_since < s.drift_hold_s:
                return []
            self._drifting = True
            worst = self._worst(est)
            # ASCII names: STATUSTEXT is 50 bytes of ASCII on most ground stations
            name, new, old = PARAMS[worst], est.theta[worst], theta_of(self.model)[worst]
            return [Event(now, "ident_drift", f"model drift: {name} {old:.4g} -> {new:.4g}", 4)]
        if est.drift < s.drift_clear:
            self._drifting = False
            self._over_since = None
            return [Event(now, "ident_drift_cleared", "model drift cleared", 5)]
        return []

    def _worst(self, est: OnlineEstimate) -> int:
        """Index of the confident parameter furthest from the configured model."""
        dev = np.abs(np.array(est.theta) - theta_of(self.model)) / self.threshold
        return int(np.argmax(np.where(np.array(est.confident), dev, -1.0)))

    def _adapt(self, now: float, est: OnlineEstimate, events: list[Event]) -> HeaveModel | None:
        """A bounded model for the controllers, at most once per `adapt_period_s`."""
        s = self.settings
        if not s.adapt_controller or est.data_s < s.warmup_s or not any(est.confident):
            return None
        if self._last_adapt_t is not None and now - self._last_adapt_t < s.adapt_period_s:
            return None
        proposal = bounded_model(s, self.model, np.array(est.theta), np.array(est.confident))
        current = self._adapted or self.model
        change = np.abs(theta_of(proposal) - theta_of(current)) / self.threshold
        if float(np.max(change)) < 0.1:
            return None
        self._last_adapt_t = now
        self._adapted = proposal
        events.append(Event(now, "ident_adapt",
                            f"adapted: a{proposal.alpha:.3g} b{proposal.beta:.3g} "
                            f"g{proposal.gamma:.3g} d{proposal.delta:.3g}"[:50], 5))
        return replace(proposal)


@dataclass
class TickIdentifier:
    """The service's side of online identification, fed once per tick (pure).

    Takes the tick's depth measurements (with their own times) and the thrust the tick
    commanded (unknown while released), and returns the events to tell the operator and —
    only with `adapt_controller` — the settings the controllers should take, whose model stays
    inside the configured bounds. It never touches the core itself.
    """

    settings: Settings
    identifier: OnlineIdentifier = field(init=False)
    last: OnlineEstimate | None = None

    def __post_init__(self) -> None:
        """The online identifier on the configured model."""
        self.identifier = OnlineIdentifier(self.settings.identification,
                                           self.settings.vehicle.model)

    def on_tick(self, now: float, measurements: tuple[Measurement, ...], out: Commanded,
                current: Settings) -> tuple[tuple[Event, ...], Settings | None]:
        """Feed one tick; (events, settings to apply or None)."""
        ident = self.identifier
        for m in measurements:
            if m.kind == "depth" and m.valid:
                ident.add_depth(m.t, m.value)
        ident.add_thrust(now, out.command.thrust_n, out.command.active)
        update = ident.advance(now)
        self.last = update.estimate
        if update.adapted is None:
            return update.events, None
        adapted = replace(current, vehicle=replace(current.vehicle, model=update.adapted))
        return update.events, adapted

    def status(self) -> dict[str, object]:
        """The estimate and its confidence, for the status query and telemetry."""
        est = self.last
        out: dict[str, object] = {"rows": self.identifier.rows,
                                  "spikes": self.identifier.spikes,
                                  "rejected": self.identifier.rls.rejected}
        if est is not None:
            out.update({name: {"value": est.theta[i], "stderr": est.stderr[i],
                               "confident": est.confident[i]}
                        for i, name in enumerate(PARAMS)})
            out.update({"drift": est.drift, "drifting": est.drifting, "data_s": est.data_s})
        return out
