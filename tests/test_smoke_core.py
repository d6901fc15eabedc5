"""Closed-loop smoke test of the core on the nominal model (full suite: test_closed_loop*)."""

from config.settings import Settings
from config.types import Measurement, Mode, Setpoint
from config.vehicle import HeaveModel
from service.core.tick import ControlCore, TickInputs


def test_precise_controller_tracks_filtered_1m_step_within_2cm() -> None:
    core = ControlCore(Settings())
    core.set_mode(0.0, Mode.DEPTH_PRECISE)
    plant = HeaveModel()
    z, w, thrust, dt = 0.5, 0.0, 0.0, 0.01
    worst = 0.0
    for k in range(int(80 / dt)):
        t = k * dt
        if k % 10 == 0:
            out = core.tick(TickInputs(t, (Measurement(t, "depth", z),)))
            thrust = out.command.thrust_n
            if k == 500:
                assert core.engage(t) is None
            if k == 3000:
                assert core.set_setpoint(t, Setpoint("depth", 1.5)) is None
            if k > 3000 and out.record.reference is not None:
                worst = max(worst, abs(z - out.record.reference.r))
        a = plant.acceleration(w, thrust)
        w += a * dt
        z += w * dt
    assert worst < 0.02
    assert abs(z - 1.5) < 0.01
