"""One in-process flight of the real core against the simulated plant, for tests that need a
tick-by-tick loop of their own (a tick log to replay, an identifier fed per tick): the depth
sensor sampled at each 10 Hz tick, the operator's requests, the tick, then the plant driven
by the command (neutral while released)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from config.types import Measurement
from service.core.tick import ControlCore, TickInputs, TickOutput
from sim.world import DepthSensor, Plant

DT_S = 0.1  # the shipped tick period


def fly(core: ControlCore, plant: Plant, sensor: DepthSensor, rng: np.random.Generator,
        ticks: int, before_tick: Callable[[int, float], None]
        ) -> Iterator[tuple[float, tuple[Measurement, ...], TickOutput]]:
    """Tick `ticks` times; yields (t, the tick's measurements, its output) after each tick
    and before the plant moves. `before_tick(k, t)` makes the operator's requests."""
    for k in range(ticks):
        t = k * DT_S
        y = sensor.sample(t, plant, rng)
        meas = (Measurement(t, "depth", y),) if y is not None else ()
        before_tick(k, t)
        out = core.tick(TickInputs(t, meas))
        yield t, meas, out
        plant.step(DT_S, out.command.rpm_pct if out.command.active else 0.0)
