"""A trial log as arrays, and the offline identification of SPEC §4 on it (no file I/O).

`Trial` holds what every reader produces: depth samples (s, m) and the thruster command
history (s, rpm %, held until the next command). `identify_trial` resamples depth onto a uniform
grid (split at gaps), removes spikes, builds the consistent Savitzky–Golay regression rows of
`service.core.ident`, solves the least squares, refines it on the simulated depth (output error,
far less sensitive to noise and smoothing) and says how well the trial excited the model.
`simulate` free-runs an identified model on the trial's thrust for the comparison plot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
from scipy.signal import savgol_filter

from config.vehicle import HeaveModel, ThrusterCurve, heave_rk4_step
from service.core.ident.kernels import kernels, window_samples
from service.core.ident.online import OnlineIdentifier, OnlineUpdate
from service.core.ident.regression import (
    SYMBOLS,
    Fit,
    interval_means,
    least_squares,
    regression_rows,
)
from service.offline.output_error import SUBSTEPS, TIMING_LIMIT_S, OutputErrorFit, refine

Vector = npt.NDArray[np.float64]

MIN_ROWS = 150  # fewer regression rows than this (30 s at 5 Hz) is too few samples
MIN_SPEED_RANGE = 0.2  # m/s: peak-to-peak heave speed below this does not separate α and β
MIN_REVERSE_SPEED = 0.05  # m/s: both directions of motion must reach at least this
MAX_CONDITION = 100.0  # of the column-normalised regressor matrix
MAX_REL_STDERR = 0.2  # a parameter with a larger relative standard error is poorly determined
GAP_STEPS = 3.0  # a depth gap longer than this many grid steps splits the trial
TRIM_SIGMA, TRIM_PASSES = 5.0, 3  # rows beyond 5 robust σ of the residual are outliers


@dataclass(frozen=True)
class Trial:
    """Depth samples and thruster commands from one log."""

    t: Vector  # depth sample times (s), increasing
    depth: Vector  # m, positive down
    cmd_t: Vector  # command times (s), increasing
    cmd_pct: Vector  # rpm %, positive down, held until the next command; NaN: unknown
    source: str = ""  # what the readers took the data from

    def __post_init__(self) -> None:
        """The arrays must pair up."""
        if self.t.size != self.depth.size or self.cmd_t.size != self.cmd_pct.size:
            raise ValueError("trial arrays differ in length")


@dataclass(frozen=True)
class Options:
    """How to turn a trial into regression rows."""

    window_s: float = 2.2
    polyorder: int = 2
    rate_hz: float | None = None  # grid rate; None: the depth's median sample rate
    min_depth_m: float = 0.3  # rows whose window is shallower are left out (the surface)
    thrust_delay_s: float = 0.0  # the command acts this much later (thruster delay)
    thrust_lag_s: float = 0.0  # first-order thrust lag (time constant) after the delay
    dead_zone_pct: float = 0.0  # |command| below this gives no thrust
    depth_latency_s: float = 0.0  # depth samples were logged this much after the fact
    spike_sigma: float = 6.0  # robust outlier rejection on depth (0: off)
    method: str = "output-error"  # or "least-squares": SPEC §4's equation error alone
    shoot_s: float = 20.0  # output-error shooting window (s)
    estimate_timing: bool = True  # output error also fits the thrust-to-depth timing τ


@dataclass(frozen=True)
class Identification:
    """The fit and what it was fitted on (for reports and plots)."""

    fit: Fit
    warnings: tuple[str, ...]
    grid: Vector  # times of the uniform samples used (s)
    depth: Vector  # resampled depth on the grid (m), NaN across gaps
    thrust: Vector  # mean thrust per grid interval (N)
    row_t: Vector  # centre time of each regression row (s)
    accel: Vector  # the SG acceleration of each row (m/s²)
    regressors: npt.NDArray[np.float64]  # (n, 4)
    segments: tuple[tuple[int, int], ...] = field(default=())  # [start, end) grid indices
    step: float = 0.2
    window: int = 11
    least_squares: Fit | None = None  # SPEC §4's equation-error fit (`fit` when not refined)
    output_error: OutputErrorFit | None = None  # the refinement `fit` came from, if any

    def modelled_accel(self, model: HeaveModel | None = None) -> Vector:
        """Acceleration the (identified) model predicts on each row."""
        theta = self.fit.theta if model is None else np.array(
            [model.alpha, model.beta, model.gamma, model.delta])
        pred: Vector = self.regressors @ theta
        return pred


def median_step(t: Vector) -> float:
    """The typical sample interval of a time series (s)."""
    d = np.diff(t)
    d = d[d > 0]
    if d.size == 0:
        raise ValueError("need at least two depth samples at distinct times")
    return float(np.median(d))


def lagged_means(t_cmd: Vector, value: Vector, grid: Vector, step: float, lag: float,
                 sub: int = 20) -> Vector:
    """Interval means of a piecewise-constant command passed through a first-order lag
    (exact discretisation on a grid `sub` times finer, started five time constants early)."""
    h = step / sub
    pre = math.ceil(5.0 * lag / h)
    fine = grid[0] + h * np.arange(-pre, grid.size * sub)
    idx = np.clip(np.searchsorted(t_cmd, fine, side="right") - 1, 0, t_cmd.size - 1)
    u = value[idx]
    a = 1.0 - math.exp(-h / lag)
    y = np.empty_like(u)
    acc = float(u[0])
    for k in range(u.size):  # y_k is the mean-ish thrust over [fine_k, fine_k + h)
        y[k] = acc
        acc += a * (float(u[k]) - acc)
    means: Vector = y[pre:].reshape(grid.size, sub).mean(axis=1)
    return means


def despike(z: Vector, sigma: float, passes: int = 6) -> Vector:
    """Replace spikes by a local cubic fit through their neighbours.

    Each pass fits a Savitzky–Golay cubic (7 samples) and replaces the samples whose residual
    is a local peak beyond `sigma` robust σ; refitting lets a spike's pull on its neighbours
    fade and catches back-to-back spikes. Only peaks are touched, so the real curvature at
    thrust steps survives (a running median would flatten it and bias the identification).
    """
    out = z.copy()
    if sigma <= 0.0 or z.size < 7:
        return out
    for _ in range(passes):
        fit = savgol_filter(out, 7, 3)
        resid = np.abs(out - fit)
        thr = sigma * 1.4826 * float(np.median(resid)) + 1e-6
        peak = resid > thr
        peak[1:] &= resid[1:] >= resid[:-1]
        peak[:-1] &= resid[:-1] >= resid[1:]
        if not np.any(peak):
            break
        idx = np.flatnonzero(peak)
        inner = idx[(idx > 0) & (idx < z.size - 1)]
        out[inner] = 0.5 * (out[inner - 1] + out[inner + 1])
        edge = idx[(idx == 0) | (idx == z.size - 1)]
        out[edge] = fit[edge]
    return out


def resample(trial: Trial, step: float) -> tuple[Vector, Vector, list[tuple[int, int]]]:
    """Depth on a uniform grid by linear interpolation, NaN where the samples have gaps."""
    t = trial.t
    # the grid has the samples' own phase (circular mean of t mod step): a uniform log's
    # samples are then its grid points, not averaged pairwise by the interpolation, which
    # would hide part of the noise and smooth the curvature at thrust steps
    angle = 2.0 * math.pi * np.mod(t, step) / step
    phase = step * (math.atan2(float(np.sin(angle).mean()), float(np.cos(angle).mean()))
                    / (2.0 * math.pi)) % step
    first = phase + step * math.ceil((t[0] - phase) / step - 1e-9)
    grid = first + step * np.arange(max(math.floor((t[-1] - first) / step + 1e-9) + 1, 0))
    z = np.interp(grid, t, trial.depth)
    idx = np.clip(np.searchsorted(t, grid), 1, t.size - 1)
    gap = (t[idx] - t[idx - 1]) > GAP_STEPS * step + 1e-9
    z[gap] = np.nan
    segments: list[tuple[int, int]] = []
    start: int | None = None
    for i, bad in enumerate(gap):
        if not bad and start is None:
            start = i
        elif bad and start is not None:
            segments.append((start, i))
            start = None
    if start is not None:
        segments.append((start, grid.size))
    return grid, z, segments


def command_thrust(trial: Trial, curve: ThrusterCurve,
                   opts: Options) -> tuple[Vector, npt.NDArray[np.bool_]]:
    """The thrust (N) of each logged command after the dead zone (0 where unknown), and
    which commands are unknown (a released channel): what every time shift reuses."""
    if trial.cmd_t.size == 0:
        raise ValueError("the log holds no thruster commands")
    unknown = ~np.isfinite(trial.cmd_pct)
    thrust_cmd = np.array([0.0 if bad or abs(u) < opts.dead_zone_pct
                           else curve.thrust(float(u))
                           for u, bad in zip(trial.cmd_pct, unknown, strict=True)])
    return thrust_cmd, unknown


def thrust_means(trial: Trial, curve: ThrusterCurve, opts: Options, grid: Vector, step: float,
                 sub: int = 1, commands: tuple[Vector, npt.NDArray[np.bool_]] | None = None
                 ) -> npt.NDArray[np.float64]:
    """Mean thrust (N) over each of `sub` equal parts of every grid interval [g, g + step),
    shape (grid.size, sub), after the configured delay, lag and dead zone; NaN where the
    thrust is unknown (a released channel). `commands`: `command_thrust`'s, if at hand."""
    thrust_cmd, unknown = commands if commands is not None else command_thrust(trial, curve,
                                                                                  opts)
    t_cmd = trial.cmd_t + opts.thrust_delay_s
    h = step / sub
    fine = (grid[:, None] + h * np.arange(sub)[None, :]).ravel()
    means = (lagged_means(t_cmd, thrust_cmd, fine, h, opts.thrust_lag_s)
             if opts.thrust_lag_s > 0.0 else interval_means(t_cmd, thrust_cmd, fine, h))
    if unknown.any():  # intervals touched by unknown thrust (released channel) are left out
        means[interval_means(t_cmd, unknown.astype(float), fine, h) > 1e-9] = np.nan
    out: npt.NDArray[np.float64] = means.reshape(grid.size, sub)
    return out


