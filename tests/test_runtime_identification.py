"""Online identification inside the runtime (in-process, links replaced by recorders): the
tick hook feeds the RLS, drift reaches the operator as STATUSTEXT, estimates are in status,
and the controllers change only with adapt_controller, within bounds."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from config.load import load, with_overrides
from protocol.mavlink.frames import LinkStats, new_mavlink
from protocol.mavlink.messages import depth_to_pressure
from protocol.mavlink.sinks import rpm_from_rc_override
from service.runtime.app import Runtime
from service.runtime.identification import Identification
from sim.world import DepthSensor, Plant

SURFACE = 1013.25


@dataclass
class FakeLink:
    """What the runtime uses of a `Link`."""

    mav: Any = field(default_factory=lambda: new_mavlink(1, 191))
    sent: list[Any] = field(default_factory=list)
    connected: bool = True
    stats: LinkStats = field(default_factory=LinkStats)
    on_sent: Any = None

    def send(self, msg: Any) -> None:
        msg.pack(self.mav)
        self.sent.append(msg)

    def send_as(self, msg: Any, source_system: int, source_component: int) -> None:
        self.sent.append(msg)


def fly(tmp: Path, extra: dict[str, object], seconds: float = 420.0,
        weight_at: float = 240.0) -> tuple[Runtime, list[str], Plant]:
    """Depth steps every 15 s on the shipped Medusa; +3 N of weight at `weight_at`."""
    settings = with_overrides(load(), {"service.state_dir": str(tmp), "telemetry.enabled": False,
                                       "recorder.enabled": False,
                                       "identification.enabled": True, **extra})
    rt = Runtime(settings)
    t = 100.0
    rt.now = lambda: t  # type: ignore[method-assign]
    ap, gcs = FakeLink(), FakeLink()
    rt.autopilot, rt.gcs = ap, gcs  # type: ignore[assignment]
    rt.calibration.set(SURFACE, "test")
    rt.install(Identification())  # as `start` does, without the links
    apmav = new_mavlink(1, 1)
    plant = Plant(settings.vehicle.model, settings.vehicle.thrusters, z0=2.0)
    sensor = DepthSensor(rate_hz=5.0, noise_m=0.03, quantum_m=0.005)
    rng = np.random.default_rng(2)
    u = 0.0
    targets = (2.0, 4.0, 3.0, 6.0, 2.5, 5.0, 3.5)

    def feed(msg: Any) -> None:
        msg.pack(apmav)
        rt.dispatch.on_autopilot(msg)

    for k in range(round(seconds * 10)):
        plant.step(0.1, u)
        t += 0.1
        if abs(plant.t - weight_at) < 0.05:
            plant.model = replace(plant.model, delta=plant.model.delta
                                  + plant.model.gamma * 3.0)
        boot = int(plant.t * 1000)
        if k % 10 == 0:
            feed(apmav.heartbeat_encode(12, 3, 81 | 128, 19, 4))
        z = sensor.sample(plant.t, plant, rng)
        if z is not None:
            feed(apmav.scaled_pressure2_encode(
                boot, depth_to_pressure(z, SURFACE, 1025.0, 9.80665), 0.0, 1500))
        if k == 20:
            assert rt.port.engage() is None
        if k > 20 and k % 150 == 0:
            assert rt.port.set_target("depth", targets[(k // 150) % len(targets)]) is None
        before = len(ap.sent)
        rt.tick_once(t, 0.0)
        for msg in ap.sent[before:]:
            if msg.get_type() == "RC_CHANNELS_OVERRIDE":
                v = rpm_from_rc_override(msg, 3, 1500, 400)
                u = 0.0 if msg.chan3_raw == 0 or v is None else v
    texts = [m.text for m in gcs.sent if m.get_type() == "STATUSTEXT"]
    return rt, texts, plant


def test_runtime_reports_drift_once_and_leaves_the_controller_alone(tmp_path: Path) -> None:
    rt, texts, _ = fly(tmp_path, {})
    drift = [s for s in texts if s.startswith("model drift")]
    assert len(drift) == 1 and "delta" in drift[0], texts
    status = rt.status()["identification"]
    assert isinstance(status, dict) and status["drifting"] is True
    assert status["delta"]["confident"] is True  # type: ignore[index]
    assert rt.core.settings.vehicle.model == load().vehicle.model  # untouched
    assert not any(s.startswith("adapted") for s in texts)


def test_runtime_adapts_within_bounds_only_when_configured(tmp_path: Path) -> None:
    rt, texts, _ = fly(tmp_path, {"identification.adapt_controller": True,
                                  "identification.adapt_delta": 0.02,
                                  "identification.adapt_period_s": 20.0})
    assert any(s.startswith("adapted") for s in texts), texts
    base = load().vehicle.model
    model = rt.core.settings.vehicle.model
    assert model != base
    assert abs(model.delta - base.delta) <= 0.02 + 1e-12
    for name in ("alpha", "beta", "gamma"):
        assert abs(getattr(model, name) - getattr(base, name)) <= 0.3 * abs(getattr(base, name))
    assert rt.core.engaged  # the hand-over is bumpless, no failsafe
