"""MAVLink parameter microservice of component 191: `FTH_*` REAL32 parameters over settings keys.

Each parameter is one settings key path (INTERFACES §2: mode, every controller gain, reference
limits, safety limits and timeouts); its range comes from the `config.schema` metadata of that
field, so the table, the validation and `docs/ground-station.md` cannot drift apart.
A set is durable before it is acknowledged: the JSON file of accepted sets (atomic write,
file and directory fsync'd, then a last-good copy) is written off the event loop, and only
once it is on disk does the set go to the vehicle through `VehicleControl.apply_settings`
and the PARAM_VALUE echo go out; a write that fails refuses the set (the old value echoed, a
STATUSTEXT why) and leaves the file as it was. `apply_persisted` lays the file over the
config at start. Sets are taken one at a time, in the order they came. A refusal is said
once for identical refused sets within `REFUSAL_REPEAT_S` (MAVProxy sends a set three times,
1 s apart, when the echo is not the value it asked for): each still gets its PARAM_VALUE echo.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import math
import struct
import threading
import time
import typing
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from config.load import atomic_write, with_overrides
from config.schema import ConfigError, validate_value
from config.settings import ConflictError, Settings
from config.state import state_dir
from config.types import Severity
from protocol.mavlink.control_port import VehicleControl
from protocol.mavlink.dialect import MAV_PARAM_TYPE_REAL32
from protocol.mavlink.identity import fit

log = logging.getLogger("fathom.params")

NAME_LEN = 16
FILE_VERSION = 1
REFUSAL_REPEAT_S = 5.0  # an identical refusal within this is echoed, not said again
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
    ParamDef("FTH_REF_VFRAC", "reference.speed_fraction"),
    ParamDef("FTH_REF_AFRAC", "reference.accel_fraction"),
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
    ParamDef("FTH_OBS_LAT", "observer.depth_latency_s"),
    ParamDef("FTH_ALT_COAST", "observer.max_altitude_coast_s"),
    ParamDef("FTH_FORM_LEAD", "formation.leader",
             doc="formation leader: its position in [formation].fleet (1 = the first); 0 none"),
    ParamDef("FTH_FORM_OFFSET", "formation.offset_m"),
    ParamDef("FTH_FORM_FRAME", "formation.frame", ("depth", "altitude"), 0,
             "formation frame: 0 depth offset, 1 altitude offset (each over its own floor)"),
    ParamDef("FTH_FORM_AGE", "formation.max_age_s"),
    ParamDef("FTH_FORM_SKEW", "formation.max_skew_s"),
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
    return state_dir(settings) / "params.json"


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
    """Persist `values` atomically to the file, then to its last-good copy. Raises OSError
    when the file itself was not written (it then holds what it held); once it is written the
    values are durable, so a failed last-good copy is only logged."""
    text = json.dumps({"version": FILE_VERSION, "values": dict(values)}, indent=1,
                      sort_keys=True) + "\n"
    atomic_write(path, text)
    try:
        atomic_write(_backup(path), text)
    except OSError as exc:
        log.warning("%s: last-good copy not written: %s", _backup(path), exc.strerror or exc)


def apply_persisted(settings: Settings, path: Path | None = None
                    ) -> tuple[Settings, dict[str, object], list[str]]:
    """Lay the persisted parameter values over `settings` at start.

    Returns (settings, the overrides in force, notes); an entry that no longer names a
    parameter or is out of range for the current config is skipped with a note. The entries
    are laid over together (a pair set one after the other, max depth then the margin that
    only fits it, is checked as the pair); when together they conflict with the config,
    they are laid one by one in file order and each that does not fit is skipped, loudly.
    """
    p = path if path is not None else default_param_file(settings)
    values, source = read_persisted(p)
    notes: list[str] = []
    if source and source != str(p):
        notes.append(f"parameters restored from {source}")
    known: dict[str, object] = {}
    for key, value in values.items():
        if key not in BY_KEY:
            notes.append(f"{p}: {key} is not a parameter any more, ignored")
        else:
            known[key] = value
    try:
        return with_overrides(settings, known), known, notes
    except ConfigError:
        pass  # one of them does not fit: find which, one at a time
    kept: dict[str, object] = {}
    for key, value in known.items():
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
    """Writes the persisted table durably, one write at a time. A write costs fsyncs (about
    13 ms here, far more on a tired SD card), which must not stall the tick: inside an event
    loop it runs on a worker thread and `done` is called back on the loop; without one
    (tools, unit tests) it runs inline."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._idle = threading.Event()
        self._idle.set()

    def write(self, values: Mapping[str, object]) -> str | None:
        """Write now: None once the file is on disk, else why not (the file is untouched)."""
        try:
            write_persisted(self.path, values)
        except (OSError, ValueError, TypeError) as exc:
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            log.error("parameters not saved: %s: %s", self.path, why)
            return why
        return None

    def submit(self, values: Mapping[str, object], done: Callable[[str | None], None]) -> None:
        """Write `values`, then call `done(None)` when durable or `done(why)` when not."""
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            done(self.write(values))
            return
        self._idle.clear()
        future = loop.run_in_executor(None, self.write, dict(values))

        def finished(f: asyncio.Future[str | None]) -> None:
            self._idle.set()
            if not f.cancelled():  # cancelled only when the loop shuts down: nothing acked
                done(f.result())

        future.add_done_callback(finished)

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until no write is in flight; False on timeout."""
        return self._idle.wait(timeout)


@dataclass(frozen=True)
class _Pending:
    """A PARAM_SET that passed the checks and waits for its write."""

    p: ParamDef
    index: int
    value: float
    typed: object
    table: dict[str, object]  # the persisted values with this set


class ParamService:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET → PARAM_VALUE for component 191."""

    def __init__(self, mav: Any, send: Callable[[Any], None], control: VehicleControl,
                 path: Path, persisted: Mapping[str, object] | None = None,
                 system_id: int = 1, component_id: int = 191,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.mav, self.send, self.control, self.path = mav, send, control, path
        self._clock = clock
        self._said: dict[str, float] = {}  # refusal text → when it was last said
        self.system_id, self.component_id = system_id, component_id
        self.persisted: dict[str, object] = dict(persisted or {})
        self.persister = Persister(path)
        self.refused = 0
        self.accepted = 0
        self._waiting: deque[Any] = deque()  # PARAM_SETs that came while one was written
        self._writing = False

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
                                         Severity.WARNING)
            return
        name = _name(msg.param_id)
        p = BY_NAME.get(name)
        if p is None:
            self.control.status_text(fit(f"unknown parameter {name}"), Severity.WARNING)
            return
        self._send_value(PARAMS.index(p))

    def _refuse(self, text: str, index: int | None) -> None:
        """Count, say why (once for an identical refusal within REFUSAL_REPEAT_S: a ground
        station's retries of one set), and echo the value in force."""
        self.refused += 1
        now, text = self._clock(), fit(text)
        said = self._said.get(text)
        if said is None or now - said >= REFUSAL_REPEAT_S:
            self._said = {t: at for t, at in self._said.items() if now - at < REFUSAL_REPEAT_S}
            self._said[text] = now
            self.control.status_text(text, Severity.WARNING)
        if index is not None:
            self._send_value(index)

    def _set(self, msg: Any) -> None:
        """Take a PARAM_SET now, or after the one being written (checks see its result)."""
        if self._writing:
            self._waiting.append(msg)
            return
        pending = self._check(msg)
        if pending is not None:
            self._writing = True
            self.persister.submit(pending.table, lambda why: self._written(pending, why))

    def _next(self) -> None:
        self._writing = False
        while self._waiting and not self._writing:
            self._set(self._waiting.popleft())

    def _check(self, msg: Any) -> _Pending | None:
        """The set to write, or None when it was refused (and the refusal sent)."""
        name = _name(msg.param_id)
        p = BY_NAME.get(name)
        if p is None:
            self._refuse(f"unknown parameter {name}", None)
            return None
        index = PARAMS.index(p)
        if msg.param_type not in (MAV_PARAM_TYPE_REAL32, 0):
            self._refuse(f"{name}: only REAL32 (type 9)", index)
            return None
        value = real32_decimal(float(msg.param_value))
        try:
            typed = check_value(p, value)
        except ConfigError:
            self._refuse(refusal_text(p, value), index)
            return None
        if self._with(p, value, typed, index) is None:
            return None
        return _Pending(p, index, value, typed, {**self.persisted, p.key: typed})

    def _with(self, p: ParamDef, value: float, typed: object, index: int) -> Settings | None:
        """The settings in force with the set, or None when together they are fatal (the
        refusal names the other field)."""
        try:
            return with_overrides(self.control.settings(), {p.key: typed})
        except ConflictError as exc:
            log.warning("%s=%g refused: %s", p.name, value, exc)
            self._refuse(conflict_text(p, value, exc), index)
        except ConfigError as exc:  # not expected: the value passed its own check
            self._refuse(f"{p.name}={value:g} refused: {exc}", index)
        return None

    def _written(self, s: _Pending, why: str | None) -> None:
        """The write is done: on disk → apply and echo; not → refuse, the old value stays."""
        p, name = s.p, s.p.name
        if why is not None:
            self._refuse(f"{name} refused: not saved ({why})", s.index)
            self._next()
            return
        new = self._with(p, s.value, s.typed, s.index)  # in force now (a reload may have run)
        refusal = None if new is None else self._act(s, new)
        if new is None or refusal is not None:
            if refusal is not None:
                self._refuse(f"{name}: {refusal}", s.index)
            self.persister.submit(self.persisted, self._restored)  # the file back as it was
            return
        self.persisted = s.table
        self.accepted += 1
        self.control.status_text(fit(f"{name} = {param_value(new, p):g}"), Severity.NOTICE)
        self._send_value(s.index)
        self._next()

    def _act(self, s: _Pending, new: Settings) -> str | None:
        """Hand the set to the vehicle: None when it took it, else why not."""
        if s.p.name == "FTH_MODE":
            refusal = self.control.set_mode(round(s.value))
            if refusal is not None:
                return refusal.text
        applied = self.control.apply_settings(new)
        return None if applied is None else applied.text

    def _restored(self, why: str | None) -> None:
        if why is not None:  # the file now holds a set the vehicle refused: say so
            self.control.status_text(fit(f"params file not restored: {why}"),
                                     Severity.WARNING)
        self._next()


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
    return fit(f"{p.name}={value:g} refused: {allowed}")


def conflict_text(p: ParamDef, value: float, err: ConflictError) -> str:
    """Why a set of `p` that is in range is refused: the field it conflicts with, that
    field's value and what `p` may be (≤ 50 characters; the journal has the whole rule)."""
    mine = [c for c in err.conflicts if p.key in c.keys] or err.conflicts
    c = mine[0]
    other, other_value = next(((k, v) for k, v in zip(c.keys, c.values, strict=True)
                               if k != p.key), (c.keys[0], c.values[0]))
    other_name = BY_KEY[other].name if other in BY_KEY else other.rsplit(".", 1)[-1]
    allowed = c.allowed_for(p.key).replace("≤ ", "<=").replace("≥ ", ">=")
    return fit(f"{p.name}={value:g}: need {allowed}, {other_name}={other_value:g}")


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
