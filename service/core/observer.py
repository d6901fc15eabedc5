"""Heave observers (SPEC §5): Kalman filters on filterpy with gating, coasting and health.

Three layouts share one discretisation and one gated update:
- ``depth``    x = [z, ż, δ], y = z                (thesis eq. 6–8, corrected rows)
- ``altitude`` x = [h, ḣ, δ], y = h                (thesis IV-C)
- ``fused``    x = [z, ż, δ, f, ḟ], y = z and y = f − z (beyond the thesis: the fast depth
  cell carries heave, the slow echo sounder only the floor; ḟ is the floor's rate under a
  moving vehicle, so a sloping floor does not read as heave)
The drag input L = β ż|ż| Ts (precise-following variant) is optional.

The filter itself is `GaussianState`, small and written out in Python floats over the heave
structure of F (`Transition`; at n ≤ 5 a numpy call costs more than its arithmetic): the
predict of filterpy's `KalmanFilter` and a scalar update (P⁺ = P − K S Kᵀ) without its
per-call inverse and copies, since the gate, the drag input, the covariance bound and the
floor restarts all act between them and filterpy's `x_prior`/`x_post`/`mahalanobis` would
not describe that filter.
The process noise is the closed form of `filterpy.common.Q_continuous_white_noise` (equal to
1e-13, tests/test_observer.py), which costs 65 µs a call against 3 µs here.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt
from mypy_extensions import mypyc_attr

from config.settings import ObserverSettings
from config.types import Estimate
from config.vehicle import HeaveModel

Layout = Literal["depth", "altitude", "fused"]
Matrix = npt.NDArray[np.float64]

LATE_SAMPLE_S = 0.3  # samples up to this much older than the filter are applied now
FLOOR_RATE_STD0 = 0.1  # m/s, prior 1σ of the floor's rate when the floor is first seen


def continuous_model(model: HeaveModel, layout: Layout) -> tuple[Matrix, Matrix]:
    """Continuous (Ac, Bc) of the heave model linearised about zero speed, per layout."""
    a, g = model.alpha, model.gamma
    if layout == "depth":
        ac = np.array([[0.0, 1.0, 0.0], [0.0, a, 1.0], [0.0, 0.0, 0.0]])
        bc = np.array([[0.0], [g], [0.0]])
    elif layout == "altitude":  # ḧ = α ḣ + β ḣ|ḣ| − γ T − δ
        ac = np.array([[0.0, 1.0, 0.0], [0.0, a, -1.0], [0.0, 0.0, 0.0]])
        bc = np.array([[0.0], [-g], [0.0]])
    else:
        ac = np.zeros((5, 5))
        ac[0, 1], ac[1, 1], ac[1, 2], ac[3, 4] = 1.0, a, 1.0, 1.0
        bc = np.array([[0.0], [g], [0.0], [0.0], [0.0]])
    return ac, bc


def _expm(m: Matrix) -> Matrix:
    """Matrix exponential by scaling and squaring of a Taylor series (numpy only; exact to
    rounding for the small, nearly nilpotent heave matrices)."""
    norm = float(np.abs(m).sum(axis=1).max())
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    a = m / (2.0 ** squarings)
    term = np.eye(m.shape[0])
    out = term.copy()
    for k in range(1, 18):
        term = term @ a / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def discretise(ac: Matrix, bc: Matrix, dt: float) -> tuple[Matrix, Matrix]:
    """Zero-order-hold discretisation over dt: A = e^(Ac Ts), B = ∫₀^Ts e^(Ac s) ds Bc (Van
    Loan). Thesis eq. 6 is its first-order form, A = I + Ac Ts, B = Bc Ts; the exact one keeps
    the ½ a Ts² a thrust gives over a period, which the first-order form drops — 7 mm per
    0.1 s at 1.5 m/s², a bias the filter then pushed into δ̂ during every step."""
    n, m = ac.shape[0], bc.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = ac * dt, bc * dt
    e = _expm(aug)
    return np.ascontiguousarray(e[:n, :n]), np.ascontiguousarray(e[:n, n:])


_first = operator.itemgetter(0)  # a row's first entry (P's first column, row by row)
_H_ALTITUDE = np.array([[-1.0, 0.0, 0.0, 1.0, 0.0]])  # fused layout: the sounder reads f − z
DT_QUANTUM_S = 1e-6  # periods equal to this are one discretisation (fixed-rate ticks)
DT_CACHE = 64  # discretisations kept per filter (ticks, samples between ticks)


def process_noise(settings: ObserverSettings, layout: Layout, dt: float) -> Matrix:
    """Q for white acceleration on the heave pair and random walks on δ (and f)."""
    qa = settings.process_accel
    n = 5 if layout == "fused" else 3
    q = np.zeros((n, n))
    q[0, 0], q[0, 1], q[1, 0], q[1, 1] = qa * dt**3 / 3, qa * dt**2 / 2, qa * dt**2 / 2, qa * dt
    q[2, 2] = settings.process_delta * dt
    if n == 5:
        q[3, 3] = settings.process_floor * dt
        q[4, 4] = settings.process_floor_rate * dt
    return q


class Transition(NamedTuple):
    """One period's F, B (of an acceleration) and Q as the few floats their structure leaves:
    F is [[1, a, b], [0, c, d], [0, 0, 1]] on the heave block and [[1, e], [0, 1]] on the
    floor block, Q is the heave pair's 2×2 block and a diagonal; zeros are not multiplied."""

    a: float
    b: float
    c: float
    d: float
    e: float
    b0: float
    b1: float
    q00: float
    q01: float
    q11: float
    q22: float
    q33: float
    q44: float

    @classmethod
    def of(cls, f: Matrix, b_acc: Matrix, q: Matrix) -> Transition:
        """The floats of (F, B, Q); ValueError when they do not have the heave structure."""
        n = f.shape[0]
        pattern = np.eye(n)
        pattern[0, 1] = pattern[0, 2] = pattern[1, 2] = 1.0
        qpat = np.eye(n)
        qpat[0, 1] = qpat[1, 0] = 1.0
        bpat = np.zeros((n, 1))
        bpat[:2, 0] = 1.0
        if n == 5:
            pattern[3, 4] = 1.0
        if (np.any(f[pattern == 0.0] != 0.0) or np.any(q[qpat == 0.0] != 0.0)
                or np.any(b_acc[bpat == 0.0] != 0.0) or f[0, 0] != 1.0 or f[2, 2] != 1.0):
            raise ValueError("the transition has not the heave observer's structure")
        floor = (float(f[3, 4]), float(q[3, 3]), float(q[4, 4])) if n == 5 else (0.0, 0.0, 0.0)
        return cls(float(f[0, 1]), float(f[0, 2]), float(f[1, 1]), float(f[1, 2]), floor[0],
                   float(b_acc[0, 0]), float(b_acc[1, 0]), float(q[0, 0]), float(q[0, 1]),
                   float(q[1, 1]), float(q[2, 2]), floor[1], floor[2])


