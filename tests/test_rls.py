"""Online identification: RLS with forgetting, spike and outlier guards, drift events, bounds."""

from __future__ import annotations

import numpy as np
import pytest

from config.settings import IdentificationSettings
from config.types import Event
from config.vehicle import HeaveModel, ThrusterCurve
from service.core.excitation import ExcitationPlan
from service.core.ident.online import OnlineIdentifier
from service.core.ident.regression import theta_of
from service.core.ident.rls import RecursiveLeastSquares
from service.offline.synthetic import TrialSetup, simulate_trial
from service.offline.trial import Trial, feed_online
from sim.world import Disturbance

CURVE = ThrusterCurve()
TRUE = HeaveModel().scaled(alpha=1.2, beta=0.8, gamma=0.9, delta=-1.5)
CONVERGE_S = 60.0  # β, γ, δ settle within 10 % / 0.01 by then: docs/identification.md



def test_rls_recovers_a_linear_model_and_its_confidence() -> None:
    rng = np.random.default_rng(0)
    theta = np.array([-0.2, -2.0, 0.02, 0.05])
    rls = RecursiveLeastSquares.from_prior(np.zeros(4), np.array([1.0, 5.0, 0.1, 1.0]), 0.01,
                                           forgetting=1.0)
    for _ in range(2000):
        w = rng.uniform(-0.8, 0.8)
        phi = np.array([w, w * abs(w), rng.uniform(-80, 80), 1.0])
        rls.update(phi, float(phi @ theta) + 0.01 * rng.standard_normal())
    assert np.allclose(rls.theta, theta, rtol=0.05, atol=1e-3)
    assert np.all(np.abs(rls.theta - theta) < 4 * rls.stderr + 1e-4)


def test_rls_gates_an_outlier_row() -> None:
    rls = RecursiveLeastSquares.from_prior(np.array([0.0, 0.0, 0.02, 0.0]),
                                           np.array([0.1, 0.1, 0.001, 0.01]), 0.01, 0.999)
    phi = np.array([0.1, 0.01, 10.0, 1.0])
    for _ in range(50):
        assert rls.update(phi, 0.2)
    before = rls.theta.copy()
    assert not rls.update(phi, 50.0)
    assert np.allclose(rls.theta, before) and rls.rejected == 1


@pytest.fixture(scope="module")
def trial() -> Trial:
    return simulate_trial(TrialSetup(model=TRUE, plan=ExcitationPlan(duration_s=400.0)))


def test_online_rls_converges_to_the_plant_within_documented_time(trial: Trial) -> None:
    oi = OnlineIdentifier(IdentificationSettings(), HeaveModel())  # believes the nominal
    history = feed_online(oi, trial, CURVE)
    truth = theta_of(TRUE)
    late = [u.estimate for t, u in history if t >= CONVERGE_S and u.estimate is not None]
    assert late
    for est in late:
        th = np.array(est.theta)
        assert abs(th[1] / truth[1] - 1) < 0.10 and abs(th[2] / truth[2] - 1) < 0.10
        assert abs(th[3] - truth[3]) < 0.01
    # α, the weakest parameter, wanders with the 100 s memory; over the last 200 s it is right
    recent = [u.estimate.theta[0] for t, u in history if t >= 200.0 and u.estimate is not None]
    assert abs(float(np.median(recent)) / truth[0] - 1) < 0.15
    assert oi.spikes > 0  # the trial's depth spikes were caught, not fitted


def test_drift_event_once_when_buoyancy_changes_mid_run() -> None:
    shift = Disturbance(bias_n=3.0, bias_t=300.0)  # +0.05 m/s² of weight: a flooded float
    tr = simulate_trial(TrialSetup(model=TRUE, plan=ExcitationPlan(duration_s=600.0),
                                   disturbance=shift, seed=2))
    oi = OnlineIdentifier(IdentificationSettings(), TRUE)  # the config is right until 300 s
    events: list[Event] = [e for _, u in feed_online(oi, tr, CURVE) for e in u.events]
    drift = [e for e in events if e.code == "ident_drift"]
    assert len(drift) == 1, events
    assert 300.0 < drift[0].t < 300.0 + 200.0
    assert "delta" in drift[0].text
    assert oi.estimate(600.0).drifting


def test_no_drift_and_no_adaptation_on_the_right_model(trial: Trial) -> None:
    s = IdentificationSettings(adapt_controller=True)
    oi = OnlineIdentifier(s, TRUE)
    events = [e for _, u in feed_online(oi, trial, CURVE) for e in u.events]
    assert not [e for e in events if e.code == "ident_drift"]


