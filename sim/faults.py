"""Fault injection for the SITL vehicle: sensor, thruster, buoyancy, autopilot and link faults.

Each fault has a kind, a start time, an optional duration (none: it stays) and a value.
`fathom sitl --fault SPEC` takes `KIND[:VALUE]@START[+DURATION]` (seconds of SITL time), e.g.
`depth-spike:50@30+0.5`, `depth-freeze@20+15`, `thruster-stuck:40@10+5`, `buoyancy:5@60`,
`reboot@30+4`, `link-cut@40+10`. Scenario files for the SITL may carry the same as
`[[faults]]` tables (`kind`, `start_s`, `duration_s`, `value`), see `load_scenario_file`.

Sensor faults (SENSOR is `depth`, `altimeter` or `attitude`):
  SENSOR-dropout  the autopilot sends nothing from that sensor;
  SENSOR-freeze   every reading repeats the last one before the fault;
  SENSOR-spike:V  V added to every reading (m; rad for attitude) — a short window is a spike;
  SENSOR-bias:V   the same as a long-lived offset;
  SENSOR-nan      readings are NaN (depth: press_abs NaN; altimeter: an invalid range).
Vehicle faults: `thruster-stuck:U` (the thrusters run at U rpm % whatever is commanded, armed
or not), `buoyancy:F` (F newtons more weight, positive sinks). Autopilot faults: `reboot`
(heartbeat and every stream stop for DURATION s — default 3 — the vehicle disarms, the
message rates reset to defaults, then it comes back), `link-cut` (nothing in or out for
DURATION s; the TCP connection stays up, as a cut cable behind a modem would).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from config.schema import ConfigError
from sim import scenarios
from sim.scenarios import Scenario
from sim.world import Force

SENSORS = ("depth", "altimeter", "attitude")
SENSOR_FAULTS = ("dropout", "freeze", "spike", "bias", "nan")
VEHICLE_FAULTS = ("thruster-stuck", "buoyancy", "reboot", "link-cut")
KINDS = tuple(f"{s}-{f}" for s in SENSORS for f in SENSOR_FAULTS) + VEHICLE_FAULTS
NEEDS_VALUE = {"thruster-stuck", "buoyancy"} | {f"{s}-{f}" for s in SENSORS
                                                for f in ("spike", "bias")}
DEFAULT_REBOOT_S = 3.0
SPEC_FORM = "KIND[:VALUE]@START[+DURATION], e.g. depth-spike:50@30+0.5"
_SPEC = re.compile(r"^(?P<kind>[a-z-]+)(?::(?P<value>[^@]+))?@(?P<start>[^+]+)"
                   r"(?:\+(?P<duration>.+))?$")


@dataclass(frozen=True)
class Fault:
    """One injected fault: active on [start_s, start_s + duration_s) (forever if None)."""

    kind: str
    start_s: float
    duration_s: float | None = None
    value: float = 0.0

    def active(self, t: float) -> bool:
        """Whether the fault acts at SITL time t."""
        if t < self.start_s:
            return False
        return self.duration_s is None or t < self.start_s + self.duration_s

    @property
    def end_s(self) -> float:
        """When the fault ends (inf if it stays)."""
        return math.inf if self.duration_s is None else self.start_s + self.duration_s


def _check(kind: str, start: float, duration: float | None, value: float | None,
           where: str) -> Fault:
    if kind not in KINDS:
        raise ConfigError(f"{where}: unknown fault kind {kind!r}; expected one of "
                          f"{', '.join(KINDS)}")
    if kind in NEEDS_VALUE and value is None:
        raise ConfigError(f"{where}: fault {kind} needs a value ({SPEC_FORM})")
    if not math.isfinite(start) or start < 0.0:
        raise ConfigError(f"{where}: start must be a time ≥ 0 s, got {start!r}")
    if duration is not None and (not math.isfinite(duration) or duration <= 0.0):
        raise ConfigError(f"{where}: duration must be > 0 s, got {duration!r}")
    if value is not None and not math.isfinite(value):
        raise ConfigError(f"{where}: value must be finite, got {value!r}")
    if kind == "reboot" and duration is None:
        duration = DEFAULT_REBOOT_S
    if kind == "link-cut" and duration is None:
        raise ConfigError(f"{where}: link-cut needs a duration (+SECONDS)")
    return Fault(kind, float(start), None if duration is None else float(duration),
                 0.0 if value is None else float(value))


def parse_spec(spec: str) -> Fault:
    """A fault from `KIND[:VALUE]@START[+DURATION]`; ConfigError naming the spec otherwise."""
    m = _SPEC.match(spec.strip())
    where = f"--fault {spec!r}"
    if m is None:
        raise ConfigError(f"{where}: expected {SPEC_FORM}")
    try:
        start = float(m["start"])
        duration = None if m["duration"] is None else float(m["duration"])
        value = None if m["value"] is None else float(m["value"])
    except ValueError:
        raise ConfigError(f"{where}: times and value must be numbers ({SPEC_FORM})") from None
    return _check(m["kind"], start, duration, value, where)


def parse_table(table: Mapping[str, object], where: str) -> Fault:
    """A fault from a scenario file's `[[faults]]` table."""
    allowed = {"kind", "start_s", "duration_s", "value"}
    extra = set(table) - allowed
    if extra:
        raise ConfigError(f"{where}: unknown key {sorted(extra)[0]!r}; allowed: "
                          f"{', '.join(sorted(allowed))}")
    kind = table.get("kind")
    if not isinstance(kind, str):
        raise ConfigError(f"{where}.kind: expected one of {', '.join(KINDS)}")

    def number(key: str) -> float | None:
        v = table.get(key)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ConfigError(f"{where}.{key}: got {v!r}; expected a number")
        return float(v)

    start = number("start_s")
    return _check(kind, 0.0 if start is None else start, number("duration_s"), number("value"),
                  where)


