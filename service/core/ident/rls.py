"""Recursive least squares with exponential forgetting and an a-priori outlier gate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Vector = npt.NDArray[np.float64]
Matrix = npt.NDArray[np.float64]


# -- recursive least squares ------------------------------------------------------------------
@dataclass
class RecursiveLeastSquares:
    """RLS with exponential forgetting λ; P is kept bounded so a quiet spell cannot blow it up."""

    theta: Vector
    p: Matrix
    forgetting: float = 0.998
    max_trace: float = 1e6
    noise_var: float = 1e-4  # running residual variance (m/s²)², for the standard errors
    gate_sigma: float = 5.0  # rows with an a-priori residual beyond this many σ are outliers
    updates: int = 0
    rejected: int = 0

    @classmethod
    def from_prior(cls, theta0: Vector, prior_std: Vector, noise_std: float,
                   forgetting: float) -> RecursiveLeastSquares:
        """Start at θ0 with prior 1σ `prior_std`; P is the covariance over the noise variance."""
        p0 = np.diag((prior_std / noise_std) ** 2)
        return cls(theta=theta0.astype(float).copy(), p=p0, forgetting=forgetting,
                   max_trace=float(np.trace(p0)), noise_var=noise_std**2)

    def update(self, phi: Vector, y: float) -> bool:
        """Take one row; False when it was gated out as an outlier (a depth spike)."""
        lam = self.forgetting
        err = float(y - phi @ self.theta)
        p_phi = self.p @ phi
        denom = lam + float(phi @ p_phi)
        limit = self.gate_sigma**2 * self.noise_var * denom
        # the noise level learns from every row, clipped at the gate so it can grow but a
        # spike cannot inflate it
        self.noise_var = lam * self.noise_var + (1.0 - lam) * min(err * err / denom,
                                                                  self.gate_sigma**2
                                                                  * self.noise_var)
        if err * err > limit:
            self.rejected += 1
            return False
        gain = p_phi / denom
        self.theta = self.theta + gain * err
        p = (self.p - np.outer(gain, p_phi)) / lam
        p = 0.5 * (p + p.T)
        trace = float(np.trace(p))
        if trace > self.max_trace:
            p *= self.max_trace / trace
        self.p = p
        self.updates += 1
        return True

    @property
    def stderr(self) -> Vector:
        """1σ of each parameter: sqrt(σ² P_ii)."""
        std: Vector = np.sqrt(np.maximum(np.diag(self.p), 0.0) * self.noise_var)
        return std
