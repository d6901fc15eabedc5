"""The in-process closed loop: Fathom's real `ControlCore` against the simulated world.

The core is engaged through `ControlCore.engage` and given targets through `set_setpoint`,
exactly as the runtime does for a ground station, and it sees the world only through the
sensor models. The plant is stepped from one event to the next (sensor samples, ticks), so a
run costs about one core tick per control period. Deterministic for a given seed.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from config.load import with_overrides
from config.settings import Settings
from config.types import Event, Measurement, Mode, Setpoint
from service.core.tick import ControlCore, TickInputs
from sim.scenarios import Scenario
from sim.world import Plant, tilt_compensate

Array = npt.NDArray[np.float64]
COLUMNS = ("t", "reference", "filtered_reference", "value", "estimate", "velocity",
           "thrust_n", "rpm_pct", "depth", "altitude", "floor", "delta_hat", "engaged",
           "reasons")


@dataclass
class Trace:
    """One row per tick. `value` is the true controlled quantity (depth or altitude);
    `reference` the raw target (NaN while disengaged), `filtered_reference` the core's r."""

    scenario: Scenario
    controller: str
    seed: int
    settings: Settings
    columns: dict[str, Array]
    events: list[Event] = field(default_factory=list)
    delta_true: float = 0.0
    floor_contacts: int = 0

    def __getitem__(self, name: str) -> Array:
        """A column by name."""
        return self.columns[name]

    def write_csv(self, path: str | Path) -> Path:
        """Write the trace as CSV (header = COLUMNS)."""
        p = Path(path)
        with p.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            cols = [self.columns[c] for c in COLUMNS]
            for row in zip(*cols, strict=True):
                w.writerow([f"{v:.6g}" if math.isfinite(v) else "" for v in row])
        return p


class Clocked(Protocol):
    """A sensor that says when it next has something to do (sim.world's sensors)."""

    def next_event_t(self) -> float | None:
        """When this sensor next samples or delivers; None: now."""


def advance_world(plant: Plant, sensors: Sequence[Clocked], now: float,
                  rpm: float) -> Iterator[float]:
    """Step the plant to `now` under `rpm`, stopping at every sensor event on the way; yields
    each instant (the last one is `now`) for the caller to sample its sensors at."""
    while True:
        te = math.inf  # the earliest sensor event (a plain loop: this runs twice a tick)
        for x in sensors:
            e = x.next_event_t()
            if e is not None and e < te:
                te = e
        if te > now + 1e-9:
            te = now
        if te > plant.t + 1e-12:
            plant.step(te - plant.t, rpm)
        yield te
        if te >= now - 1e-9:
            return


def settings_for(scenario: Scenario, base: Settings) -> Settings:
    """The Fathom settings a scenario runs with (its dotted overrides applied)."""
    return with_overrides(base, dict(scenario.settings)) if scenario.settings else base


def _check(scenario: Scenario, controller: str) -> None:
    """Refuse a controller that cannot run the scenario's frame."""
    if controller not in scenario.controllers():
        from config.schema import ConfigError
        raise ConfigError(f"controller: {controller!r} cannot run {scenario.name!r} (a "
                          f"{scenario.frame} scenario); use {' or '.join(scenario.controllers())}")


