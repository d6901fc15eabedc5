"""The scenario catalog: a world (plant truth, sensors, floor, disturbances) and a reference.

Each thesis experiment of SPEC §8 is a named `Scenario`; users add their own as TOML files
(`load_file`, schema in docs/simulation.md, example in sim/scenarios/). A scenario only
describes the world and what the operator asks for; `service.offline.closed_loop` runs
Fathom's real control core against it.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, TypeVar

from config.schema import ConfigError
from config.vehicle import HeaveModel
from sim.world import (
    Altimeter,
    AttitudeMotion,
    AttitudeSensor,
    DepthSensor,
    Disturbance,
    SeaFloor,
)

Frame = Literal["depth", "altitude"]
OFF = None  # a reference point with this value disengages the controller (e.g. surfacing)
HEAVY_DELTA = -1.1173  # the δ printed in thesis Table II (SPEC §2): a float or payload attached
T = TypeVar("T")


@dataclass(frozen=True)
class PlantSpec:
    """The truth plant relative to the configured (believed) vehicle model.

    Each parameter is the believed one times its `*_scale`, unless an absolute value is given
    (`delta` for the heavy-bias case). Thruster imperfections of the real Medusa stack:
    first-order thrust lag, transport delay and dead zone.
    """

    alpha_scale: float = 1.0
    beta_scale: float = 1.0
    gamma_scale: float = 1.0
    delta_scale: float = 1.0
    delta: float | None = None
    lag_s: float = 0.0
    delay_s: float = 0.0
    dead_zone_pct: float = 0.0

    def model(self, believed: HeaveModel) -> HeaveModel:
        """The true heave model for a vehicle believed to be `believed`."""
        true = believed.scaled(self.alpha_scale, self.beta_scale, self.gamma_scale,
                               self.delta_scale)
        return replace(true, delta=self.delta) if self.delta is not None else true


@dataclass(frozen=True)
class Scenario:
    """One experiment: world, reference profile and run length.

    `points` are (time s, value m) in `frame`; a value of None disengages the controller until
    the next numeric point (the vehicle floats up under its own buoyancy). The controller
    engages at the first tick at or after `engage_s` that the core accepts.
    """

    name: str
    description: str = ""
    thesis_figure: str = ""
    frame: Frame = "depth"
    controller: str = "precise"
    duration_s: float = 120.0
    z0: float = 1.0
    engage_s: float = 0.0
    points: tuple[tuple[float, float | None], ...] = ((0.0, 1.0),)
    plant: PlantSpec = field(default_factory=PlantSpec)
    depth_sensor: DepthSensor = field(default_factory=DepthSensor)
    altimeter: Altimeter = field(default_factory=Altimeter)
    attitude_sensor: AttitudeSensor = field(default_factory=AttitudeSensor)
    attitude: AttitudeMotion | None = None
    disturbance: Disturbance | None = None
    floor: SeaFloor | None = None
    settings: tuple[tuple[str, object], ...] = ()  # dotted overrides of the Fathom config

    def controllers(self) -> tuple[str, ...]:
        """The controllers that can run this scenario."""
        return ("altitude",) if self.frame == "altitude" else ("simple", "precise")

    def disturbance_onset(self) -> float | None:
        """When the step or pulse disturbance starts (None without one)."""
        d = self.disturbance
        if d is None:
            return None
        onsets = [t for f, t in ((d.step_n, d.step_t), (d.pulse_n, d.pulse_t)) if f]
        return min(onsets) if onsets else None


# -- the catalog (SPEC §8) ---------------------------------------------------------------
NOISE = DepthSensor(noise_m=0.03, quantum_m=0.005)  # the thesis's noisy runs: 3 cm at 5 Hz
STEP = ((0.0, 1.0), (10.0, 2.0))
QUICK = ((0.0, 1.0), (10.0, 2.0), (18.0, 1.5), (26.0, 3.0), (34.0, 2.0), (42.0, 2.5),
         (50.0, 1.0), (58.0, 2.0), (66.0, 3.0), (74.0, 1.5), (82.0, 2.0))
TERRAIN = SeaFloor(kind="steps", depth=10.0, speed_mps=0.5,
                   steps=((10.0, 9.0), (30.0, 10.5), (50.0, 9.0), (70.0, 9.5), (90.0, 8.0)),
                   smooth_m=12.0)


def _catalog() -> dict[str, Scenario]:
    """Build the catalog of SPEC §8's experiments, keyed by name."""
    waves = AttitudeMotion()
    half = PlantSpec(alpha_scale=0.5, beta_scale=0.5, gamma_scale=0.5, delta_scale=0.5)
    medusa = PlantSpec(lag_s=0.3, delay_s=0.35, dead_zone_pct=8.6)
    items = [
        Scenario("step", "1 m step from a hold at 1 m, no noise", "text of V-A (no figure)",
                 duration_s=80.0, points=STEP),
        Scenario("quick-steps", "ten steps of 0.5–1.5 m, 8 s apart, then a hold; no noise",
                 "Fig. 9 / Fig. 10", duration_s=150.0, points=QUICK),
        Scenario("step-noise", "the 1 m step with 3 cm depth noise at 5 Hz",
                 "text of V-A (no figure)", duration_s=80.0, points=STEP, depth_sensor=NOISE),
        Scenario("quick-steps-noise", "the quick steps with 3 cm depth noise at 5 Hz",
                 "Fig. 9 / Fig. 10", duration_s=150.0, points=QUICK, depth_sensor=NOISE),
        Scenario("step-disturbance", "1 m step, then a 5 N downward force from 50 s on",
                 "Fig. 11", duration_s=100.0, points=STEP, depth_sensor=NOISE,
                 disturbance=Disturbance(step_n=5.0, step_t=50.0)),
        Scenario("pulse-disturbance", "1 m step, then a 20 N upward push for 1 s at 50 s",
                 "text of V-A (no figure)", duration_s=100.0, points=STEP, depth_sensor=NOISE,
                 disturbance=Disturbance(pulse_n=-20.0, pulse_t=50.0, pulse_s=1.0)),
        Scenario("buoyancy-bias", "the vehicle is 5 N heavier than configured (δ off by +0.10)",
                 "text of V-A (no figure)", duration_s=80.0, points=STEP, depth_sensor=NOISE,
                 disturbance=Disturbance(bias_n=5.0)),
        Scenario("heavy-bias", f"true δ = {HEAVY_DELTA} m/s² (thesis Table II as printed): "
                 "from the surface dive to 1 m, then 2 m; holding needs ~80 % thrust down",
                 "Table II δ (SPEC §2)", duration_s=120.0, z0=0.0,
                 points=((0.0, 1.0), (40.0, 2.0)), depth_sensor=NOISE,
                 plant=PlantSpec(delta=HEAVY_DELTA)),
        Scenario("terrain-steps", "hold 3 m altitude at 0.5 m/s over smoothed floor steps of "
                 "0.5–1.5 m; echo sounder 10 cm noise", "Fig. 12", frame="altitude",
                 controller="altitude", duration_s=280.0, z0=7.0, points=((0.0, 3.0),),
                 depth_sensor=NOISE, altimeter=Altimeter(noise_m=0.10), attitude=waves,
                 floor=TERRAIN),
        Scenario("mismatch-50", "the quick steps with every plant parameter (α, β, γ, δ) at "
                 "50 % of the controller's", "Fig. 13", duration_s=150.0, points=QUICK,
                 depth_sensor=NOISE,
                 plant=half),
        Scenario("sea-trial", "two dives to hold 1 m with a surfacing pause; Medusa thruster "
                 "lag, delay and dead zone, waves", "Fig. 14", controller="simple",
                 duration_s=150.0, z0=0.0, points=((0.0, 1.0), (60.0, OFF), (85.0, 1.0)),
                 depth_sensor=NOISE, attitude=waves, plant=medusa),
    ]
    return {s.name: s for s in items}


