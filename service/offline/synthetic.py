"""A simulated identification trial: the sim world's truth plant and depth cell under the
excitation manoeuvre, in-process (tests, docs and rehearsing `fathom identify` without water).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from config.vehicle import HeaveModel, ThrusterCurve
from service.core.excitation import Excitation, ExcitationPlan
from service.offline.trial import Trial
from sim.world import DepthSensor, Disturbance, Plant


@dataclass(frozen=True)
class TrialSetup:
    """The world of a simulated trial (true plant, sensor, command rate)."""

    model: HeaveModel = field(default_factory=HeaveModel)
    curve: ThrusterCurve = field(default_factory=ThrusterCurve)
    plan: ExcitationPlan = field(default_factory=ExcitationPlan)
    z0: float = 3.0
    command_hz: float = 10.0  # the tick rate the commands come at
    depth_hz: float = 5.0  # the thesis's depth rate
    noise_m: float = 0.02
    quantum_m: float = 0.001
    spike_prob: float = 0.005
    dropout_prob: float = 0.02
    disturbance: Disturbance | None = None  # e.g. a buoyancy change mid-run
    seed: int = 0


def simulate_trial(setup: TrialSetup, command: Excitation | None = None) -> Trial:
    """Fly the excitation (or `command`) on the truth plant; the trial as the log would hold it.

    The command follows the *measured* depth (as on the vehicle), so the band guard sees noise.
    """
    rng = np.random.default_rng(setup.seed)
    plant = Plant(setup.model, setup.curve, z0=setup.z0, disturbance=setup.disturbance)
    sensor = DepthSensor(rate_hz=setup.depth_hz, noise_m=setup.noise_m,
                         quantum_m=setup.quantum_m, spike_prob=setup.spike_prob,
                         dropout_prob=setup.dropout_prob)
    gen = command or Excitation(setup.plan)
    dt = 1.0 / setup.command_hz
    t_dep: list[float] = []
    dep: list[float] = []
    t_cmd: list[float] = []
    cmd: list[float] = []
    last: float | None = None
    steps = round(gen.plan.duration_s / dt)
    for k in range(steps):
        t = k * dt
        y = sensor.sample(t, plant, rng)
        if y is not None and np.isfinite(y):
            t_dep.append(t)
            dep.append(y)
            last = y
        u = gen.command(t, last)
        t_cmd.append(t)
        cmd.append(u)
        plant.step(dt, u)
    return Trial(np.array(t_dep), np.array(dep), np.array(t_cmd), np.array(cmd),
                 "simulated trial")
