"""A fleet in formation in one process: each vehicle's real `ControlCore` against its own
simulated world, the formation states carried by a simulated radio (rate, loss, delay).

The leader flies a profile of depth setpoints; each follower is in formation mode behind the
vehicle before it (a chain: 1 follows 0, 2 follows 1) or behind the leader (`star`). No
sockets, no clock: the benchmark of docs/formation.md and the tests run it. The offset errors
are judged on the plants' true depths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from config.settings import Settings
from config.types import Measurement, Mode, Setpoint
from service.core.formation import LeaderState, Schedule
from service.core.tick import ControlCore, TickInputs
from service.offline.closed_loop import advance_world
from sim.world import Altimeter, DepthSensor, Plant, SeaFloor


@dataclass(frozen=True)
class Radio:
    """The formation link: messages at `rate_hz`, each lost with `loss`, late by `delay_s`."""

    rate_hz: float = 1.0
    loss: float = 0.2
    delay_s: float = 0.2
    on_change: bool = True  # also at once when a plan's target changes


@dataclass(frozen=True)
class FleetSpec:
    """What to fly."""

    points: tuple[tuple[float, float], ...]  # the leader's (t, depth) setpoints
    offsets: tuple[float, ...] = (1.0, 1.0)  # each follower's offset from its leader (m)
    duration_s: float = 150.0
    radio: Radio = field(default_factory=Radio)
    prediction: bool = True
    leader_fraction: float = 0.9  # the leader's reference limits, of the followers'
    star: bool = False  # every follower behind the leader (else a chain)
    engage_s: float = 5.0  # the fleet engages here (the observers have settled)
    seed: int = 1
    settings: Settings = field(default_factory=Settings)
    floors: tuple[float, ...] = ()  # each vehicle's flat floor depth: altitude formation


@dataclass
class FleetRun:
    """The true depths per tick and the offset errors of each follower from its leader."""

    t: np.ndarray
    depth: np.ndarray  # (ticks, vehicles)
    errors: np.ndarray  # (ticks, followers): true follower − (true leader + offset), in the
    #                     formation's frame (altitudes over each one's floor with `floors`)
    reference: np.ndarray  # (ticks, vehicles): each core's reference r
    events: list[list[str]]

    def rms_max(self, after_s: float) -> tuple[float, float]:
        """RMS and largest |offset error| over every follower from `after_s` on."""
        e = self.errors[self.t >= after_s]
        return float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e)))


def fleet_settings(spec: FleetSpec) -> list[Settings]:
    """Each vehicle's settings: names v0…, the leader's slower reference, the formation."""
    base = spec.settings
    names = tuple(f"v{k}" for k in range(len(spec.offsets) + 1))
    out = []
    for k, name in enumerate(names):
        ref = base.reference
        if k == 0:
            ref = replace(ref, max_speed_mps=spec.leader_fraction * ref.max_speed_mps,
                          max_accel_mps2=spec.leader_fraction * ref.max_accel_mps2)
        form = replace(base.formation, enabled=True, fleet=names,
                       leader=0 if k == 0 else (1 if spec.star else k),
                       offset_m=spec.offsets[k - 1] if k else 0.0,
                       prediction=spec.prediction,
                       frame="altitude" if spec.floors else "depth")
        out.append(replace(base, vehicle=replace(base.vehicle, name=name), reference=ref,
                           formation=form))
    return out


def fly(spec: FleetSpec) -> FleetRun:
    """Fly the fleet; deterministic for a given seed."""
    rng = np.random.default_rng(spec.seed)
    settings = fleet_settings(spec)
    n = len(settings)
    s0 = spec.settings
    z0 = spec.points[0][1]
    depth0 = [z0 + sum(spec.offsets[:k]) if not spec.star else z0 + (spec.offsets[k - 1]
                                                                     if k else 0.0)
              for k in range(n)]
    if spec.floors:  # altitude offsets: start each follower where its offset puts it
        depth0 = [spec.floors[k] - (spec.floors[0] - z0) - sum(spec.offsets[:k])
                  for k in range(n)]
    plants = [Plant(s0.vehicle.model, s0.vehicle.thrusters, z0=z,
                    floor=SeaFloor(depth=spec.floors[k]) if spec.floors else None)
              for k, z in enumerate(depth0)]
    sensors = [DepthSensor() for _ in range(n)]
    sounders = [Altimeter(rate_hz=5.0) if spec.floors else None for _ in range(n)]
    cores = [ControlCore(s) for s in settings]
    for k, core in enumerate(cores):
        core.set_mode(0.0, Mode.DEPTH_PRECISE if k == 0 else Mode.FORMATION)
    cores[0].set_setpoint(0.0, Setpoint("depth", z0))
    dt = 1.0 / s0.mavlink.tick_hz
    schedules = [Schedule(1.0 / spec.radio.rate_hz, spec.radio.on_change) for _ in range(n)]
    in_flight: list[list[tuple[float, LeaderState]]] = [[] for _ in range(n)]
    newest: list[LeaderState | None] = [None] * n
    seq = [0] * n
    rpm = [0.0] * n
    points = list(spec.points)
    ticks = math.floor(spec.duration_s / dt + 1e-9) + 1
    t_out = np.zeros(ticks)
    z_out = np.zeros((ticks, n))
    r_out = np.full((ticks, n), math.nan)
    events: list[list[str]] = [[] for _ in range(n)]
    leader_of = [0 if spec.star else k - 1 for k in range(n)]
    for i in range(ticks):
        now = i * dt
        while points and points[0][0] <= now + 1e-9:
            cores[0].set_setpoint(now, Setpoint("depth", points.pop(0)[1]))
        for k, core in enumerate(cores):
            pending: list[Measurement] = []
            sounder = sounders[k]
            clocked = [sensors[k]] if sounder is None else [sensors[k], sounder]
            for te in advance_world(plants[k], clocked, now, rpm[k]):
                y = sensors[k].sample(te, plants[k], rng)
                if y is not None:
                    pending.append(Measurement(te, "depth", y, math.isfinite(y)))
                h = sounder.sample(te, plants[k], rng) if sounder is not None else None
                if h is not None:
                    pending.append(Measurement(te, "altitude", h, math.isfinite(h)))
            if k and in_flight[k]:
                due = [m for t, m in in_flight[k] if t <= now + 1e-9]
                in_flight[k] = [(t, m) for t, m in in_flight[k] if t > now + 1e-9]
                if due:
                    newest[k] = due[-1]
            if now >= spec.engage_s - 1e-9 and not core.engaged and not core.latched:
                core.engage(now)
            out = core.tick(TickInputs(now, tuple(pending), leader=newest[k] if k else None))
            events[k].extend(e.text for e in out.events)
            if out.record.reference is not None:
                r_out[i, k] = out.record.reference.r
            rpm[k] = out.command.rpm_pct if out.command.active else 0.0
            if schedules[k].now_due(now, core.plan_target()):  # its state on the radio
                pub = core.published(out.record.estimate)
                for f in range(1, n):
                    if leader_of[f] == k and rng.random() >= spec.radio.loss:
                        arrives = now + spec.radio.delay_s
                        msg = pub.heard(f"v{k}", seq[k], arrives, spec.radio.delay_s)
                        in_flight[f].append((arrives, msg))
                seq[k] += 1
        t_out[i] = now
        z_out[i] = [p.z for p in plants]
    regulated = z_out if not spec.floors else np.asarray(spec.floors)[None, :] - z_out
    err = np.stack([regulated[:, f] - regulated[:, leader_of[f]] - spec.offsets[f - 1]
                    for f in range(1, n)], axis=1)
    return FleetRun(t_out, z_out, err, r_out, events)