CATALOG: dict[str, Scenario] = _catalog()


def get(name: str) -> Scenario:
    """The catalog scenario called `name` (ConfigError naming the choices otherwise)."""
    try:
        return CATALOG[name]
    except KeyError:
        raise ConfigError(f"scenario: got {name!r}; expected one of "
                          f"{', '.join(CATALOG)} (or --scenario-file)") from None


# -- user scenarios from TOML ------------------------------------------------------------
def _number(path: str, value: object, lo: float | None = 0.0) -> float:
    """A TOML number at `path`, at least `lo` unless lo is None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{path}: got {value!r}; expected a number")
    if lo is not None and value < lo:
        raise ConfigError(f"{path}: got {value!r}; expected a number ≥ {lo:g}")
    return float(value)


def _pairs(path: str, value: object) -> tuple[tuple[float, float], ...]:
    """A TOML list of [a, b] number pairs (outages, floor steps)."""
    if not isinstance(value, list) or not all(isinstance(v, list) and len(v) == 2
                                              for v in value):
        raise ConfigError(f"{path}: got {value!r}; expected a list of [a, b] pairs")
    return tuple((_number(path, a, None), _number(path, b, None)) for a, b in value)


SIGNED = {"delta", "z0", "step_n", "pulse_n", "bias_n", "grade", "bias_m", "phase_s"}


def _build(cls: Callable[..., T], table: object, path: str) -> T:
    """A world dataclass from a TOML table; unknown keys and wrong types are errors."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{path}: got {table!r}; expected a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init  # type: ignore[arg-type]
              and not f.name.startswith("_")}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        where = f"{path}.{key}"
        if key not in fields:
            raise ConfigError(f"{where}: unknown key; allowed here: {', '.join(sorted(fields))}")
        hint = hints[key]
        if hint is str or typing.get_origin(hint) is Literal:
            choices = typing.get_args(hint)
            if not isinstance(value, str) or (choices and value not in choices):
                raise ConfigError(f"{where}: got {value!r}; expected "
                                  + (f"one of {', '.join(choices)}" if choices else "a string"))
            kwargs[key] = value
        elif hint is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{where}: got {value!r}; expected an integer")
            kwargs[key] = value
        elif typing.get_origin(hint) is tuple:
            kwargs[key] = _pairs(where, value)
        else:
            kwargs[key] = _number(where, value, None if key in SIGNED else 0.0)
    return cls(**kwargs)


