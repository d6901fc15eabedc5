"""Kalman observers (SPEC §5): convergence, δ estimate, gating, coasting, health, layouts."""

import math

import numpy as np
import pytest

from config.settings import ObserverSettings
from config.vehicle import HeaveModel, ThrusterCurve
from service.core.observer import HeaveObserver, Observer, continuous_model, discretise

MODEL = HeaveModel()
SETTINGS = ObserverSettings()


def simulate(observer: Observer, seconds: float, *, true_delta: float = MODEL.delta,
             thrust: float = 0.0, noise: float = 0.02, floor: float | None = None,
             seed: int = 1, rate_hz: float = 5.0, z0: float = 2.0) -> tuple[float, float]:
    """Drive a truth plant with constant thrust and feed 5 Hz noisy depth; return (z, w)."""
    rng = np.random.default_rng(seed)
    plant = HeaveModel(delta=true_delta)
    z, w, dt = z0, 0.0, 0.01
    period = round(1.0 / rate_hz / dt)
    for k in range(int(seconds / dt)):
        t = k * dt
        if k % period == 0:
            observer.add_depth(t, z + rng.normal(0, noise), thrust)
            if floor is not None:
                observer.add_altitude(t, floor - z + rng.normal(0, 0.05), thrust)
        w += plant.acceleration(w, thrust) * dt
        z += w * dt
    observer.advance_to(seconds, thrust)
    return z, w


@pytest.mark.parametrize("layout", ["depth", "altitude", "fused"])
def test_discretisation_is_the_exact_zero_order_hold(layout: str) -> None:
    """A = e^(Ac Ts) and B = ∫ e^(Ac s) ds Bc (scipy's expm of the Van Loan block), whose
    first-order form is thesis eq. 6 (A = I + Ac Ts, B = Bc Ts)."""
    from scipy.linalg import expm

    ac, bc = continuous_model(MODEL, layout)  # type: ignore[arg-type]
    for dt in (0.02, 0.1, 0.2, 1.5):
        a, b = discretise(ac, bc, dt)
        n = ac.shape[0]
        block = np.zeros((n + 1, n + 1))
        block[:n, :n], block[:n, n:] = ac * dt, bc * dt
        e = expm(block)
        assert np.allclose(a, e[:n, :n], rtol=0.0, atol=1e-13)
        assert np.allclose(b, e[:n, n:], rtol=0.0, atol=1e-13)
        assert np.allclose(a, np.eye(n) + ac * dt, atol=dt * dt)  # the thesis's, to first order
        assert np.allclose(b, bc * dt, atol=dt * dt)
    # a thrust held over 0.2 s moves the depth by ½ γT Ts² already within the period
    a, b = discretise(*continuous_model(MODEL, "depth"), 0.2)
    assert math.isclose(b[0, 0], MODEL.gamma * 0.2**2 / 2, rel_tol=0.02)


@pytest.mark.parametrize("fusion", [True, False])
def test_tracks_depth_velocity_and_estimates_buoyancy(fusion: bool) -> None:
    obs = Observer(MODEL, ObserverSettings(fusion=fusion))
    thrust = ThrusterCurve().thrust(40.0)
    z, w = simulate(obs, 40.0, true_delta=-0.30, thrust=thrust)
    est = obs.estimate()
    assert est is not None and est.healthy
    assert abs(est.z - z) < 0.03 and abs(est.w - w) < 0.03
    assert abs(est.delta - (-0.30)) < 0.03  # configured −0.0222, truth −0.30


def test_spike_is_gated_and_counted() -> None:
    obs = Observer(MODEL, SETTINGS)
    simulate(obs, 10.0)
    est = obs.estimate()
    assert est is not None
    assert not obs.add_depth(10.2, est.z + 50.0, 0.0)
    after = obs.estimate()
    assert after is not None and abs(after.z - est.z) < 0.05
    assert obs.depth.primary.rejected == 1


def test_nan_is_rejected_and_never_enters_the_state() -> None:
    obs = Observer(MODEL, SETTINGS)
    simulate(obs, 5.0)
    assert not obs.add_depth(5.2, math.nan, 0.0)
    est = obs.estimate()
    assert est is not None and math.isfinite(est.z) and math.isfinite(est.w)


