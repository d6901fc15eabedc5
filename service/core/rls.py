"""The identification math's old address, kept so existing imports work: it now lives in
`service.core.ident` (kernels, regression, rls, online), below the tick and not importing it."""

from __future__ import annotations

from service.core.ident.kernels import (
    POINT_ORDER,
    POINT_WINDOW,
    Kernels,
    kernels,
    savgol_coefficients,
    window_samples,
)
from service.core.ident.online import (
    MAX_ACCEL,
    SPIKE_FLOOR_M,
    SPIKE_RUN,
    STALE_S,
    OnlineEstimate,
    OnlineIdentifier,
    OnlineUpdate,
    TickIdentifier,
    bounded_model,
    drift_thresholds,
)
from service.core.ident.regression import (
    PARAMS,
    SYMBOLS,
    Fit,
    Rows,
    condition_number,
    interval_means,
    least_squares,
    model_of,
    regression_rows,
    regressor,
    theta_of,
)
from service.core.ident.rls import RecursiveLeastSquares

__all__ = [
    "MAX_ACCEL", "PARAMS", "POINT_ORDER", "POINT_WINDOW", "SPIKE_FLOOR_M", "SPIKE_RUN",
    "STALE_S", "SYMBOLS", "Fit", "Kernels", "OnlineEstimate", "OnlineIdentifier",
    "OnlineUpdate", "RecursiveLeastSquares", "Rows", "TickIdentifier", "bounded_model",
    "condition_number", "drift_thresholds", "interval_means", "kernels", "least_squares",
    "model_of", "regression_rows", "regressor", "savgol_coefficients", "theta_of",
    "window_samples",
]