def _points(value: object) -> tuple[tuple[float, float | None], ...]:
    """The reference points: [time, value or "off"], times non-decreasing."""
    path = "reference.points"
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{path}: got {value!r}; expected a non-empty list of [time, value]")
    out: list[tuple[float, float | None]] = []
    for p in value:
        if not isinstance(p, list) or len(p) != 2:
            raise ConfigError(f"{path}: got {p!r}; expected [time_s, value_m or \"off\"]")
        t = _number(path, p[0])
        v: float | None = None if p[1] == "off" else _number(path, p[1], None)
        if out and t < out[-1][0]:
            raise ConfigError(f"{path}: times must not decrease (got {t:g} after "
                              f"{out[-1][0]:g})")
        out.append((t, v))
    return tuple(out)


def _settings(value: object) -> tuple[tuple[str, object], ...]:
    """The [settings] table flattened to dotted config keys."""
    if not isinstance(value, Mapping):
        raise ConfigError(f"settings: got {value!r}; expected a table of dotted keys")
    out: list[tuple[str, object]] = []

    def walk(prefix: str, node: Mapping[str, object]) -> None:
        """Collect the leaves of `node` under `prefix`."""
        for k, v in node.items():
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, Mapping):
                walk(key, v)
            else:
                out.append((key, v))
    walk("", value)
    return tuple(out)


TOP = {"name", "description", "thesis_figure", "frame", "controller", "duration_s", "z0",
       "engage_s", "base"}
TABLES: dict[str, Callable[..., Any]] = {
    "plant": PlantSpec, "depth_sensor": DepthSensor, "altimeter": Altimeter,
    "attitude_sensor": AttitudeSensor, "attitude": AttitudeMotion,
    "disturbance": Disturbance, "floor": SeaFloor}


def parse(table: Mapping[str, object], source: str = "<scenario>") -> Scenario:
    """A scenario from a parsed TOML table; `base` starts from a catalog scenario."""
    allowed = sorted(TOP | set(TABLES) | {"reference", "settings"})
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{source}: {key}: unknown key; allowed: {', '.join(allowed)}")
    base_name = table.get("base")
    if base_name is not None and not isinstance(base_name, str):
        raise ConfigError(f"{source}: base: got {base_name!r}; expected a scenario name")
    scenario = get(base_name) if base_name else Scenario(name=Path(source).stem)
    changes: dict[str, Any] = {"name": Path(source).stem}
    for key in ("name", "description", "thesis_figure"):
        if key in table:
            if not isinstance(table[key], str):
                raise ConfigError(f"{source}: {key}: expected a string")
            changes[key] = table[key]
    if "frame" in table:
        if table["frame"] not in ("depth", "altitude"):
            raise ConfigError(f"frame: got {table['frame']!r}; expected depth or altitude")
        changes["frame"] = table["frame"]
        changes.setdefault("controller", "altitude" if table["frame"] == "altitude"
                           else "precise")
    if "controller" in table:
        if table["controller"] not in ("simple", "precise", "altitude"):
            raise ConfigError(f"controller: got {table['controller']!r}; expected simple, "
                              "precise or altitude")
        changes["controller"] = table["controller"]
    for key in ("duration_s", "engage_s"):
        if key in table:
            changes[key] = _number(key, table[key])
    if "z0" in table:
        changes["z0"] = _number("z0", table["z0"])
    if "duration_s" in changes and changes["duration_s"] <= 0.0:
        raise ConfigError("duration_s: must be positive")
    if "reference" in table:
        ref = table["reference"]
        if not isinstance(ref, Mapping) or set(ref) - {"points"}:
            raise ConfigError("reference: expected a table with points = [[t, value], ...]")
        if "points" in ref:
            changes["points"] = _points(ref["points"])
    for key, cls in TABLES.items():
        if key in table:
            changes[key] = _build(cls, table[key], key)
    if "settings" in table:
        changes["settings"] = _settings(table["settings"])
    out = replace(scenario, **changes)
    if out.frame == "altitude" and out.floor is None:
        raise ConfigError(f"{source}: an altitude scenario needs a [floor]")
    if (out.frame == "altitude") != (out.controller == "altitude"):
        raise ConfigError(f"{source}: controller {out.controller!r} does not run the "
                          f"{out.frame} frame")
    return out


def load_file(path: str | Path) -> Scenario:
    """A user scenario from a TOML file (schema: docs/simulation.md)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read scenario: {exc.strerror}") from None
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    if table.get("faults"):
        raise ConfigError(f"{p}: faults: [[faults]] act on the MAVLink wire and run in "
                          "`fathom sitl --scenario-file`; the in-process simulator takes "
                          "sensor faults from [depth_sensor] / [altimeter] (spikes, dropouts)")
    return parse(table, str(p))
