"""MAVLink parameter microservice of component 191: `FTH_*` REAL32 parameters over settings keys.

Each parameter is one settings key path (INTERFACES §2: mode, every controller gain, reference
limits, safety limits and timeouts); its range comes from the `config.schema` metadata of that
field, so the table, the validation and `docs/ground-station.md` cannot drift apart.
Accepted sets go to the vehicle through `VehicleControl.apply_settings` and persist in a JSON
file (atomic write, plus a last-good copy, written off the event loop) that `apply_persisted`
lays over the config at start.
"""

from __future__ import annotations

import atexit
import dataclasses
import json
import logging
import math
import os
import struct
import threading
import time
import typing
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from config.load import atomic_write, with_overrides
from config.schema import ConfigError, validate_value
from config.settings import Settings
from protocol.mavlink.control_port import VehicleControl

log = logging.getLogger("fathom.params")

MAV_PARAM_TYPE_REAL32 = 9
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
NAME_LEN = 16
FILE_VERSION = 1
MODE_CHOICES = ("simple", "precise", "altitude")  # FTH_MODE 1, 2, 3 (Mode values)


@dataclass(frozen=True)
class ParamDef:
    """One `FTH_*` parameter: its name, the settings key it stands for, and how it maps."""

    name: str
    key: str  # dotted settings key path
    choices: tuple[str, ...] = ()  # a string choice field: value = index + offset
    offset: int = 0  # the number that stands for choices[0]
    doc: str = ""

    def to_float(self, value: object) -> float:
        """The settings value as the REAL32 the ground station sees."""
        if self.choices:
            return float(self.choices.index(str(value)) + self.offset)
        if isinstance(value, bool):
            return 1.0 if value else 0.0
        return float(value)  # type: ignore[arg-type]

    def from_float(self, value: float, hint: Any) -> object:
        """The REAL32 as the typed settings value; ConfigError when it has no meaning."""
        if not math.isfinite(value):
            raise ConfigError(f"{self.name}: got {value!r}; expected a finite number")
        if self.choices:
            index = round(value) - self.offset
            if value != round(value) or not 0 <= index < len(self.choices):
                lo, hi = self.offset, self.offset + len(self.choices) - 1
                raise ConfigError(f"{self.name}: got {value:g}; expected an integer in "
                                  f"[{lo}, {hi}]")
            return self.choices[index]
        if hint is bool:
            if value not in (0.0, 1.0):
                raise ConfigError(f"{self.name}: got {value:g}; expected 0 or 1")
            return value == 1.0
        if hint is int:
            if value != round(value):
                raise ConfigError(f"{self.name}: got {value:g}; expected an integer")
            return round(value)
        return float(value)


def _gains(letter: str, controller: str) -> list[ParamDef]:
    base = f"controllers.{controller}"
    return [ParamDef(f"FTH_{letter}_KP", f"{base}.kp"),
            ParamDef(f"FTH_{letter}_KI", f"{base}.ki"),
            ParamDef(f"FTH_{letter}_KD", f"{base}.kd"),
            ParamDef(f"FTH_{letter}_AW", f"{base}.antiwindup"),
            ParamDef(f"FTH_{letter}_DELTA", f"{base}.use_delta_estimate")]