@mypyc_attr(serializable=True, allow_interpreted_subclasses=True)
class GaussianState:
    """A linear-Gaussian filter's state x (n×1) and covariance P (n×n), with the diagnostics
    of its last scalar update (innovation y, its variance S, the gain K).

    Held as Python floats (`xs`, `ps` rows): at n ≤ 5 a numpy call costs more than the
    arithmetic, and the heave structure of F (`Transition`) leaves few products. `x`, `P`
    and `K` are numpy copies for readers."""

    def __init__(self, dim_x: int) -> None:
        self.dim_x = dim_x
        self.xs: list[float] = [0.0] * dim_x
        self.ps: list[list[float]] = np.eye(dim_x).tolist()
        self.y = 0.0
        self.S = 0.0
        self.ks: list[float] = [0.0] * dim_x

    @property
    def x(self) -> Matrix:
        """The state as an n×1 array (a copy)."""
        return np.array(self.xs).reshape(self.dim_x, 1)

    @x.setter
    def x(self, x: Matrix) -> None:
        self.xs = [float(v) for v in np.asarray(x, dtype=float).reshape(-1)]

    @property
    def P(self) -> Matrix:
        """The covariance as an n×n array (a copy)."""
        return np.array(self.ps)

    @P.setter
    def P(self, p: Matrix) -> None:
        self.ps = np.asarray(p, dtype=float).tolist()

    @property
    def K(self) -> Matrix:
        """The last update's gain as an n×1 array (a copy)."""
        return np.array(self.ks).reshape(self.dim_x, 1)

    def predict(self, f: Matrix, b: Matrix, u: float, q: Matrix) -> None:
        """x ← F x + B u, P ← F P Fᵀ + Q (filterpy's `KalmanFilter.predict`, same algebra)
        for any B whose input reaches the heave pair only (the thrust's, the drag's)."""
        scale = float(b[1, 0]) if b[1, 0] != 0.0 else 1.0
        self.step(Transition.of(f, b / scale, q), u * scale)

    def step(self, t: Transition, u: float) -> None:
        """`predict` over a period's `Transition`: written out over F's nonzero entries."""
        a, b, c, d, e = t.a, t.b, t.c, t.d, t.e
        xs, p = self.xs, self.ps
        x0, x1, x2 = xs[0], xs[1], xs[2]
        xs[0] = x0 + a * x1 + b * x2 + t.b0 * u
        xs[1] = c * x1 + d * x2 + t.b1 * u
        r0, r1, r2 = p[0], p[1], p[2]  # F P's rows 0 and 1 (row 2 is P's), where needed
        m01, m02 = r0[1] + a * r1[1] + b * r2[1], r0[2] + a * r1[2] + b * r2[2]
        n00 = r0[0] + a * r1[0] + b * r2[0] + a * m01 + b * m02 + t.q00
        n01 = c * m01 + d * m02 + t.q01
        m12 = c * r1[2] + d * r2[2]
        n11 = c * (c * r1[1] + d * r2[1]) + d * m12 + t.q11
        n22 = r2[2] + t.q22
        if self.dim_x == 3:
            self.ps = [[n00, n01, m02], [n01, n11, m12], [m02, m12, n22]]
            return
        xs[3] += e * xs[4]
        r3, r4 = p[3], p[4]
        m03, m04 = r0[3] + a * r1[3] + b * r2[3], r0[4] + a * r1[4] + b * r2[4]
        m13, m14 = c * r1[3] + d * r2[3], c * r1[4] + d * r2[4]
        n03, n13, n23 = m03 + e * m04, m13 + e * m14, r2[3] + e * r2[4]
        m34 = r3[4] + e * r4[4]
        n33 = r3[3] + e * r4[3] + e * m34 + t.q33
        n44 = r4[4] + t.q44
        self.ps = [[n00, n01, m02, n03, m04], [n01, n11, m12, n13, m14],
                   [m02, m12, n22, n23, r2[4]], [n03, n13, n23, n33, m34],
                   [m04, m14, r2[4], m34, n44]]

    def update_scalar(self, innovation: float, s: float, h: Matrix,
                      pht: list[float] | None = None) -> None:
        """Kalman update for one scalar measurement y = H x + v, innovation and S given (and
        P Hᵀ, when the caller already formed it for S): K = P Hᵀ / S, P⁺ = P − K S Kᵀ, which
        is P − (P Hᵀ)(P Hᵀ)ᵀ / S — symmetric as P is, no re-symmetrising needed."""
        if pht is None:
            hs = np.asarray(h, dtype=float).reshape(-1).tolist()
            pht = [sum(pv * hv for pv, hv in zip(row, hs, strict=True)) for row in self.ps]
        if self.dim_x == 5:  # written out: no loop per entry
            g0, g1, g2, g3, g4 = pht
            k = [g0 / s, g1 / s, g2 / s, g3 / s, g4 / s]
            x0, x1, x2, x3, x4 = self.xs
            self.xs = [x0 + k[0] * innovation, x1 + k[1] * innovation, x2 + k[2] * innovation,
                       x3 + k[3] * innovation, x4 + k[4] * innovation]
            self.ps = [[v0 - kv * g0, v1 - kv * g1, v2 - kv * g2, v3 - kv * g3, v4 - kv * g4]
                       for (v0, v1, v2, v3, v4), kv in zip(self.ps, k, strict=True)]
        else:
            k = [v / s for v in pht]
            self.xs = [xv + kv * innovation for xv, kv in zip(self.xs, k, strict=True)]
            self.ps = [[pv - kv * hv for pv, hv in zip(row, pht, strict=True)]
                       for row, kv in zip(self.ps, k, strict=True)]
        self.y, self.S, self.ks = innovation, s, k

    @property
    def mahalanobis(self) -> float:
        """Mahalanobis distance of the last update's innovation (σ of S)."""
        return abs(self.y) / math.sqrt(self.S) if self.S > 0.0 else 0.0