def identify_trial(trial: Trial, curve: ThrusterCurve, opts: Options,
                   mass: float = 30.0) -> Identification:
    """Least squares of SPEC §4 on a trial, then (method "output-error") its refinement on the
    simulated depth (`service.offline.output_error`); ValueError when there is nothing to fit."""
    keep = np.isfinite(trial.depth)
    if int(keep.sum()) < 2:
        raise ValueError("the log holds fewer than two valid depth samples")
    t_dep = trial.t[keep] - opts.depth_latency_s
    cleaned = Trial(t_dep, despike(trial.depth[keep], opts.spike_sigma), trial.cmd_t,
                    trial.cmd_pct, trial.source)
    step = 1.0 / opts.rate_hz if opts.rate_hz else median_step(t_dep)
    grid, z, segments = resample(cleaned, step)
    commands = command_thrust(trial, curve, opts)
    thrust = thrust_means(trial, curve, opts, grid, step, commands=commands)[:, 0]
    kern = kernels(window_samples(opts.window_s, step), opts.polyorder, step)
    hs, ys, ts = [], [], []
    half = kern.span // 2
    for a, b in segments:
        rows = regression_rows(z[a:b], thrust[a:b], kern)
        if rows.y.size == 0:
            continue
        centre = rows.index + a
        zmin = np.array([np.min(z[c - half:c + half + 1]) for c in centre])
        ok = zmin >= opts.min_depth_m
        hs.append(rows.h[ok])
        ys.append(rows.y[ok])
        ts.append(grid[centre[ok]])
    if not hs or sum(y.size for y in ys) <= 4:
        raise ValueError(f"too few samples to identify: the log gives "
                         f"{sum(y.size for y in ys)} usable rows deeper than "
                         f"{opts.min_depth_m} m (need > 4, want ≥ {MIN_ROWS})")
    h, y, row_t = np.vstack(hs), np.concatenate(ys), np.concatenate(ts)
    fit = least_squares(h, y)
    for _ in range(TRIM_PASSES):  # rows a leftover spike wrecked: trim and refit
        resid = np.abs(y - h @ fit.theta)
        ok = resid <= TRIM_SIGMA * 1.4826 * float(np.median(resid)) + 1e-9
        if ok.all() or ok.sum() <= 4:
            break
        h, y, row_t = h[ok], y[ok], row_t[ok]
        fit = least_squares(h, y)
    ls_fit, refined, notes = fit, None, []
    if opts.method == "output-error" and fit.theta[2] > 0.0:  # γ ≤ 0: nothing to refine
        def thrust_of(tau: float) -> npt.NDArray[np.float64]:
            shifted = replace(opts, thrust_delay_s=opts.thrust_delay_s + tau)
            return thrust_means(trial, curve, shifted, grid, step, SUBSTEPS, commands)

        try:
            # thrust must be known wherever the fitted timing may move it
            lim = TIMING_LIMIT_S if opts.estimate_timing else 0.0
            known = np.all(np.isfinite(thrust_of(-lim)) & np.isfinite(thrust_of(lim)), axis=1)
            usable = (np.isfinite(z) & known
                      & (np.nan_to_num(z, nan=-1.0) >= opts.min_depth_m))
            refined = refine(fit.theta, z, thrust_of, usable, step, opts.shoot_s,
                             opts.estimate_timing)
        except ValueError as exc:
            notes.append(f"output-error refinement not possible ({exc}): the least-squares "
                         "estimate is reported")
        if refined is not None and not refined.converged:
            notes.append(f"output-error refinement did not converge ({refined.message}): "
                         "the least-squares estimate is reported")
            refined = None
    if refined is not None:
        resid = y - h @ refined.theta
        fit = Fit(theta=refined.theta, stderr=refined.stderr, covariance=refined.covariance,
                  residual_rms=float(np.sqrt(np.mean(resid ** 2))), condition=fit.condition,
                  samples=fit.samples)
    warnings = tuple(excitation_warnings(fit, h) + notes)
    return Identification(fit=fit, warnings=warnings, grid=grid, depth=z, thrust=thrust,
                          row_t=row_t, accel=y, regressors=h, segments=tuple(segments),
                          step=step, window=kern.window, least_squares=ls_fit,
                          output_error=refined)