PARAMS: tuple[ParamDef, ...] = (
    ParamDef("FTH_MODE", "controllers.default", MODE_CHOICES, 1,
             "controller: 1 depth-simple, 2 depth-precise, 3 altitude; reads the one in "
             "force, a set switches now and persists as the start-up default"),
    ParamDef("FTH_BUMPLESS_S", "controllers.bumpless_s"),
    *_gains("S", "simple"),
    *_gains("P", "precise"),
    *_gains("A", "altitude"),
    ParamDef("FTH_REF_VMAX", "reference.max_speed_mps"),
    ParamDef("FTH_REF_AMAX", "reference.max_accel_mps2"),
    ParamDef("FTH_PRF_TOL", "reference.profile_tolerance_m"),
    ParamDef("FTH_MAX_DEPTH", "safety.max_depth_m"),
    ParamDef("FTH_SURF_MARGIN", "safety.surface_margin_m"),
    ParamDef("FTH_MIN_ALT", "safety.min_altitude_m"),
    ParamDef("FTH_ALT_HYST", "safety.altitude_hysteresis_m"),
    ParamDef("FTH_MAX_VZ", "safety.max_vertical_speed_mps"),
    ParamDef("FTH_DEPTH_TMO", "safety.depth_timeout_s"),
    ParamDef("FTH_DEPTH_FRZ", "safety.depth_frozen_s"),
    ParamDef("FTH_ALT_TMO", "safety.altitude_timeout_s"),
    ParamDef("FTH_AP_TMO", "safety.autopilot_timeout_s"),
    ParamDef("FTH_GCS_TMO", "safety.gcs_timeout_s"),
    ParamDef("FTH_GCS_LOST", "safety.gcs_lost_action", ("continue", "hold", "surface"), 0,
             "ground station lost: 0 continue, 1 hold, 2 surface"),
    ParamDef("FTH_OVERRUN", "safety.overrun_limit"),
    ParamDef("FTH_SP_TMO", "mavlink.setpoint_timeout_s"),
    ParamDef("FTH_OBS_COAST", "observer.max_coast_s"),
    ParamDef("FTH_ALT_COAST", "observer.max_altitude_coast_s"),
)
BY_NAME: dict[str, ParamDef] = {p.name: p for p in PARAMS}
BY_KEY: dict[str, ParamDef] = {p.key: p for p in PARAMS}


def real32_decimal(value: float) -> float:
    """The shortest decimal that is the same REAL32: what the operator typed (0.04, not
    0.03999999910593033), so persisted and applied values read as they were set."""
    if not math.isfinite(value):
        return value
    packed = struct.pack("<f", value)
    for digits in range(6, 10):
        candidate = float(f"{value:.{digits}g}")
        if struct.pack("<f", candidate) == packed:
            return candidate
    return value


def _field(key: str) -> tuple[type[Any], str, Any, dataclasses.Field[Any]]:
    """The dataclass owning settings key `key`, the field name, its type hint and field."""
    cls: type[Any] = Settings
    parts = key.split(".")
    for part in parts[:-1]:
        cls = typing.get_type_hints(cls)[part]
    name = parts[-1]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    return cls, name, typing.get_type_hints(cls)[name], fields[name]


def _get(settings: Settings, key: str) -> object:
    node: object = settings
    for part in key.split("."):
        node = getattr(node, part)
    return node


def param_value(settings: Settings, p: ParamDef) -> float:
    """The current value of parameter `p` in `settings`."""
    return p.to_float(_get(settings, p.key))


def check_value(p: ParamDef, value: float) -> object:
    """The typed settings value for a REAL32 set of `p`, or ConfigError saying why not."""
    cls, name, hint, _ = _field(p.key)
    typed = p.from_float(value, hint)
    path = p.key.rsplit(".", 1)[0]
    return validate_value(cls, name, typed, path)


def describe(p: ParamDef) -> tuple[str, str, str]:
    """(range, unit, doc) of a parameter for the documentation table."""
    _, _, hint, f = _field(p.key)
    if p.choices:
        rng = ", ".join(f"{i + p.offset} {c}" for i, c in enumerate(p.choices))
    elif hint is bool:
        rng = "0 or 1"
    else:
        rng = f"{f.metadata['lo']:g} … {f.metadata['hi']:g}"
    return rng, f.metadata.get("unit", ""), p.doc or f.metadata.get("doc", "")


def default_param_file(settings: Settings) -> Path:
    """Where accepted sets persist: `[mavlink].param_file` or `<state_dir>/params.json`."""
    if settings.mavlink.param_file:
        return Path(settings.mavlink.param_file).expanduser()
    state = settings.service.state_dir or os.environ.get("STATE_DIRECTORY", "") \
        or "~/.local/state/fathom"
    return Path(state.split(":")[0]).expanduser() / "params.json"


def _backup(path: Path) -> Path:
    return path.with_name(path.name + ".last-good")