def load_scenario_file(path: str | Path) -> tuple[Scenario, list[Fault]]:
    """A scenario TOML file plus its `[[faults]]` (the rest goes to `sim.scenarios.parse`)."""
    p = Path(path)
    try:
        table = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read scenario: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    raw = table.pop("faults", [])
    if not isinstance(raw, list) or not all(isinstance(f, dict) for f in raw):
        raise ConfigError(f"{p}: faults: expected [[faults]] tables")
    faults = [parse_table(f, f"{p}: faults[{i}]") for i, f in enumerate(raw)]
    return scenarios.parse(table, str(p)), faults


class FaultSet:
    """The faults of one SITL run, asked at each step what they do now."""

    def __init__(self, faults: Iterable[Fault] = ()) -> None:
        self.faults = sorted(faults, key=lambda f: f.start_s)
        self._frozen: dict[str, object] = {}
        self._last: dict[str, object] = {}
        self._reboots_started: set[int] = set()

    def _active(self, kind: str, t: float) -> list[Fault]:
        return [f for f in self.faults if f.kind == kind and f.active(t)]

    def silent(self, sensor: str, t: float) -> bool:
        """Whether the sensor's messages are dropped now."""
        return bool(self._active(f"{sensor}-dropout", t))

    def reading(self, sensor: str, t: float, value: float | tuple[float, float]
                ) -> float | tuple[float, float]:
        """The reading the autopilot reports for a true sensor reading at time t."""
        if self._active(f"{sensor}-freeze", t):
            frozen = self._frozen.setdefault(sensor, self._last.get(sensor, value))
            return frozen  # type: ignore[return-value]
        self._frozen.pop(sensor, None)
        self._last[sensor] = value
        offset = sum(f.value for f in self._active(f"{sensor}-spike", t)) + sum(
            f.value for f in self._active(f"{sensor}-bias", t))
        out = value
        if offset:
            out = (value[0] + offset, value[1] + offset) if isinstance(value, tuple) \
                else value + offset
        if self._active(f"{sensor}-nan", t):
            out = (math.nan, math.nan) if isinstance(value, tuple) else math.nan
        return out

    def stuck_rpm(self, t: float) -> float | None:
        """The rpm % a stuck thruster runs at now, or None."""
        stuck = self._active("thruster-stuck", t)
        return stuck[-1].value if stuck else None

    def extra_force(self, t: float) -> float:
        """Added weight (N, positive down) from buoyancy faults now."""
        return sum(f.value for f in self._active("buoyancy", t))

    def link_cut(self, t: float) -> bool:
        """Whether the link carries nothing now."""
        return bool(self._active("link-cut", t))

    def rebooting(self, t: float) -> bool:
        """Whether the autopilot is down (rebooting) now."""
        return bool(self._active("reboot", t))

    def new_reboot(self, t: float) -> Fault | None:
        """A reboot fault that has just begun (reported once)."""
        for i, f in enumerate(self.faults):
            if f.kind == "reboot" and f.active(t) and i not in self._reboots_started:
                self._reboots_started.add(i)
                return f
        return None

    def describe(self) -> list[str]:
        """One line per fault, for the start-up banner."""
        out = []
        for f in self.faults:
            dur = "on" if f.duration_s is None else f"for {f.duration_s:g} s"
            val = f" value {f.value:g}" if f.kind in NEEDS_VALUE else ""
            out.append(f"{f.kind}{val} at {f.start_s:g} s {dur}")
        return out


class FaultedDisturbance:
    """The scenario's disturbance force plus the buoyancy faults (what `Plant` asks)."""

    def __init__(self, base: Force | None, faults: FaultSet) -> None:
        self._base = base
        self._faults = faults

    def force_at(self, t: float) -> float:
        """External vertical force now (N, positive down)."""
        f = self._base.force_at(t) if self._base is not None else 0.0
        return float(f) + self._faults.extra_force(t)

    def steady(self, t0: float, t1: float) -> bool:
        """Whether the force keeps its value at t0 through (t0, t1] (`Plant.step`'s fast
        path): the scenario's force is steady and no buoyancy fault starts or ends inside."""
        base = self._base
        if base is not None and not base.steady(t0, t1):
            return False
        return not any(t0 < edge <= t1 for f in self._faults.faults if f.kind == "buoyancy"
                       for edge in (f.start_s, f.end_s))
