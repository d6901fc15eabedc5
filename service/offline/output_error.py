"""Output-error refinement of an identification: fit the simulated depth to the measured one.

The least squares of SPEC §4 (thesis eq. 4) regresses a twice-differentiated depth on the
model's regressors. With 5 Hz depth and centimetres of noise that is an errors-in-variables
problem: the smoothing window trades noise against bias, and α, the weakest parameter, moves
by tens of per cent with the window. This module starts from that estimate and minimises the
error of the simulated depth instead, by multiple shooting: the trial is cut into windows of
`shoot_s`, each simulated from its own initial depth and speed (free parameters, so a drift or
an unmodelled push spoils one window, not the fit), all sharing θ = [α, β, γ, δ]. Depth is
never differentiated, so the noise enters where the model says it does: on the measurement.

Pure numpy/scipy on the uniform grid that `service.offline.trial` prepares; no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares as nonlinear_least_squares

from config.vehicle import heave_rk4_step

Vector = npt.NDArray[np.float64]
Matrix = npt.NDArray[np.float64]

SUBSTEPS = 4          # RK4 substeps per grid interval, each with its own mean thrust: at 5 Hz a
                      # 0.05 s substep puts a thrust step within 1 mm of where it acted
MIN_WINDOW = 10       # samples: a window shorter than this says nothing about θ
HUBER_SIGMA = 3.0     # residuals beyond this many noise σ count linearly (leftover spikes)
MAX_SPEED = 5.0       # m/s: bound on a window's initial heave speed
SPEED_CLIP = 20.0     # m/s: no vehicle heaves faster; the simulation never leaves this
# physical bounds on θ (drag dissipates, thrust pushes the way it says): they also keep a
# trial step of the optimiser from simulating an unstable vehicle into overflow
THETA_LOWER = np.array([-10.0, -100.0, 1e-5, -20.0])
THETA_UPPER = np.array([0.0, 0.0, 1.0, 20.0])
THETA_RANGE = THETA_UPPER - THETA_LOWER
THETA_SCALE = np.array([0.1, 1.0, 0.01, 0.01])  # typical sizes, for difference steps
FD_STEP = 1e-6
TIMING_LIMIT_S = 0.3  # |τ| bound: a stream period or a thruster delay, not a lost second
TIMING_STEP_S = 1e-3  # thrust means are piecewise linear in τ: a coarse difference is exact


@dataclass(frozen=True)
class OutputErrorFit:
    """θ fitted to the measured depth, with its evidence."""

    theta: Vector          # [α, β, γ, δ]
    stderr: Vector         # 1σ from the Gauss–Newton covariance at the optimum
    covariance: Matrix     # 4 × 4, θ only (τ and the windows' initial states marginalised)
    depth_rms_m: float     # RMS of measured − simulated depth
    noise_m: float         # the depth noise the fit assumed (robust, from second differences)
    windows: int           # shooting windows used
    samples: int           # depth samples fitted
    iterations: int
    converged: bool
    message: str
    timing_s: float = 0.0  # τ: the thrust acts this much later than logged, against depth
    timing_stderr_s: float = 0.0
    timing_estimated: bool = False


def depth_noise(z: Vector) -> float:
    """Robust σ of white depth noise: a second difference of it has variance 6σ²."""
    d2 = np.diff(z[np.isfinite(z)], 2)
    if d2.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def cut_windows(usable: npt.NDArray[np.bool_], length: int) -> tuple[npt.NDArray[np.int64],
                                                                   npt.NDArray[np.bool_]]:
    """Windows of `length` samples over the runs of usable samples (a run's tail shorter than
    half a window joins the window before it): (S, N) grid indices, padded by repeating the
    last one, and the (S, N) mask of real samples."""
    runs: list[tuple[int, int]] = []
    start: int | None = None
    for i, ok in enumerate(np.append(usable, False)):
        if ok and start is None:
            start = i
        elif not ok and start is not None:
            runs.append((start, i))
            start = None
    spans: list[tuple[int, int]] = []
    for a, b in runs:
        if b - a < MIN_WINDOW:
            continue
        cuts = list(range(a, b, length))
        ends = [min(c + length, b) for c in cuts]
        if len(cuts) > 1 and ends[-1] - cuts[-1] < length // 2:
            cuts.pop()
            ends.pop()
            ends[-1] = b
        spans.extend(zip(cuts, ends, strict=True))
    if not spans:
        raise ValueError(f"no stretch of ≥ {MIN_WINDOW} usable depth samples to simulate")
    n = max(e - s for s, e in spans)
    k = np.arange(n)
    index = np.array([np.minimum(s + k, e - 1) for s, e in spans], dtype=np.int64)
    mask = np.array([k < e - s for s, e in spans])
    return index, mask


def simulate_windows(theta: Vector, z0: Vector, w0: Vector, thrust: Matrix,
                     step: float) -> Matrix:
    """Depth of every window (rows) on the grid, RK4 on ẅ = αw + βw|w| + γT + δ."""
    a, b, g, d = (float(v) for v in theta)
    s, n = thrust.shape[:2]
    out = np.empty((s, n))
    z, w = z0.astype(float), w0.astype(float)
    h = step / SUBSTEPS
    for k in range(n):
        out[:, k] = z
        for i in range(SUBSTEPS):
            force = g * thrust[:, k, i] + d
            z, w = heave_rk4_step(a, b, z, w, h, force, force, force)
            # a trial θ of the optimiser can make explicit RK4 unstable (drag ≫ 1/h): bound
            # the speed so the step costs a large residual, not an overflow
            w = np.clip(w, -SPEED_CLIP, SPEED_CLIP)
    return out


def _initial_speed(z: Matrix, mask: npt.NDArray[np.bool_], step: float) -> Vector:
    """Each window's starting speed: the slope of a line through its first samples."""
    m = 5
    k = np.arange(m) * step
    out = np.zeros(z.shape[0])
    for j in range(z.shape[0]):
        use = mask[j, :m]
        if use.sum() >= 2:
            out[j] = float(np.polyfit(k[use], z[j, :m][use], 1)[0])
    return out