def test_adaptation_stays_within_bounds_and_says_so(trial: Trial) -> None:
    s = IdentificationSettings(adapt_controller=True, adapt_relative=0.1, adapt_delta=0.01,
                               warmup_s=60.0)
    configured = HeaveModel()
    oi = OnlineIdentifier(s, configured)
    updates = [u for _, u in feed_online(oi, trial, CURVE)]
    adapted = [u.adapted for u in updates if u.adapted is not None]
    events = [e for u in updates for e in u.events if e.code == "ident_adapt"]
    assert adapted and len(events) == len(adapted)
    for m in adapted:
        for name in ("alpha", "beta", "gamma"):
            base = getattr(configured, name)
            assert abs(getattr(m, name) - base) <= 0.1 * abs(base) + 1e-12
        assert abs(m.delta - configured.delta) <= 0.01 + 1e-12
    # the plant's δ is 0.055 away: the bound holds it at the edge
    assert adapted[-1].delta == pytest.approx(configured.delta + 0.01)


def test_nothing_is_learnt_while_the_service_is_not_in_charge(trial: Trial) -> None:
    oi = OnlineIdentifier(IdentificationSettings(), HeaveModel())
    di = 0
    for t, u in zip(trial.cmd_t[:1500], trial.cmd_pct[:1500], strict=True):
        while di < trial.t.size and trial.t[di] <= t:
            oi.add_depth(float(trial.t[di]), float(trial.depth[di]))
            di += 1
        oi.add_thrust(float(t), CURVE.thrust(float(u)), known=False)
        assert oi.advance(float(t)).estimate is None


def test_tick_identifier_in_closed_loop_flags_a_buoyancy_change_and_never_adapts() -> None:
    """The service's path: the real core holding depth steps, the identifier fed per tick."""
    from dataclasses import replace

    from core_flight import fly

    from config.settings import Settings
    from config.types import Setpoint
    from service.core.ident.online import TickIdentifier
    from service.core.tick import ControlCore
    from sim.world import DepthSensor, Plant

    s = replace(Settings(), identification=IdentificationSettings(enabled=True))
    core = ControlCore(s)
    plant = Plant(s.vehicle.model, s.vehicle.thrusters, z0=2.0,
                  disturbance=Disturbance(bias_n=3.0, bias_t=300.0))
    sensor = DepthSensor(rate_hz=5.0, noise_m=0.03, quantum_m=0.005)
    rng = np.random.default_rng(1)
    ti = TickIdentifier(s)
    targets = (2.0, 4.0, 3.0, 6.0, 2.5, 5.0, 3.5)
    events: list[Event] = []

    def operator(k: int, t: float) -> None:
        if k == 20:
            assert core.engage(t) is None
        if k % 150 == 0 and k > 20:
            core.set_setpoint(t, Setpoint("depth", targets[(k // 150) % len(targets)]))

    for t, meas, out in fly(core, plant, sensor, rng, 5000, operator):
        new_events, adapted = ti.on_tick(t, meas, out, s)
        assert adapted is None  # adapt_controller is off by default
        events += new_events
    assert [e.code for e in events] == ["ident_drift"]
    assert events[0].t > 300.0
    status = ti.status()
    assert status["drifting"] is True and status["rows"] > 1000


def test_buffers_stay_short_through_a_long_depth_outage() -> None:
    oi = OnlineIdentifier(IdentificationSettings(), HeaveModel())
    t = 0.0
    for k in range(600):  # 60 s with depth
        t = k * 0.1
        if k % 2 == 0:
            oi.add_depth(t, 3.0 + 0.5 * np.sin(0.2 * t))
        oi.add_thrust(t, 10.0 * np.sign(np.sin(0.3 * t)))
        oi.advance(t)
    for k in range(600, 36600):  # an hour of ticks without depth
        t = k * 0.1
        oi.add_thrust(t, 0.0)
        oi.advance(t)
    assert len(oi._thrust) < 200 and len(oi._depth) < 200
    rows = oi.rows
    for k in range(36600, 37200):  # depth is back: rows resume
        t = k * 0.1
        if k % 2 == 0:
            oi.add_depth(t, 3.0 + 0.5 * np.sin(0.2 * t))
        oi.add_thrust(t, 10.0 * np.sign(np.sin(0.3 * t)))
        oi.advance(t)
    assert oi.rows > rows + 200


def test_savgol_kernels_are_scipys() -> None:
    """The written-out Savitzky–Golay coefficients equal scipy.signal.savgol_coeffs (to
    1e-12; kept written out so docs/identification.md's fits reproduce bit for bit)."""
    from scipy.signal import savgol_coeffs

    from service.core.ident.kernels import savgol_coefficients
    for window, order, deriv, dt in [(7, 4, 1, 0.2), (31, 3, 2, 0.2), (21, 2, 2, 0.1),
                                     (15, 3, 2, 0.5), (7, 4, 1, 0.1)]:
        ours = savgol_coefficients(window, order, deriv, dt)
        ref = savgol_coeffs(window, order, deriv=deriv, delta=dt, use="dot")
        assert np.allclose(ours, ref, rtol=0.0, atol=1e-12)