def test_missing_samples_predict_only_then_unhealthy() -> None:
    obs = Observer(MODEL, SETTINGS)
    simulate(obs, 10.0)
    std0 = obs.estimate().z_std  # type: ignore[union-attr]
    obs.advance_to(10.0 + SETTINGS.max_coast_s / 2, 1.0)
    mid = obs.estimate()
    assert mid is not None and mid.healthy and mid.z_std > std0
    obs.advance_to(10.0 + SETTINGS.max_coast_s + 0.5, 1.0)
    assert not obs.estimate().healthy  # type: ignore[union-attr]


def test_covariance_stays_bounded_over_a_long_blackout() -> None:
    obs = Observer(MODEL, SETTINGS)
    simulate(obs, 5.0)
    obs.advance_to(1e5, 0.0)
    p = obs.depth.kf.P
    assert np.all(np.isfinite(p)) and p[0, 0] <= 1e4 * (1 + 1e-9)
    assert np.all(np.linalg.eigvalsh((p + p.T) / 2) > -1e-6)


def test_irregular_and_late_samples() -> None:
    obs = Observer(MODEL, SETTINGS)
    rng = np.random.default_rng(3)
    t = 0.0
    for _ in range(200):
        t += rng.uniform(0.05, 0.6)
        obs.add_depth(t, 3.0, 1.1)
    assert obs.add_depth(t - 0.1, 3.0, 1.1)  # slightly late: used
    assert not obs.add_depth(t - 5.0, 3.0, 1.1)  # far too late: dropped and counted
    assert obs.depth.primary.late_dropped == 1
    est = obs.estimate()
    assert est is not None and abs(est.z - 3.0) < 0.02


def test_persistent_jump_restarts_the_filter_and_says_so() -> None:
    settings = ObserverSettings(max_rejects=5)
    obs = Observer(MODEL, settings)
    simulate(obs, 10.0)
    for k in range(5):
        obs.add_depth(10.2 + 0.2 * k, 8.0, 0.0)
    assert obs.depth.resets == 1
    est = obs.estimate()
    assert est is not None and abs(est.z - 8.0) < 0.1


def test_fused_layout_estimates_altitude_and_floor() -> None:
    obs = Observer(MODEL, ObserverSettings(fusion=True))
    z, _ = simulate(obs, 30.0, floor=12.0)
    est = obs.estimate()
    assert est is not None and est.altitude_healthy and est.floor is not None
    assert est.altitude is not None and abs(est.altitude - (12.0 - z)) < 0.1
    assert abs(est.floor - 12.0) < 0.1
    # the echo sounder's noise does not reach the depth estimate's precision
    assert est.altitude_std is not None and est.altitude_std > est.z_std


def test_altimeter_outlier_is_gated() -> None:
    obs = Observer(MODEL, ObserverSettings(fusion=True))
    simulate(obs, 10.0, floor=12.0)
    assert not obs.add_altitude(10.2, 0.2, 0.0)
    assert obs.altitude_stats.rejected >= 1


def test_thesis_altitude_layout_runs_on_the_altimeter() -> None:
    obs = HeaveObserver(MODEL, SETTINGS, "altitude")
    for k in range(100):
        obs.advance_to(k * 0.2, 0.0)
        obs.update_primary(5.0)
    h, h_dot, _ = obs.state()
    assert abs(h - 5.0) < 0.05 and abs(h_dot) < 0.05 and obs.healthy
    with pytest.raises(ValueError):
        obs.update_altitude(5.0)


def test_process_noise_is_filterpys_continuous_white_noise() -> None:
    """The heave block of Q is filterpy's Q_continuous_white_noise (closed form, 20× faster)."""
    from filterpy.common import Q_continuous_white_noise

    from service.core.observer import process_noise
    s = ObserverSettings()
    for dt in (0.005, 0.1, 0.2, 0.37, 1.0, 3.0):
        for layout in ("depth", "altitude", "fused"):
            q = process_noise(s, layout, dt)
            ref = Q_continuous_white_noise(2, dt, s.process_accel)
            assert np.allclose(q[:2, :2], ref, rtol=0.0, atol=1e-13)
            assert q[2, 2] == s.process_delta * dt


