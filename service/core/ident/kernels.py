"""Savitzky–Golay kernels for identification rows (SPEC §4).

Depth is measured, so ż and z¨ come from a Savitzky–Golay differentiator. Its second-derivative
kernel c₂ equals K ⊛ (second difference) for a smoothing kernel K, so the SG acceleration is
exactly K ⊛ z¨: every other column (ż via K ⊛ central difference, T via K) is filtered by the
same K and the regression stays consistent even across thrust steps. The nonlinear column uses
v from a short high-order SG (7 samples, order 4), see docs/identification.md. The coefficients
equal `scipy.signal.savgol_coeffs(…, use="dot")` to 1e-14 (tests/test_rls.py); they stay
written out because scipy's differ in the last bits, and the documented fits reproduce exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Vector = npt.NDArray[np.float64]

POINT_WINDOW, POINT_ORDER = 7, 4  # the v|v| column's velocity differentiator


# -- differentiation kernels ------------------------------------------------------------------
@dataclass(frozen=True)
class Kernels:
    """Correlation kernels (length `window`) turning a uniform depth window into one row."""

    accel: Vector  # c₂: Savitzky–Golay second derivative at the centre = K ⊛ z¨
    velocity: Vector  # K ⊛ ż (central differences)
    smooth: Vector  # K itself, for the thrust and v|v| columns
    point_velocity: Vector  # short SG first derivative, for v|v| inside the window

    @property
    def window(self) -> int:
        """Samples of the SG window."""
        return int(self.accel.size)

    @property
    def span(self) -> int:
        """Samples one row needs (the window plus the point-velocity margins)."""
        return self.window + 2 * self.margin

    @property
    def margin(self) -> int:
        """Extra samples each side a row needs beyond the SG window."""
        return self.point_velocity.size // 2


def savgol_coefficients(window: int, order: int, deriv: int, dt: float) -> Vector:
    """Savitzky–Golay correlation coefficients for the `deriv`-th derivative at the centre."""
    if window % 2 == 0 or window <= order:
        raise ValueError(f"window must be odd and > order; got {window}, order {order}")
    half = window // 2
    x = np.arange(-half, half + 1, dtype=float)
    vander = np.vander(x, order + 1, increasing=True)
    pinv = np.linalg.pinv(vander)
    coeffs: Vector = pinv[deriv] * math.factorial(deriv) / dt**deriv
    return coeffs


def kernels(window: int, order: int, dt: float) -> Kernels:
    """The consistent kernel set for a window of `window` samples spaced `dt`."""
    c2 = savgol_coefficients(window, order, 2, dt)
    k, remainder = np.polydiv(c2 * dt * dt, np.array([1.0, -2.0, 1.0]))
    if np.max(np.abs(remainder)) > 1e-9 * np.max(np.abs(c2 * dt * dt)):
        raise ValueError("Savitzky–Golay kernel is not a smoothed second difference")
    k = np.asarray(k, dtype=float)
    velocity = (np.pad(k, (2, 0)) - np.pad(k, (0, 2))) / (2.0 * dt)
    point = savgol_coefficients(POINT_WINDOW, POINT_ORDER, 1, dt)
    return Kernels(accel=c2, velocity=velocity, smooth=np.pad(k, (1, 1)), point_velocity=point)


def window_samples(window_s: float, dt: float) -> int:
    """The odd number of samples closest to a window of `window_s` seconds (at least 5)."""
    n = max(round(window_s / dt), 5)
    return n if n % 2 == 1 else n + 1