def _read(path: Path) -> dict[str, object] | None:
    """The persisted key → value table of one file, or None when missing or damaged."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("version") != FILE_VERSION \
            or not isinstance(doc.get("values"), dict):
        return None
    return dict(doc["values"])


def read_persisted(path: Path) -> tuple[dict[str, object], str]:
    """The persisted overrides and where they came from; a damaged file falls back to the
    last good copy, so a torn or corrupted write never loses the previous values."""
    values = _read(path)
    if values is not None:
        return values, str(path)
    backup = _read(_backup(path))
    if backup is not None:
        return backup, str(_backup(path))
    return {}, "" if not path.exists() else f"{path} unreadable, no last good copy"


def write_persisted(path: Path, values: Mapping[str, object]) -> None:
    """Persist `values` atomically to the file and to its last-good copy (in that order)."""
    text = json.dumps({"version": FILE_VERSION, "values": dict(values)}, indent=1,
                      sort_keys=True) + "\n"
    atomic_write(path, text)
    atomic_write(_backup(path), text)


def apply_persisted(settings: Settings, path: Path | None = None
                    ) -> tuple[Settings, dict[str, object], list[str]]:
    """Lay the persisted parameter values over `settings` at start.

    Returns (settings, the overrides in force, notes); an entry that no longer names a
    parameter or is out of range for the current config is skipped with a note.
    """
    p = path if path is not None else default_param_file(settings)
    values, source = read_persisted(p)
    notes: list[str] = []
    if source and source != str(p):
        notes.append(f"parameters restored from {source}")
    kept: dict[str, object] = {}
    for key, value in values.items():
        if key not in BY_KEY:
            notes.append(f"{p}: {key} is not a parameter any more, ignored")
            continue
        try:
            settings = with_overrides(settings, {key: value})
        except ConfigError as exc:
            notes.append(f"{p}: ignored: {exc}")
            continue
        kept[key] = value
    return settings, kept, notes


def _name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


class Persister:
    """Writes the persisted values off the event loop: a set costs two fsync'd atomic writes
    (about 13 ms here), which must not stall the tick. The latest table wins; `flush()` (also
    at interpreter exit) waits for the last one."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.errors = 0
        self.last_error = ""
        self._pending: dict[str, object] | None = None
        self._busy = False
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="fathom-params", daemon=True)
        self._thread.start()
        atexit.register(self.flush)

    def save(self, values: Mapping[str, object]) -> None:
        """Queue `values` to be written (replaces anything not yet written)."""
        with self._cv:
            self._pending = dict(values)
            self._cv.notify_all()

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until everything queued is on disk; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while self._pending is not None or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._pending is None:
                    self._cv.wait()
                values, self._pending, self._busy = self._pending, None, True
            try:
                write_persisted(self.path, values)
            except OSError as exc:
                self.errors += 1
                self.last_error = f"{self.path}: {exc.strerror}"
                log.error("parameters not saved: %s", self.last_error)
            with self._cv:
                self._busy = False
                self._cv.notify_all()