def excitation_warnings(fit: Fit, h: npt.NDArray[np.float64]) -> list[str]:
    """What is wrong with the trial as an identification experiment (empty: nothing)."""
    out = []
    w, thrust = h[:, 0], h[:, 2]
    if fit.samples < MIN_ROWS:
        out.append(f"too few samples: {fit.samples} rows (want ≥ {MIN_ROWS}, "
                   f"≈ {MIN_ROWS / 5:.0f} s at 5 Hz)")
    if thrust.min() >= 0.0 or thrust.max() <= 0.0:
        out.append("thrust never changes sign: drag and buoyancy cannot be separated "
                   "(add upward and downward thrust steps)")
    if w.max() - w.min() < MIN_SPEED_RANGE:
        out.append(f"speed range too small: ż spans {w.max() - w.min():.2f} m/s "
                   f"(want ≥ {MIN_SPEED_RANGE} m/s to separate α and β)")
    elif w.max() < MIN_REVERSE_SPEED or w.min() > -MIN_REVERSE_SPEED:
        out.append("motion in one direction only: dive and climb")
    if fit.condition > MAX_CONDITION:
        out.append(f"ill-conditioned: condition number {fit.condition:.0f} "
                   f"(> {MAX_CONDITION:.0f})")
    for i in range(3):
        rel = fit.stderr[i] / max(abs(fit.theta[i]), 1e-12)
        if rel > MAX_REL_STDERR:
            out.append(f"{SYMBOLS[i]} poorly determined: standard error {100 * rel:.0f} % "
                       "of its value")
    a, b, g, _ = fit.theta
    sa, sb, sg, _ = 2.0 * fit.stderr
    if a > sa or b > sb or g <= -sg:
        out.append("unphysical result (α, β must be ≤ 0, γ > 0): the log does not fit the "
                   "model (wrong thrust source or sign?)")
    elif a > 0.0 or b > 0.0:
        out.append("a drag term came out positive but within 2σ of zero: not determined by "
                   "this trial (closed-loop holds rarely determine α)")
    return out


