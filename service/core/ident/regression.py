"""Regression rows and batch least squares for z¨ = α ż + β ż|ż| + γ T + δ (SPEC §4).

The model is linear in θ = [α, β, γ, δ] with the regressor φ = [ż, ż|ż|, T, 1]. At 5 Hz the
second difference at sample k sees the thrust of both neighbouring intervals, so the thrust
column is the mean of the interval before and after (docs/identification.md).
`least_squares` is the offline solve (`fathom identify`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from config.vehicle import HeaveModel
from service.core.ident.kernels import Kernels

Vector = npt.NDArray[np.float64]
Matrix = npt.NDArray[np.float64]

PARAMS = ("alpha", "beta", "gamma", "delta")
SYMBOLS = ("α", "β", "γ", "δ")


# -- regression rows --------------------------------------------------------------------------
def regressor(w: float, thrust: float) -> Vector:
    """φ = [ż, ż|ż|, T, 1] for one sample (the row of SPEC §4)."""
    return np.array([w, w * abs(w), thrust, 1.0])


def theta_of(model: HeaveModel) -> Vector:
    """θ = [α, β, γ, δ] of a model."""
    return np.array([model.alpha, model.beta, model.gamma, model.delta])


def model_of(theta: Vector | tuple[float, ...], mass: float) -> HeaveModel:
    """The heave model with parameters θ and dry mass `mass`."""
    a, b, g, d = (float(v) for v in theta)
    return HeaveModel(alpha=a, beta=b, gamma=g, delta=d, mass=mass)


@dataclass(frozen=True)
class Rows:
    """Regression rows from a uniform trial: y = H θ, each row centred at `index` of the input."""

    h: Matrix  # (n, 4): [ż, ż|ż|, T, 1] filtered by K
    y: Vector  # (n,): the SG acceleration
    index: npt.NDArray[np.int64]  # centre sample of each row in the input arrays


def regression_rows(z: Vector, thrust: Vector, kern: Kernels) -> Rows:
    """All rows of a uniform trial: depth z_k (m) at t_k, `thrust[k]` the mean thrust (N)
    over [t_k, t_k+1). Rows whose window is incomplete are left out."""
    n, m = kern.window, kern.margin
    if z.size < kern.span:
        empty = np.zeros((0, 4))
        return Rows(empty, np.zeros(0), np.zeros(0, dtype=np.int64))
    y = np.correlate(z, kern.accel, mode="valid")
    w = np.correlate(z, kern.velocity, mode="valid")
    v = np.full(z.size, np.nan)
    v[m:z.size - m] = np.correlate(z, kern.point_velocity, mode="valid")
    ww = np.correlate(v * np.abs(v), kern.smooth, mode="valid")
    tk = np.full(z.size, np.nan)
    tk[1:] = 0.5 * (thrust[:-1] + thrust[1:]) if thrust.size > 1 else np.nan
    t = np.correlate(tk, kern.smooth, mode="valid")
    h = np.column_stack([w, ww, t, np.ones_like(w)])
    index = np.arange(n // 2, n // 2 + y.size, dtype=np.int64)
    ok = np.all(np.isfinite(h), axis=1) & np.isfinite(y)
    return Rows(h[ok], y[ok], index[ok])


def interval_means(t_cmd: Vector, value: Vector, grid: Vector, step: float) -> Vector:
    """Mean over [g, g + step) of a piecewise-constant signal (value[i] from t_cmd[i] on),
    for each g in `grid`; before the first command the signal is its first value."""
    def integral(t: Vector) -> Vector:
        """∫ of the signal from t_cmd[0] to each t."""
        idx = np.clip(np.searchsorted(t_cmd, t, side="right") - 1, 0, t_cmd.size - 1)
        seg = np.concatenate([[0.0], np.cumsum(value[:-1] * np.diff(t_cmd))])
        out: Vector = seg[idx] + value[idx] * (t - t_cmd[idx])
        return out
    means: Vector = (integral(grid + step) - integral(grid)) / step
    return means


# -- batch least squares ----------------------------------------------------------------------
@dataclass(frozen=True)
class Fit:
    """A least-squares solution with the evidence of its quality."""

    theta: Vector  # [α, β, γ, δ]
    stderr: Vector  # 1σ of each parameter (white-residual assumption)
    covariance: Matrix
    residual_rms: float  # m/s²
    condition: float  # of H with unit-norm columns (scale-free)
    samples: int

    def model(self, mass: float) -> HeaveModel:
        """The identified heave model."""
        return model_of(self.theta, mass)


def condition_number(h: Matrix) -> float:
    """Condition number of H after scaling each column to unit norm (ill-posedness, not units)."""
    norms = np.linalg.norm(h, axis=0)
    norms[norms == 0.0] = 1.0
    return float(np.linalg.cond(h / norms))


def least_squares(h: Matrix, y: Vector) -> Fit:
    """Solve y = H θ (thesis eq. 4) with standard errors from the residual variance."""
    n, p = h.shape
    if n <= p:
        raise ValueError(f"need more than {p} rows for {p} parameters; got {n}")
    theta = np.asarray(np.linalg.lstsq(h, y, rcond=None)[0], dtype=np.float64)
    resid = y - h @ theta
    sigma2 = float(resid @ resid) / (n - p)
    cov = sigma2 * np.linalg.pinv(h.T @ h)
    return Fit(theta=theta, stderr=np.sqrt(np.maximum(np.diag(cov), 0.0)), covariance=cov,
               residual_rms=float(np.sqrt(np.mean(resid**2))), condition=condition_number(h),
               samples=n)
