"""What the configured vehicle can do in heave: terminal speeds, accelerations at rest and the
bang-bang rest-to-rest times, from the model (α β γ δ) and the thruster curve alone.

The reference's limits may be given as a fraction of these (`[reference]` speed_fraction,
accel_fraction), the settings check references against them, and `fathom gains` prints them.
Pure functions, SPEC §1 signs (z positive down, thrust positive pushes down).
"""

from __future__ import annotations

from dataclasses import dataclass

from config.vehicle import HeaveModel, ThrusterCurve, heave_rk4_step

STEP_S = 1e-3  # integration step of the rest-to-rest manoeuvres
MAX_MANOEUVRE_S = 600.0  # a rest-to-rest manoeuvre longer than this is not computed


@dataclass(frozen=True)
class Capability:
    """The vehicle's heave limits, down and up (all magnitudes, ≥ 0)."""

    speed_down: float  # terminal speed under full downward thrust (m/s)
    speed_up: float  # terminal speed under full upward thrust (m/s)
    accel_down: float  # acceleration at rest under full downward thrust (m/s²)
    accel_up: float  # acceleration at rest under full upward thrust (m/s²)
    drag_linear: float  # −α (1/s): drag deceleration at speed s is drag_linear s + drag_quad s²
    drag_quad: float  # −β (1/m)

    def drag(self, speed: float) -> float:
        """Deceleration (m/s², ≥ 0) the drag gives at heave speed `speed` ≥ 0."""
        return self.drag_linear * speed + self.drag_quad * speed * speed


def capability(model: HeaveModel, thrusters: ThrusterCurve) -> Capability:
    """The capability of `model` driven by `thrusters` (buoyancy δ included)."""
    return Capability(
        speed_down=max(model.terminal_speed(thrusters.t_max), 0.0),
        speed_up=max(-model.terminal_speed(thrusters.t_min), 0.0),
        accel_down=max(model.gamma * thrusters.t_max + model.delta, 0.0),
        accel_up=max(-(model.gamma * thrusters.t_min + model.delta), 0.0),
        drag_linear=-model.alpha, drag_quad=-model.beta)


def _coast(model: HeaveModel, thrust: float, w: float, z: float = 0.0
           ) -> list[tuple[float, float]]:
    """(z, w) every STEP_S under constant `thrust` from speed w, until the speed reverses
    sign or stops changing (the list starts with the initial state)."""
    f = model.gamma * thrust + model.delta
    out = [(z, w)]
    for _ in range(int(MAX_MANOEUVRE_S / STEP_S)):
        z_next, w_next = heave_rk4_step(model.alpha, model.beta, z, w, STEP_S, f, f, f)
        if w != 0.0 and (w_next * w <= 0.0 or abs(w_next - w) < 1e-12):
            break
        z, w = z_next, w_next
        out.append((z, w))
    return out


def rest_to_rest_s(model: HeaveModel, thrusters: ThrusterCurve, distance: float,
                   down: bool = True) -> float:
    """Least time to move `distance` m (down, or up) from rest to rest: full thrust toward,
    then full thrust against (bang-bang, the switch found by bisection). inf when the
    thrusters cannot start or stop the motion."""
    if distance <= 0.0:
        return 0.0
    go, stop = (thrusters.t_max, thrusters.t_min) if down else (thrusters.t_min,
                                                                  thrusters.t_max)
    sign = 1.0 if down else -1.0
    if sign * (model.gamma * go + model.delta) <= 0.0 or \
            sign * (model.gamma * stop + model.delta) >= 0.0:
        return float("inf")
    accel = _coast(model, go, 0.0)

    def braking(k: int) -> tuple[float, float]:
        """(distance when stopped, total time) switching after k steps."""
        z, w = accel[k]
        if k == 0:
            return 0.0, 0.0
        tail = _coast(model, stop, w, z)
        return sign * tail[-1][0], (k + len(tail) - 1) * STEP_S

    lo, hi = 0, len(accel) - 1
    if braking(hi)[0] < distance:
        return float("inf")  # not reached within MAX_MANOEUVRE_S of acceleration
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if braking(mid)[0] < distance:
            lo = mid
        else:
            hi = mid
    return braking(hi)[1]