def run(scenario: Scenario, controller: str | None = None, settings: Settings | None = None,
        seed: int = 1) -> Trace:
    """Run `scenario` with `controller` (the scenario's own by default); returns the trace."""
    controller = controller or scenario.controller
    _check(scenario, controller)
    s = settings_for(scenario, settings if settings is not None else Settings())
    rng = np.random.default_rng(seed)
    true_model = scenario.plant.model(s.vehicle.model)
    p = scenario.plant
    plant = Plant(true_model, s.vehicle.thrusters, z0=scenario.z0, lag_s=p.lag_s,
                  delay_s=p.delay_s, dead_zone_pct=p.dead_zone_pct, floor=scenario.floor,
                  disturbance=scenario.disturbance, attitude=scenario.attitude)
    depth_cell = replace(scenario.depth_sensor)
    sounder = replace(scenario.altimeter) if scenario.floor is not None else None
    imu = replace(scenario.attitude_sensor) if scenario.floor is not None else None
    core = ControlCore(s)
    core.set_mode(0.0, Mode.for_controller(controller))
    frame = scenario.frame

    dt = 1.0 / s.mavlink.tick_hz
    n = math.floor(scenario.duration_s / dt + 1e-9) + 1
    rows: list[tuple[float, ...]] = []
    depth_frame = frame == "depth"
    events: list[Event] = []
    pending: list[Measurement] = []
    roll_pitch = (0.0, 0.0)
    points = list(scenario.points)
    next_point = 0
    wanted: float | None = None  # the scenario's current target; None: disengaged
    rpm = 0.0

    def sample(t: float) -> None:
        """Poll every sensor at t and queue what they deliver for the next tick."""
        nonlocal roll_pitch
        y = depth_cell.sample(t, plant, rng)
        if y is not None:
            pending.append(Measurement(t, "depth", y, math.isfinite(y)))
        if imu is not None:
            att = imu.sample(t, plant, rng)
            if att is not None:
                roll_pitch = att
        if sounder is not None:
            r = sounder.sample(t, plant, rng)
            if r is not None:
                h = tilt_compensate(r, *roll_pitch)
                pending.append(Measurement(t, "altitude", h, math.isfinite(h)))

    sensors = [x for x in (depth_cell, imu, sounder) if x is not None]
    for k in range(n):
        now = k * dt
        for te in advance_world(plant, sensors, now, rpm):
            sample(te)
        # the operator: reference points become setpoints, "off" disengages
        while next_point < len(points) and points[next_point][0] <= now + 1e-9:
            wanted = points[next_point][1]
            next_point += 1
            if wanted is None:
                core.disengage(now, "scenario: pause")
            else:
                core.set_setpoint(now, Setpoint(frame, wanted))
        if wanted is not None and not core.engaged and now >= scenario.engage_s - 1e-9 \
                and not core.latched:
            if core.mode is not Mode.for_controller(controller):
                core.set_mode(now, Mode.for_controller(controller))
            core.set_setpoint(now, Setpoint(frame, wanted))
            core.engage(now)
        out = core.tick(TickInputs(now, tuple(pending)))
        pending.clear()
        events.extend(out.events)
        cmd = out.command
        rpm = cmd.rpm_pct if cmd.active else 0.0
        rec = out.record
        est, ref = rec.estimate, rec.reference
        alt = plant.altitude()
        nan = math.nan
        engaged = core.engaged
        if est is None:
            y_est = d_hat = nan
        else:
            d_hat = est.delta
            y_est = est.z if depth_frame else (
                est.altitude if est.altitude is not None else nan)
        fd = plant.floor_depth()
        rows.append((
            now, wanted if (wanted is not None and engaged) else nan,
            ref.r if (ref is not None and engaged) else nan,
            plant.z if depth_frame else (alt if alt is not None else nan), y_est, plant.w,
            cmd.thrust_n if cmd.active else 0.0, rpm, plant.z,
            alt if alt is not None else nan, fd if fd is not None else nan, d_hat,
            1.0 if engaged else 0.0, float(rec.reasons)))
    table = np.array(rows, dtype=np.float64).reshape(len(rows), len(COLUMNS))
    cols = {c: np.ascontiguousarray(table[:, i]) for i, c in enumerate(COLUMNS)}
    return Trace(scenario, controller, seed, s, cols, events,
                 delta_true=true_model.delta + (
                     true_model.gamma * scenario.disturbance.bias_n
                     if scenario.disturbance is not None else 0.0),
                 floor_contacts=plant.floor_contacts)