@mypyc_attr(serializable=True)
@dataclass
class FloorJump:
    """A run of altimeter readings that put the sea floor away from the believed one.

    Nothing acts on it until it is confirmed: `max_rejects` readings that agree with each
    other, and for a deeper floor `floor_confirm_s` of them; a deeper floor is then approached
    no faster than `floor_max_rate_mps` from where it was believed when the jump began.
    """

    since: float  # filter time of its first reading
    base: float  # the believed floor depth when it began (m)
    deeper: bool  # the readings put the floor deeper than believed
    floors: list[float] = field(default_factory=list)  # floor depths they put, newest last
    confirmed: bool = False

    def add(self, value: float, keep: int) -> None:
        """One more disagreeing reading; only the newest `keep` are remembered."""
        self.floors.append(value)
        del self.floors[:-keep]

    def limit(self, rate: float, t: float) -> float:
        """The deepest the floor may be believed at filter time t: `rate` from the start."""
        return self.base + rate * (t - self.since)

    @staticmethod
    def median(values: list[float]) -> float:
        """The middle value (the upper one of an even count)."""
        return sorted(values)[len(values) // 2]


@mypyc_attr(serializable=True)
@dataclass
class GateStats:
    """Counters of one measurement channel."""

    accepted: int = 0
    rejected: int = 0  # gated out as outliers, or not finite
    consecutive_rejects: int = 0
    late_dropped: int = 0
    since_accept_s: float = math.inf  # filter time since the last accepted sample


@mypyc_attr(serializable=True, allow_interpreted_subclasses=True)
class HeaveObserver:
    """One gated Kalman filter over a layout; its internals stay public for logging."""

    def __init__(self, model: HeaveModel, settings: ObserverSettings, layout: Layout,
                 drag_input: bool | None = None) -> None:
        self.model = model
        self._settings = settings
        self.layout: Layout = layout
        self._r_primary, self._gate2 = self._per_settings(settings)
        self.drag_input = settings.drag_input if drag_input is None else drag_input
        n = 5 if layout == "fused" else 3
        self.kf = GaussianState(n)
        self._ac, self._bc = continuous_model(model, layout)
        # the drag input is an acceleration on the velocity row: its own ZOH column
        self._acc = np.zeros((n, 1))
        self._acc[1, 0] = 1.0
        self._thrust_accel = float(self._bc[1, 0])  # B = this × the acceleration column
        self._periods: dict[int, tuple[Matrix, Matrix, Matrix, Matrix, Transition]] = {}
        self._h_primary = np.zeros((1, n))  # y = position
        self._h_primary[0, 0] = 1.0
        self._p_max: list[float] = [1e4, 4.0, 4.0, 1e6, 1.0][:n]
        self.t: float | None = None  # filter time
        self.initialised = False
        self.floor_initialised = False
        self.resets = 0
        self.floor_resets = 0  # confirmed restarts of the floor (fused) or altitude filter
        self.last_jump_m = 0.0  # signed size of the last confirmed floor jump (m, + deeper)
        self.jump: FloorJump | None = None  # an unconfirmed or slewing floor jump
        self.primary = GateStats()  # depth (or altitude, for the altitude layout)
        self.secondary = GateStats()  # altimeter of the fused layout
        self.last_nis = 0.0

    @property
    def settings(self) -> ObserverSettings:
        """The observer's settings; new ones drop the discretisations made with the old Q."""
        return self._settings

    @settings.setter
    def settings(self, settings: ObserverSettings) -> None:
        if settings != self._settings:
            self._periods.clear()
        self._settings = settings
        self._r_primary, self._gate2 = self._per_settings(settings)

    def _per_settings(self, settings: ObserverSettings) -> tuple[float, float]:
        """What every sample needs of the settings, computed when they change: the primary
        measurement's variance R and the squared gate."""
        noise = settings.altitude_noise_m if self.layout == "altitude" else settings.depth_noise_m
        return noise**2, settings.gate_sigma**2

    # -- time update -------------------------------------------------------------------
    def predict(self, dt: float, thrust: float) -> None:
        """Advance the filter by dt seconds under thrust T (predict-only when no sample)."""
        if dt <= 0.0 or not self.initialised:
            return
        step = self._period(dt)[4]
        kf = self.kf
        # the thrust is an acceleration on the velocity row (γT, −γT for altitude), so it and
        # the drag enter through one input column: B = (±γ) B_acc
        u = self._thrust_accel * thrust
        if self.drag_input:  # x_{k+1} += L(x_k): the drag β v|v| held over the period (SPEC §5)
            # at the period's mean speed; the speed after it, to first order, from F and B
            v0 = kf.xs[1]
            v1 = step.c * v0 + step.d * kf.xs[2] + step.b1 * u
            beta = self.model.beta
            v = 0.5 * (v0 + v1 + beta * v0 * abs(v0) * dt)
            u += beta * v * abs(v)
        kf.step(step, u)
        self._bound_covariance()
        self.primary.since_accept_s += dt
        self.secondary.since_accept_s += dt

    def period(self, dt: float) -> tuple[Matrix, Matrix, Matrix, Matrix]:
        """(F, B, B of an acceleration, Q) for a period dt, computed once per period: the
        tick's fixed period and the sample offsets recur, so the tick only looks them up."""
        return self._period(dt)[:4]

    def _period(self, dt: float) -> tuple[Matrix, Matrix, Matrix, Matrix, Transition]:
        """`period` and its `Transition` (the floats the predict multiplies)."""
        key = round(dt / DT_QUANTUM_S)
        found = self._periods.get(key)
        if found is not None:
            return found
        if len(self._periods) >= DT_CACHE:
            self._periods.clear()
        dtq = key * DT_QUANTUM_S
        f, b = discretise(self._ac, self._bc, dtq)
        _f, b_acc = discretise(self._ac, self._acc, dtq)
        q = process_noise(self.settings, self.layout, dtq)
        found = (f, b, b_acc, q, Transition.of(f, b_acc, q))
        self._periods[key] = found
        return found

    def advance_to(self, t: float, thrust: float) -> None:
        """Predict up to time t (no-op for t in the past)."""
        if self.t is None:
            self.t = t
            return
        if t > self.t:
            self.predict(t - self.t, thrust)
            self.t = t

    def _bound_covariance(self) -> None:
        """Scale rows/columns whose variance exceeds its bound (keeps P positive definite)."""
        p = self.kf.ps
        diag = [row[i] for i, row in enumerate(p)]
        if not any(map(float.__gt__, diag, self._p_max)):
            return  # the common case
        d = [math.sqrt(min(1.0, m / max(v, 1e-300)))
             for v, m in zip(diag, self._p_max, strict=True)]
        self.kf.ps = [[pv * (di * dj) for pv, dj in zip(row, d, strict=True)]
                      for row, di in zip(p, d, strict=True)]

    # -- measurement update ------------------------------------------------------------
    def reset(self, value: float, velocity: float = 0.0) -> None:
        """(Re)start the filter on a measurement: the state it lost confidence in is dropped."""
        n = self.kf.dim_x
        x = np.zeros((n, 1))
        x[0, 0] = value
        x[1, 0] = velocity
        x[2, 0] = self.model.delta
        p = np.diag([self._r_primary, 0.1**2, 0.05**2, 1e4, 0.1][:n])
        if self.layout == "fused" and self.floor_initialised:
            x[3:, 0], p[3:, 3:] = self.kf.x[3:, 0], self.kf.P[3:, 3:]
        if self.initialised:
            self.resets += 1
        self.kf.x, self.kf.P = x, p
        self.initialised = True
        self.primary.consecutive_rejects = 0
        self.primary.since_accept_s = 0.0

    def _gated_update(self, y: float, h: Matrix, r: float, stats: GateStats) -> bool:
        if not math.isfinite(y):
            stats.rejected += 1
            stats.consecutive_rejects += 1
            return False
        kf = self.kf
        p, x = kf.ps, kf.xs
        if h is self._h_primary:  # y = x₀: P Hᵀ is P's first column, no products needed
            innovation = y - x[0]
            pht = list(map(_first, p))
            s = p[0][0] + r
        elif h is _H_ALTITUDE:  # y = x₃ − x₀
            innovation = y - (x[3] - x[0])
            pht = [row[3] - row[0] for row in p]
            s = p[3][3] + p[0][0] - 2.0 * p[0][3] + r
        else:
            hs = h.reshape(-1).tolist()
            innovation = y - sum(hv * xv for hv, xv in zip(hs, x, strict=True))
            pht = [sum(pv * hv for pv, hv in zip(row, hs, strict=True)) for row in p]
            s = sum(hv * v for hv, v in zip(hs, pht, strict=True)) + r
        nis = innovation * innovation / s
        self.last_nis = nis
        if nis > self._gate2:
            stats.rejected += 1
            stats.consecutive_rejects += 1
            return False
        kf.update_scalar(innovation, s, h, pht)
        stats.accepted += 1
        stats.consecutive_rejects = 0
        stats.since_accept_s = 0.0
        return True

    def update_primary(self, y: float, lag_s: float = 0.0, thrust: float = 0.0) -> bool:
        """Depth sample (altitude sample for the altitude layout); False when gated out.

        A sample `lag_s` older than the filter is fused as of its own time: the measurement
        is of x(t − lag) = F(−lag) x(t) + B(−lag) T, the model run back under the thrust
        held meanwhile (the same zero-order hold, negative period), so a late depth reading
        is not mistaken for where the vehicle is now.

        After `max_rejects` consecutive rejections the filter restarts on the sample: it is
        then the filter, not the sensor, that was wrong, and `resets` tells the caller.
        """
        if not self.initialised:
            if not math.isfinite(y):
                self.primary.rejected += 1
                return False
            self.reset(y)
            self.primary.accepted += 1
            return True
        h, y_now = self._h_primary, y
        if lag_s >= DT_QUANTUM_S:
            f_back, b_back, _b, _q = self.period(-lag_s)
            h = h @ f_back
            y_now = y - float(b_back[0, 0]) * thrust
        ok = self._gated_update(y_now, h, self._r_primary, self.primary)
        if ok and self.layout == "altitude":
            self.jump = None
        elif math.isfinite(y) and self._restart_confirmed(y):
            before = self.kf.xs[0]
            self.reset(y, self.kf.xs[1])
            self.primary.accepted += 1
            if self.layout == "altitude":
                self.floor_resets += 1
                self.last_jump_m = y - before
        return ok

    def _restart_confirmed(self, y: float) -> bool:
        """Whether `max_rejects` gated samples may restart the filter on `y`. For the
        altitude layout a larger altitude (a floor further away) must also have lasted
        `floor_confirm_s`: an unconfirmed jump must not let the vehicle sink toward it."""
        s = self.settings
        if self.layout != "altitude":
            return self.primary.consecutive_rejects >= s.max_rejects
        j = self._track_jump(y, self.kf.xs[0])
        return self._jump_agrees(j) and (not j.deeper
                                         or self._t() - j.since >= s.floor_confirm_s)

    def _t(self) -> float:
        return self.t if self.t is not None else 0.0

    def _track_jump(self, value: float, believed: float) -> FloorJump:
        """Add one disagreeing reading (floor depth, or altitude for that layout)."""
        deeper = value > believed
        j = self.jump
        if j is None or j.deeper != deeper:
            j = self.jump = FloorJump(self._t(), believed, deeper)
        j.add(value, self.settings.max_rejects)
        return j

    def _jump_agrees(self, j: FloorJump) -> bool:
        """`max_rejects` readings of the jump that agree with each other (a real floor, not
        a scatter of multipath echoes): spread within the gate and the floor's rate."""
        s = self.settings
        if len(j.floors) < s.max_rejects:
            return False
        spread = max(j.floors) - min(j.floors)
        span = self._t() - j.since
        return spread <= 2.0 * s.gate_sigma * s.altitude_noise_m + s.floor_max_rate_mps * span

    def update_altitude(self, h_meas: float) -> bool:
        """Altimeter sample of the fused layout: y = f − z."""
        if self.layout != "fused":
            raise ValueError("update_altitude is for the fused layout")
        if not self.initialised or not math.isfinite(h_meas):
            if not math.isfinite(h_meas):
                self.secondary.rejected += 1
            return False
        r = self.settings.altitude_noise_m**2
        if not self.floor_initialised:
            self._restart_floor(self.kf.xs[0] + h_meas)
            return True
        if self._gated_update(h_meas, _H_ALTITUDE, r, self.secondary):
            j = self.jump
            if j is not None and j.deeper:  # the gate widened while coasting: still the limit
                cap = j.limit(self.settings.floor_max_rate_mps, self._t())
                if self.kf.xs[3] > cap:
                    self.kf.xs[3] = cap
                    return True
            self.jump = None
            return True
        self._floor_jump(self.kf.xs[0] + h_meas)
        return False

    def _floor_jump(self, floor: float) -> None:
        """A gated altimeter reading: restart the floor only on a confirmed jump — closer at
        once after `max_rejects` agreeing readings, deeper after `floor_confirm_s` of them and
        then no faster than `floor_max_rate_mps` from where the floor was believed."""
        s = self.settings
        believed = self.kf.xs[3]
        j = self.jump
        if j is not None and j.confirmed and j.deeper and floor > believed:
            j.add(floor, s.max_rejects)
        else:
            j = self._track_jump(floor, believed)
            if not self._jump_agrees(j) or (j.deeper
                                             and self._t() - j.since < s.floor_confirm_s):
                return
        target = j.median(j.floors[-3:])
        if j.deeper:
            target = min(target, j.limit(s.floor_max_rate_mps, self._t()))
        if not j.confirmed:
            self.floor_resets += 1
            self.last_jump_m = j.median(j.floors) - j.base
        j.confirmed = True
        self._restart_floor(target)
        if not j.deeper or target >= j.floors[-1] - s.gate_sigma * s.altitude_noise_m:
            self.jump = None  # reached: the readings pass the gate again

    def _restart_floor(self, floor: float) -> None:
        """(Re)start the floor state at `floor` (m), at rest, with the sounder's variance."""
        r = self.settings.altitude_noise_m**2
        xs, p = self.kf.xs, self.kf.ps
        xs[3], xs[4] = floor, 0.0
        for row in p[:3]:
            row[3] = row[4] = 0.0
        p[3] = [0.0, 0.0, 0.0, r + p[0][0], 0.0]
        p[4] = [0.0, 0.0, 0.0, 0.0, FLOOR_RATE_STD0**2]
        self.floor_initialised = True
        self.secondary.accepted += 1
        self.secondary.consecutive_rejects = 0
        self.secondary.since_accept_s = 0.0

    @property
    def floor_suspect(self) -> bool:
        """The altimeter has disagreed with the believed floor for `max_rejects` readings
        and the jump is not taken whole yet (unconfirmed, or a deeper floor approached)."""
        j = self.jump
        return j is not None and (j.confirmed or len(j.floors) >= self.settings.max_rejects)

    # -- what the controllers see ---------------------------------------------------------
    @property
    def healthy(self) -> bool:
        """Confidence in the primary state: initialised, recent samples, small covariance."""
        s = self.settings
        return (self.initialised
                and self.primary.since_accept_s <= s.max_coast_s
                and self.primary.consecutive_rejects < s.max_rejects
                and math.sqrt(self.kf.ps[0][0]) <= s.max_position_std_m)

    def state(self) -> tuple[float, float, float]:
        """(position, velocity, δ̂) of the primary frame."""
        x = self.kf.xs
        return x[0], x[1], x[2]


@mypyc_attr(serializable=True, allow_interpreted_subclasses=True)
class Observer:
    """The core's estimator: fused depth + floor, or the thesis's separate filters."""

    def __init__(self, model: HeaveModel, settings: ObserverSettings) -> None:
        self.settings = settings
        if settings.fusion:
            self.depth = HeaveObserver(model, settings, "fused")
            self.alt: HeaveObserver | None = None
        else:
            self.depth = HeaveObserver(model, settings, "depth")
            self.alt = HeaveObserver(model, settings, "altitude")

    def advance_to(self, t: float, thrust: float) -> None:
        """Predict every filter up to time t."""
        self.depth.advance_to(t, thrust)
        if self.alt is not None:
            self.alt.advance_to(t, thrust)

    def _at(self, obs: HeaveObserver, t: float, thrust: float) -> bool:
        """Bring `obs` to sample time t; False when the sample is too late to use."""
        if obs.t is not None and t < obs.t - LATE_SAMPLE_S:
            return False
        obs.advance_to(t, thrust)
        return True

    def add_depth(self, t: float, z: float, thrust: float) -> bool:
        """Feed one depth sample that arrived at t (taken `depth_latency_s` before; one that
        arrives after the filter's time is fused as of its own); False when gated out or too
        late."""
        if not self._at(self.depth, t, thrust):
            self.depth.primary.late_dropped += 1
            return False
        d = self.depth
        lag = (d.t if d.t is not None else t) - (t - self.settings.depth_latency_s)
        return d.update_primary(z, lag, thrust)

    def add_altitude(self, t: float, h: float, thrust: float) -> bool:
        """Feed one altimeter sample taken at t; False when gated out or too late."""
        obs = self.alt if self.alt is not None else self.depth
        stats = obs.primary if self.alt is not None else obs.secondary
        if not self._at(obs, t, thrust):
            stats.late_dropped += 1
            return False
        return obs.update_primary(h) if self.alt is not None else obs.update_altitude(h)

    @property
    def floor_channel(self) -> HeaveObserver:
        """The filter that holds the floor: the fused one, or the thesis's altitude filter."""
        return self.alt if self.alt is not None else self.depth

    @property
    def altitude_stats(self) -> GateStats:
        """Counters of the altimeter channel."""
        return self.alt.primary if self.alt is not None else self.depth.secondary

    def estimate(self) -> Estimate | None:
        """The current estimate, None before the first depth sample."""
        d = self.depth
        if not d.initialised:
            return None
        z, w, delta = d.state()
        z_std = math.sqrt(d.kf.ps[0][0])
        alt_ok = self.altitude_stats.since_accept_s <= self.settings.max_altitude_coast_s
        if self.alt is None:
            if not d.floor_initialised:
                return Estimate(z, w, delta, z_std, d.healthy)
            f = d.kf.xs[3]
            p = d.kf.ps
            var_h = p[3][3] + p[0][0] - 2 * p[0][3]
            return Estimate(z, w, delta, z_std, d.healthy, altitude=f - z,
                            altitude_std=math.sqrt(max(var_h, 0.0)),
                            altitude_healthy=alt_ok and d.healthy, floor=f)
        a = self.alt
        if not a.initialised:
            return Estimate(z, w, delta, z_std, d.healthy)
        h, _, _ = a.state()
        return Estimate(z, w, delta, z_std, d.healthy, altitude=h,
                        altitude_std=math.sqrt(a.kf.ps[0][0]),
                        altitude_healthy=alt_ok and a.healthy, floor=h + z)

    def altitude_rate(self) -> float | None:
        """ḣ = ḟ − ż in the fused layout, the altitude filter's own otherwise."""
        if self.alt is None:
            d = self.depth
            return d.kf.xs[4] - d.state()[1] if d.floor_initialised else None
        return self.alt.state()[1] if self.alt.initialised else None