def test_the_filter_is_filterpys_kalman_filter_written_out() -> None:
    """GaussianState's predict and scalar update equal filterpy's KalmanFilter (the
    reference) to 1e-12, and its diagnostics describe its own last update."""
    from filterpy.kalman import KalmanFilter

    from service.core.observer import GaussianState, process_noise
    model, s = HeaveModel(), ObserverSettings()
    ac, bc = continuous_model(model, "fused")
    ours, ref = GaussianState(5), KalmanFilter(dim_x=5, dim_z=1, dim_u=1)
    x0 = np.array([[2.0], [0.1], [0.05], [12.0], [0.0]])
    p0 = np.diag([1e-4, 0.01, 0.0025, 0.04, 0.01])
    ours.x, ours.P, ref.x, ref.P = x0.copy(), p0.copy(), x0.copy(), p0.copy()
    rng = np.random.default_rng(3)
    for k in range(200):
        dt = float(rng.uniform(0.02, 0.3))
        f, b = discretise(ac, bc, dt)
        q = process_noise(s, "fused", dt)
        thrust = float(rng.uniform(-30.0, 30.0))
        ours.predict(f, b, thrust, q)
        ref.predict(u=np.array([[thrust]]), B=b, F=f, Q=q)
        h = np.array([[1.0, 0, 0, 0, 0]]) if k % 2 else np.array([[-1.0, 0, 0, 1.0, 0]])
        y = float((h @ ref.x)[0, 0]) + float(rng.normal(0.0, 0.05))
        r = s.depth_noise_m**2 if k % 2 else s.altitude_noise_m**2
        innovation = y - float((h @ ours.x)[0, 0])
        ours.update_scalar(innovation, float((h @ ours.P @ h.T)[0, 0]) + r, h)
        ref.update(np.array([[y]]), R=np.array([[r]]), H=h)
        assert np.allclose(ours.x, ref.x, rtol=0.0, atol=1e-12)
        assert np.allclose(ours.P, ref.P, rtol=1e-9, atol=1e-12)
        assert abs(ours.mahalanobis - ref.mahalanobis) < 1e-9


def test_a_late_depth_sample_is_fused_as_of_its_own_time() -> None:
    """A depth cell 0.2 s late (the autopilot's filter and link): told the latency, the
    observer fuses each sample as of when it was taken, and a 1 m step at 90 % of the
    capability overshoots as little as with a prompt sensor — judged from the world's
    truth; not told, the late readings read as a vehicle behind where it is."""
    from dataclasses import replace

    from config.settings import ReferenceSettings, Settings
    from service.offline import closed_loop, metrics
    from sim.scenarios import Scenario
    from sim.world import DepthSensor

    base = Settings()
    fast = replace(base, reference=ReferenceSettings(speed_fraction=0.9, accel_fraction=0.9,
                                                     smoothing_s=0.3))

    def overshoot(latency: float, told: float) -> float:
        s = replace(fast, observer=replace(fast.observer, depth_latency_s=told))
        sc = Scenario("late", duration_s=20.0, z0=2.0, points=((0.0, 2.0), (10.0, 3.0)),
                      depth_sensor=DepthSensor(rate_hz=5.0, latency_s=latency))
        run = closed_loop.run(sc, "precise", s)
        step = metrics.steps(run)[-1]
        return 100.0 * metrics.overshoot(run, step)

    prompt, late, told = overshoot(0.0, 0.0), overshoot(0.2, 0.0), overshoot(0.2, 0.2)
    assert late > 2.0 * prompt + 1.0  # the lag costs overshoot
    assert told <= prompt + 1.0 < late  # compensated, nearly gone (0.9 % against 0.5 %)


def test_a_transition_without_the_heave_structure_is_refused() -> None:
    """The float predict multiplies only F's heave-structure entries: a dense F is an error,
    not a silently wrong filter."""
    from service.core.observer import Transition, process_noise

    f, b = discretise(*continuous_model(MODEL, "fused"), 0.1)
    q = process_noise(SETTINGS, "fused", 0.1)
    Transition.of(f, b / b[1, 0], q)  # the observer's own: accepted
    dense = f.copy()
    dense[2, 0] = 0.5
    with pytest.raises(ValueError, match="structure"):
        Transition.of(dense, b / b[1, 0], q)