def refine(theta0: Vector, grid_z: Vector, thrust_of: Callable[[float], Matrix],
           usable: npt.NDArray[np.bool_], step: float, shoot_s: float = 20.0,
           estimate_timing: bool = True, max_iterations: int = 200,
           loss: str = "huber") -> OutputErrorFit:
    """Minimise the simulated-depth error from `theta0` (ValueError when the trial has nothing
    to simulate). `thrust_of(τ)` gives the (grid, SUBSTEPS) mean thrusts with the commands
    acting τ seconds later than logged; `usable` marks the grid samples to fit (deep enough,
    thrust known). With `estimate_timing`, τ is fitted too: α moves by several per cent per
    10 ms of thrust-to-depth timing, and a log's timing is rarely known that well."""
    length = max(round(shoot_s / step), MIN_WINDOW)
    index, mask = cut_windows(usable, length)
    s = index.shape[0]
    z_meas = grid_z[index]
    noise = max(depth_noise(grid_z[usable]), 1e-4)
    g = 5 if estimate_timing else 4  # global parameters: θ (and τ)
    rows = np.nonzero(mask)[0]  # the window of each residual
    cols = np.arange(rows.size)
    fixed = thrust_of(0.0)[index]
    cache: dict[float, Matrix] = {0.0: fixed}

    def thrust(tau: float) -> Matrix:
        if tau not in cache:
            if len(cache) > 8:
                cache.clear()
            cache[tau] = thrust_of(tau)[index]
        return cache[tau]

    def residuals(p: Vector) -> Vector:
        forces = thrust(float(p[4])) if estimate_timing else fixed
        sim = simulate_windows(p[:4], p[g:g + s], p[g + s:], forces, step)
        r: Vector = (sim - z_meas)[mask]
        return r

    def jacobian(p: Vector) -> Matrix:
        """Forward differences: θ (and τ) one at a time, all windows' initial speeds at once
        (each moves only its own window); ∂z/∂z0 is 1 (depth does not enter the dynamics)."""
        base = residuals(p)
        jac = np.zeros((rows.size, p.size))
        for i in range(g):
            dp = (TIMING_STEP_S if i == 4 else FD_STEP * max(abs(float(p[i])), THETA_SCALE[i]))
            q = p.copy()
            q[i] += dp
            jac[:, i] = (residuals(q) - base) / dp
        jac[cols, g + rows] = 1.0
        q = p.copy()
        q[g + s:] += FD_STEP
        jac[cols, g + s + rows] = (residuals(q) - base) / FD_STEP
        return jac

    theta = np.clip(np.asarray(theta0, dtype=float), THETA_LOWER + 1e-9 * THETA_RANGE,
                    THETA_UPPER - 1e-9 * THETA_RANGE)
    z0 = z_meas[:, 0].copy()
    w0 = np.clip(_initial_speed(z_meas, mask, step), -0.999 * MAX_SPEED, 0.999 * MAX_SPEED)
    timing = [0.0] if estimate_timing else []
    p0 = np.concatenate([theta, timing, z0, w0])
    lim = [TIMING_LIMIT_S] if estimate_timing else []
    lower = np.concatenate([THETA_LOWER, np.negative(lim), np.full(s, -np.inf),
                            np.full(s, -MAX_SPEED)])
    upper = np.concatenate([THETA_UPPER, lim, np.full(s, np.inf), np.full(s, MAX_SPEED)])
    res = nonlinear_least_squares(residuals, p0, jac=jacobian, x_scale="jac",
                                  bounds=(lower, upper), loss=loss, tr_solver="exact",
                                  f_scale=HUBER_SIGMA * noise,
                                  max_nfev=max_iterations, method="trf")
    r = res.fun
    jac = jacobian(res.x)  # undamped by the loss: the covariance of the plain fit
    sigma2 = float(r @ r) / max(r.size - p0.size, 1)
    cov_full = sigma2 * np.linalg.pinv(jac.T @ jac)
    cov = cov_full[:4, :4]
    tau = float(res.x[4]) if estimate_timing else 0.0
    tau_se = math.sqrt(max(float(cov_full[4, 4]), 0.0)) if estimate_timing else 0.0
    return OutputErrorFit(theta=np.asarray(res.x[:4], dtype=float),
                          stderr=np.sqrt(np.maximum(np.diag(cov), 0.0)), covariance=cov,
                          depth_rms_m=float(np.sqrt(np.mean(r ** 2))), noise_m=noise,
                          windows=s, samples=int(r.size), iterations=int(res.nfev),
                          converged=bool(res.status > 0), message=str(res.message),
                          timing_s=tau, timing_stderr_s=tau_se, timing_estimated=estimate_timing)
