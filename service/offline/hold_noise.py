"""What a depth hold passes from the depth sensor's noise to the thrusters, predicted from the
configured law and observer (`fathom gains`): command σ per depth σ, designed, not discovered.

The loop is linearised at the hold (drag β ż|ż| vanishes at rest) and run period by period
at the tick rate: the plant under a zero-order-hold thrust, the observer's own discretisation
and its steady-state Kalman gain (the core's filter, depth layout, iterated to convergence at
the sensor rate), and the law of the configured controller with its integral. Over one
sensor period the tick maps are multiplied into one linear map X⁺ = A X + G v (v the sample's
noise), whose stationary covariance (discrete Lyapunov) gives the truth's depth σ and the
thrust σ at every tick; the thrust σ becomes % rpm through the thruster curve's slope at the
hold. The trade against hold accuracy is the observer's `process_accel`: a lower one passes
less noise but sees an unmodelled force later — `force_peak_m` is the largest depth error a
step force of FORCE_N gives in the same linear loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import control
import numpy as np
import numpy.typing as npt

from config.settings import PreciseGains, Settings, SimpleGains
from service.core.observer import HeaveObserver

Matrix = npt.NDArray[np.float64]
FORCE_N = 5.0  # the step force of `force_peak_m` (the thesis's step disturbance)
FORCE_S = 60.0  # how long the step force is followed
CONVERGE_SAMPLES = 400  # filter samples to reach the steady-state gain


@dataclass(frozen=True)
class HoldNoise:
    """Predicted noise of a depth hold under white depth noise."""

    depth_noise_m: float  # the sensor's σ assumed (observer.depth_noise_m)
    sample_hz: float
    depth_std_m: float  # the truth's σ around the target
    command_std_n: float  # thrust σ
    command_std_pct: float  # thruster command σ (% rpm) at the hold
    force_peak_m: float  # largest depth error after a FORCE_N step force


def _steady_gain(settings: Settings, sample_s: float, tick_s: float) -> tuple[
        Matrix, HeaveObserver]:
    """The observer's steady-state Kalman gain K (3×1) for samples every `sample_s`,
    predicted every `tick_s` in between — the core's filter itself, fed its own estimate."""
    obs = HeaveObserver(settings.vehicle.model, replace(settings.observer, fusion=False),
                        "depth", drag_input=False)
    obs.update_primary(0.0)
    ticks = max(1, round(sample_s / tick_s))
    for _ in range(CONVERGE_SAMPLES):
        for _ in range(ticks):
            obs.predict(sample_s / ticks, 0.0)
        obs.update_primary(float(obs.kf.x[0, 0]))
    return obs.kf.K.copy(), obs


def _law_row(settings: Settings, controller: str) -> tuple[Matrix, float, float]:
    """(row c, ki, leak) with thrust T = c · [ẑ, ŵ, δ̂, I] about the hold (target 0) and the
    integral's rate ki·(0 − ẑ)·(sign) − leak·I, in the controller's own units."""
    m = settings.vehicle.model
    g = settings.gains(controller)
    if isinstance(g, SimpleGains):  # T = −(kp z + I + kd w) − δ̂/γ (if used)
        ff = -1.0 / m.gamma if g.use_delta_estimate else 0.0
        return np.array([-g.kp, -g.kd, ff, -1.0]), g.ki, 0.0
    assert isinstance(g, PreciseGains)
    d = 1.0 if g.use_delta_estimate else 0.0  # a = −kp z − kd w + I − α w − δ̂;  T = a/γ
    leak = g.integral_leak if g.use_delta_estimate else 0.0
    row = np.array([-g.kp, -g.kd - m.alpha, -d, 1.0]) / m.gamma
    return row, -g.ki, leak


def _period_map(settings: Settings, controller: str, k: Matrix, obs: HeaveObserver,
                sample_s: float, tick_s: float
                ) -> tuple[Matrix, Matrix, Matrix, list[tuple[Matrix, float]]]:
    """One sensor period of the linear loop: X = [z, w, ẑ, ŵ, δ̂, I] → A X + G v + D d (v the
    sample's noise, d a step force's acceleration), and each tick's thrust as
    T_j = C_j X + c_j v."""
    ticks = max(1, round(sample_s / tick_s))
    f, b, b_acc, _q = obs.period(sample_s / ticks)  # the observer's own discretisation
    row, ki, leak = _law_row(settings, controller)
    n, dt = 6, sample_s / ticks
    t_row = np.zeros((1, n))
    t_row[0, 2:6] = row
    move = np.eye(n)  # one tick after the thrust is set: plant, observer predict, integral
    move[:2, :2] = f[:2, :2]  # the plant is the same heave model (z, ż; δ is its own)
    move[2:5, 2:5] = f
    move[:2, :] += b[:2, :] @ t_row
    move[2:5, :] += b @ t_row
    move[5, 2] += ki * dt
    move[5, 5] -= leak * dt
    update = np.eye(n)  # the sample: x̂ += K (z + v − ẑ)
    update[2:5, 0] += k[:, 0]
    update[2:5, 2] -= k[:, 0]
    g_update = np.zeros((n, 1))
    g_update[2:5, 0] = k[:, 0]
    d_tick = np.zeros((n, 1))
    d_tick[:2, :] = b_acc[:2, :]
    a_tot, g_tot, d_tot = update, g_update, np.zeros((n, 1))
    thrust: list[tuple[Matrix, float]] = []
    for j in range(ticks):
        thrust.append((t_row @ a_tot, float((t_row @ g_tot)[0, 0])))
        a_tot, g_tot, d_tot = move @ a_tot, move @ g_tot, move @ d_tot + d_tick
        if j == ticks - 1:
            break
    return a_tot, g_tot, d_tot, thrust


def hold_noise(settings: Settings, controller: str = "precise") -> HoldNoise:
    """The predicted noise of a depth hold with `controller` (simple or precise; altitude is
    the precise law mirrored, the same noise) at the configured sensor rate and noise."""
    if controller == "altitude":
        controller = "precise"
    sample_s = 1.0 / settings.mavlink.sensor_rate_hz
    tick_s = min(1.0 / settings.mavlink.tick_hz, sample_s)
    sigma = settings.observer.depth_noise_m
    k, obs = _steady_gain(settings, sample_s, tick_s)
    a, g, d, thrust = _period_map(settings, controller, k, obs, sample_s, tick_s)
    cov = control.dlyap(a, g @ g.T * sigma * sigma)
    var_t = [float((c @ cov @ c.T)[0, 0]) + cv * cv * sigma * sigma for c, cv in thrust]
    cmd_std = math.sqrt(max(sum(var_t) / len(var_t), 0.0))
    thr = settings.vehicle.thrusters
    hold = settings.vehicle.model.hold_thrust()
    eps = max(0.05 * abs(hold), 0.05)
    slope = (thr.command(hold + eps) - thr.command(hold - eps)) / (2.0 * eps)  # % per N
    x, peak = np.zeros((6, 1)), 0.0
    for _ in range(int(FORCE_S / sample_s)):
        x = a @ x + d * (FORCE_N * settings.vehicle.model.gamma)
        peak = max(peak, abs(float(x[0, 0])))
    return HoldNoise(sigma, settings.mavlink.sensor_rate_hz,
                     math.sqrt(max(float(cov[0, 0]), 0.0)), cmd_std, cmd_std * abs(slope), peak)