class ParamService:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET → PARAM_VALUE for component 191."""

    def __init__(self, mav: Any, send: Callable[[Any], None], control: VehicleControl,
                 path: Path, persisted: Mapping[str, object] | None = None,
                 system_id: int = 1, component_id: int = 191) -> None:
        self.mav, self.send, self.control, self.path = mav, send, control, path
        self.system_id, self.component_id = system_id, component_id
        self.persisted: dict[str, object] = dict(persisted or {})
        self.persister = Persister(path)
        self.refused = 0
        self.accepted = 0

    def _for_us(self, msg: Any) -> bool:
        return (msg.target_system in (0, self.system_id)
                and msg.target_component in (0, self.component_id))

    def handle(self, msg: Any) -> bool:
        """Answer one parameter message; True when it was a parameter message for us."""
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return False
        if not self._for_us(msg):
            return False
        if kind == "PARAM_REQUEST_LIST":
            for index in range(len(PARAMS)):
                self._send_value(index)
        elif kind == "PARAM_REQUEST_READ":
            self._read(msg)
        else:
            self._set(msg)
        return True

    def values(self) -> Iterator[tuple[str, float]]:
        """Every parameter and its current value."""
        settings = self.control.settings()
        for p in PARAMS:
            yield p.name, param_value(settings, p)

    def _send_value(self, index: int) -> None:
        p = PARAMS[index]
        value = param_value(self.control.settings(), p)
        if p.name == "FTH_MODE":  # the controller in force, not only the start-up default:
            live = self.control.mode()  # DO_SET_MODE, a setpoint or a fallback changes it
            if 1 <= live <= len(MODE_CHOICES):
                value = float(live)
        self.send(self.mav.param_value_encode(p.name.encode("ascii"), value,
                                              MAV_PARAM_TYPE_REAL32, len(PARAMS), index))

    def _read(self, msg: Any) -> None:
        if msg.param_index >= 0:
            if msg.param_index < len(PARAMS):
                self._send_value(msg.param_index)
            else:
                self.control.status_text(f"param index {msg.param_index} out of range",
                                         MAV_SEVERITY_WARNING)
            return
        name = _name(msg.param_id)
        p = BY_NAME.get(name)
        if p is None:
            self.control.status_text(f"unknown parameter {name}"[:50], MAV_SEVERITY_WARNING)
            return
        self._send_value(PARAMS.index(p))

    def _refuse(self, text: str, index: int | None) -> None:
        self.refused += 1
        self.control.status_text(text[:50], MAV_SEVERITY_WARNING)
        if index is not None:
            self._send_value(index)

    def _set(self, msg: Any) -> None:
        name = _name(msg.param_id)
        p = BY_NAME.get(name)
        if p is None:
            self._refuse(f"unknown parameter {name}", None)
            return
        index = PARAMS.index(p)
        if msg.param_type not in (MAV_PARAM_TYPE_REAL32, 0):
            self._refuse(f"{name}: only REAL32 (type 9)", index)
            return
        value = real32_decimal(float(msg.param_value))
        try:
            typed = check_value(p, value)
            new = with_overrides(self.control.settings(), {p.key: typed})
        except ConfigError:
            self._refuse(refusal_text(p, value), index)
            return
        if p.name == "FTH_MODE":
            refusal = self.control.set_mode(round(value))
            if refusal is not None:
                self._refuse(f"{name}: {refusal.text}", index)
                return
        refusal = self.control.apply_settings(new)
        if refusal is not None:
            self._refuse(f"{name}: {refusal.text}", index)
            return
        self.persisted[p.key] = typed
        if self.persister.errors:  # the last write failed: say so once per failure
            self.persister.errors = 0
            self.control.status_text(f"params not saved: {self.persister.last_error}"[:50],
                                     MAV_SEVERITY_WARNING)
        self.persister.save(self.persisted)
        self.accepted += 1
        self.control.status_text(f"{name} = {param_value(new, p):g}"[:50], MAV_SEVERITY_NOTICE)
        self._send_value(index)


def refusal_text(p: ParamDef, value: float) -> str:
    """Why a set of `p` to `value` is refused, in one STATUSTEXT (≤ 50 characters)."""
    if not math.isfinite(value):
        return f"{p.name} refused: not a number"
    _, _, hint, f = _field(p.key)
    if p.choices:
        allowed = f"integer {p.offset}..{p.offset + len(p.choices) - 1}"
    elif hint is bool:
        allowed = "0 or 1"
    elif hint is int:
        allowed = f"integer {f.metadata['lo']:g}..{f.metadata['hi']:g}"
    else:
        allowed = f"{f.metadata['lo']:g}..{f.metadata['hi']:g}"
    return f"{p.name}={value:g} refused: {allowed}"[:50]


def markdown_table() -> str:
    """The parameter table of `docs/ground-station.md`, generated from `PARAMS`."""
    rows = ["| parameter | settings key | range | unit | meaning |", "|---|---|---|---|---|"]
    for p in PARAMS:
        rng, unit, doc = describe(p)
        doc = doc.replace("|", "\\|")
        rows.append(f"| `{p.name}` | `{p.key}` | {rng} | {unit} | {doc} |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(markdown_table())