def simulate(model: HeaveModel, grid: Vector, thrust: Vector, z0: float, w0: float = 0.0,
             substeps: int = 10) -> Vector:
    """Free-run depth of `model` on the grid's mean thrusts (RK4), from (z0, w0); the surface
    is a hard limit as in the water."""
    z, w = z0, w0
    out = np.empty(grid.size)
    step = float(np.median(np.diff(grid))) if grid.size > 1 else 0.0
    h = step / substeps
    for i in range(grid.size):
        out[i] = z
        f = model.gamma * float(thrust[i]) + model.delta
        for _ in range(substeps):
            z, w = heave_rk4_step(model.alpha, model.beta, z, w, h, f, f, f)
            if z < 0.0:
                z, w = 0.0, max(w, 0.0)
    return out


def feed_online(oi: OnlineIdentifier, trial: Trial,
                curve: ThrusterCurve) -> list[tuple[float, OnlineUpdate]]:
    """Drive the online identifier over a trial as the runtime does: depth samples as they
    come, thrust and an update per command tick; (time, update) of every tick."""
    out = []
    di = 0
    for t, u in zip(trial.cmd_t, trial.cmd_pct, strict=True):
        while di < trial.t.size and trial.t[di] <= t:
            oi.add_depth(float(trial.t[di]), float(trial.depth[di]))
            di += 1
        oi.add_thrust(float(t), curve.thrust(float(u)))
        out.append((float(t), oi.advance(float(t))))
    return out
