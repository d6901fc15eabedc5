"""The simulated world: plant physics and limits, sea floor, disturbances, sensors."""

import math

import numpy as np
import pytest

from config.vehicle import HeaveModel, ThrusterCurve, heave_rk4_step
from service.offline import hazards
from sim.faults import FaultedDisturbance, FaultSet, parse_spec
from sim.world import (
    Altimeter,
    AttitudeMotion,
    AttitudeSensor,
    DepthSensor,
    Disturbance,
    Plant,
    SeaFloor,
    tilt_compensate,
)

MODEL, CURVE = HeaveModel(), ThrusterCurve()


def test_plant_reaches_the_terminal_speed_of_full_thrust() -> None:
    plant = Plant(MODEL, CURVE, z0=1.0)
    for _ in range(300):
        plant.step(0.1, 100.0)
    assert math.isclose(plant.w, MODEL.terminal_speed(CURVE.t_max), rel_tol=1e-6)
    assert 0.80 < plant.w < 0.84
    assert plant.thrust == CURVE.t_max


def test_plant_rk4_matches_a_fine_reference_integration() -> None:
    coarse, fine = Plant(MODEL, CURVE, z0=2.0), Plant(MODEL, CURVE, z0=2.0)
    for k in range(200):
        u = 60.0 if (k // 30) % 2 == 0 else -60.0
        coarse.step(0.1, u)
        for _ in range(10):
            fine.step(0.01, u)
    assert abs(coarse.z - fine.z) < 1e-9


def test_positively_buoyant_vehicle_floats_at_the_surface_and_never_goes_above() -> None:
    plant = Plant(MODEL, CURVE, z0=0.5)
    for _ in range(600):
        plant.step(0.1, -50.0)
        assert plant.z >= 0.0
    assert plant.z == 0.0 and plant.w == 0.0


def test_hold_thrust_holds_depth() -> None:
    plant = Plant(MODEL, CURVE, z0=3.0)
    u = CURVE.command(MODEL.hold_thrust())
    for _ in range(100):
        plant.step(0.1, u)
    assert abs(plant.z - 3.0) < 1e-6
    assert 9.0 < u < 11.0  # the thesis: about 10 % holds depth


def test_sea_floor_is_a_hard_limit() -> None:
    plant = Plant(MODEL, CURVE, z0=4.0, floor=SeaFloor(depth=5.0))
    for _ in range(200):
        plant.step(0.1, 100.0)
    assert plant.z == 5.0 and plant.altitude() == 0.0 and plant.floor_contacts > 0


def test_dead_zone_delay_and_lag_shape_the_applied_thrust() -> None:
    plant = Plant(MODEL, CURVE, z0=3.0, dead_zone_pct=8.6)
    plant.step(0.1, 8.0)
    assert plant.thrust == 0.0
    delayed = Plant(MODEL, CURVE, z0=3.0, delay_s=0.35)
    delayed.step(0.3, 50.0)
    assert delayed.thrust == 0.0
    delayed.step(0.1, 50.0)
    assert delayed.thrust == CURVE.thrust(50.0)
    lagged = Plant(MODEL, CURVE, z0=3.0, lag_s=0.5)
    lagged.step(0.5, 50.0)
    assert math.isclose(lagged.thrust, CURVE.thrust(50.0) * (1 - math.exp(-1.0)), rel_tol=1e-3)


def test_disturbances_step_pulse_and_bias() -> None:
    d = Disturbance(step_n=5.0, step_t=10.0, pulse_n=-20.0, pulse_t=20.0, pulse_s=2.0,
                    bias_n=1.0)
    assert d.force_at(0.0) == 1.0
    assert d.force_at(10.0) == 6.0
    assert d.force_at(21.0) == -14.0
    assert d.force_at(22.0) == 6.0


def test_step_floor_is_smooth_and_reaches_each_level() -> None:
    floor = SeaFloor(kind="steps", depth=10.0, steps=((20.0, 8.0), (60.0, 11.0)), smooth_m=10.0,
                     speed_mps=0.5)
    assert floor.depth_at_x(19.0) == 10.0
    assert math.isclose(floor.depth_at_x(25.0), 9.0)
    assert floor.depth_at_x(40.0) == 8.0
    assert floor.depth_at(200.0) == 11.0  # x = 100 m
    xs = np.linspace(0, 100, 2001)
    assert np.max(np.abs(np.diff([floor.depth_at_x(x) for x in xs]))) < 0.03


def test_rough_floor_is_reproducible_from_its_seed() -> None:
    a, b = SeaFloor(kind="rough", roughness_m=0.5, seed=3), SeaFloor(kind="rough",
                                                                     roughness_m=0.5, seed=3)
    depths = [a.depth_at_x(x) for x in range(50)]
    assert depths == [b.depth_at_x(x) for x in range(50)]
    assert max(depths) - min(depths) > 0.3 and all(9.4 <= d <= 10.6 for d in depths)


def test_depth_sensor_rate_noise_and_determinism() -> None:
    def run(seed: int) -> list[float]:
        plant, sensor, rng = Plant(MODEL, CURVE, z0=2.0), DepthSensor(rate_hz=5.0,
                                                                      noise_m=0.05), \
            np.random.default_rng(seed)
        out = []
        for k in range(1000):
            plant.step(0.01, CURVE.command(MODEL.hold_thrust()))
            y = sensor.sample(k * 0.01, plant, rng)
            if y is not None:
                out.append(y)
        return out
    a = run(1)
    assert len(a) == 50
    assert a == run(1) and a != run(2)
    assert 0.03 < float(np.std(a)) < 0.07


def test_depth_sensor_latency_spikes_dropouts_quantisation_nan() -> None:
    plant, rng = Plant(MODEL, CURVE, z0=2.0), np.random.default_rng(0)
    late = DepthSensor(rate_hz=10.0, latency_s=0.25)
    got = [late.sample(k * 0.05, plant, rng) for k in range(10)]
    assert got[:5] == [None] * 5 and got[5] == 2.0  # first sample taken at 0, seen at 0.25
    q = DepthSensor(rate_hz=10.0, quantum_m=0.1)
    plant.z = 2.04
    assert q.sample(0.0, plant, rng) == 2.0
    noisy = DepthSensor(rate_hz=10.0, spike_prob=0.2, spike_m=5.0, dropout_prob=0.2,
                        nan_prob=0.1, outages=((5.0, 10.0),))
    readings = [noisy.sample(k * 0.1, plant, rng) for k in range(200)]
    assert all(r is None for r in readings[50:100])
    assert any(r is not None and abs(r - 2.04) > 4 for r in readings)
    assert any(r is not None and math.isnan(r) for r in readings)
    assert noisy.dropped > 50


def test_altimeter_slant_range_max_range_and_tilt_compensation() -> None:
    floor = SeaFloor(depth=12.0)
    att = AttitudeMotion(roll_amp=0.1, pitch_amp=0.1)
    plant, rng = Plant(MODEL, CURVE, z0=2.0, floor=floor, attitude=att), np.random.default_rng(0)
    alt, imu = Altimeter(rate_hz=10.0), AttitudeSensor(rate_hz=10.0)
    plant.step(1.3, 10.0)
    slant = alt.sample(plant.t, plant, rng)
    rp = imu.sample(plant.t, plant, rng)
    assert slant is not None and rp is not None
    assert slant > plant.altitude()  # type: ignore[operator]
    assert math.isclose(tilt_compensate(slant, *rp), plant.altitude(), rel_tol=1e-9)  # type: ignore[arg-type]
    short = Altimeter(rate_hz=10.0, max_range_m=5.0)
    r = short.sample(plant.t, plant, rng)
    assert r is not None and math.isnan(r)
    assert Altimeter().sample(0.0, Plant(MODEL, CURVE), rng) is None  # no floor, no echo


def test_sensor_announces_its_next_sample_and_delivery() -> None:
    plant, rng = Plant(MODEL, CURVE, z0=1.0), np.random.default_rng(0)
    s = DepthSensor(rate_hz=5.0, latency_s=0.05)
    assert s.next_event_t() is None  # never called: due now
    assert s.sample(0.0, plant, rng) is None  # taken at 0, delivered at 0.05
    assert s.next_event_t() == 0.05
    assert s.sample(0.05, plant, rng) == 1.0
    assert math.isclose(s.next_event_t() or 0.0, 0.2)


def test_flat_and_sloping_floors() -> None:
    assert SeaFloor(depth=7.0).depth_at(100.0) == 7.0
    slope = SeaFloor(kind="slope", depth=10.0, grade=-0.05, speed_mps=0.5)
    assert math.isclose(slope.depth_at(40.0), 9.0)  # x = 20 m, 5 % shallower per metre
    plant = Plant(MODEL, CURVE, z0=2.0, floor=slope)
    plant.step(40.0, CURVE.command(MODEL.hold_thrust()))
    assert math.isclose(plant.altitude() or 0.0, 7.0, abs_tol=1e-6)


def _substeps(plant: Plant, dt: float, rpm: float,
              force: Disturbance | None) -> tuple[float, float]:
    """What the plant's substep loop does for a held command and no lag: one RK4 call per
    0.01 s substep, the force sampled at each substep's start."""
    z, w, t, h = plant.z, plant.w, plant.t, dt / math.ceil(dt / 0.01 - 1e-9)
    m = plant.model
    for i in range(round(dt / h)):
        f = m.gamma * (force.force_at(t + i * h) if force is not None else 0.0) + m.delta \
            + m.gamma * CURVE.thrust(rpm)
        z, w = heave_rk4_step(m.alpha, m.beta, z, w, h, f, f, f)
    return z, w


@pytest.mark.parametrize("force", [
    None, Disturbance(step_n=5.0, step_t=0.0),
    Disturbance(pulse_n=-20.0, pulse_t=0.13, pulse_s=0.05),
    FaultedDisturbance(Disturbance(step_n=5.0, step_t=0.0),
                       FaultSet([parse_spec("buoyancy:-8@0.23+0.05")])),
    hazards._Buoyancy((hazards.Fault("buoyancy", 0.13, 0.15, -8.0),)),
], ids=["none", "steady", "pulse", "sitl-fault", "hazard-push"])
def test_a_held_command_in_one_call_is_the_substep_loop_exactly(force: Disturbance | None,
                                                                ) -> None:
    """The plant's one-call path for a held thrust and a steady force gives bit for bit the
    state of one RK4 call per substep, and a force that changes inside the step — every
    kind of disturbance the plant is given says when (`steady`) — is still sampled per
    substep."""
    if force is not None:
        assert force.steady(0.0, 0.1)
    plant = Plant(MODEL, CURVE, z0=5.0, disturbance=force)
    plant.step(0.1, 30.0)  # the command starts acting
    for rpm in (30.0, 30.0, -45.0):
        want = _substeps(plant, 0.1, rpm, force)
        plant.step(0.1, rpm)
        assert (plant.z, plant.w) == want


def test_a_disturbance_is_steady_between_its_edges_only() -> None:
    pulse = Disturbance(pulse_n=-20.0, pulse_t=50.0, pulse_s=1.0, step_n=5.0, step_t=10.0)
    assert pulse.steady(0.0, 9.9) and pulse.steady(10.0, 49.9) and pulse.steady(51.0, 99.0)
    assert not pulse.steady(9.95, 10.05) and not pulse.steady(50.95, 51.0)
    assert Disturbance().steady(0.0, 1e9)
