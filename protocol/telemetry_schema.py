"""The Zenoh telemetry wire schema (INTERFACES §3): keys, the packed state record, JSON events
and the online identifier's estimates.

The state record is a fixed 84-byte little-endian struct so a 5 Hz stream costs about
6 kbit/s on the float-antenna radio including zenoh/TCP/IP headers; events, status and the
identification estimates are small JSON objects with short keys. Every payload carries its
version (`SCHEMA_VERSION`; the identification payload its own `IDENTIFICATION_VERSION`); a
decoder refuses a version it does not know instead of misreading it. `docs/telemetry.md`
documents each field.
"""

from __future__ import annotations

import json
import math
import struct
import unicodedata
from dataclasses import dataclass, field

SCHEMA_VERSION = 1
IDENTIFICATION_VERSION = 1  # fathom/<vehicle>/identification: versioned on its own
KEY_PREFIX = "fathom"

# version, flags, mode, links, seq, t, 13 floats, reasons, depth_rejected, altitude_rejected,
# autopilot age, gcs age
_RECORD = struct.Struct("<BBBBId13fIHHff")
RECORD_BYTES = _RECORD.size  # 84
RECORD_BUDGET_BYTES = 96  # what a record may grow to in a later version (radio budget)

# record flag bits
ENGAGED = 1 << 0
FRAME_ALTITUDE = 1 << 1
ESTIMATE_HEALTHY = 1 << 2
ALTITUDE_HEALTHY = 1 << 3
# link-health bits
LINK_AUTOPILOT = 1 << 0  # autopilot heartbeat fresh
LINK_ARMED = 1 << 1  # autopilot armed
LINK_GCS = 1 << 2  # ground station heard recently
LINK_DEPTH = 1 << 3  # depth samples fresh
LINK_ALTIMETER = 1 << 4  # echo sounder valid and fresh
LINK_NAMES = {LINK_AUTOPILOT: "autopilot", LINK_ARMED: "armed", LINK_GCS: "gcs",
              LINK_DEPTH: "depth", LINK_ALTIMETER: "altimeter"}


# What a decoder accepts (a console faces any peer on the session, INTERFACES §3): payloads are
# refused above these sizes before parsing, numbers outside these ranges and texts are cut.
JSON_PAYLOAD_MAX = 8192  # bytes of an event or identification payload (real ones ~100-160)
STATUS_PAYLOAD_MAX = 65536  # bytes of a status reply (the runtime adds its counters)
NAME_MAX = 64  # characters of a vehicle name (a key segment)
CODE_MAX = 32  # characters of an event code (identifiers such as `failsafe`)
TEXT_MAX = 200  # characters of an event text kept (a STATUSTEXT holds 50)
RUN_MAX = 32  # characters of a publisher run id (8 hex digits)
SEQ_MAX = 0xFFFFFFFF  # sequence numbers are u32 on the record; the JSON ones likewise
TIME_MAX = 1e12  # |t| of service monotonic time and UNIX wall time, s
VALUE_MAX = 1e9  # |x| of any other float a record or estimate carries
KNOWN_MODES = range(5)  # off, depth-simple, depth-precise, altitude, formation (service Mode)
_FLAG_BITS = 0x0F
_LINK_BITS = 0x1F


class SchemaError(ValueError):
    """A payload that is not a telemetry record or event of a known schema version.

    `reason` is a short word the console counts refusals by (version, size, json, field,
    range, name, key).
    """

    def __init__(self, message: str, reason: str = "field") -> None:
        super().__init__(message)
        self.reason = reason


def clean_text(text: str, limit: int) -> str:
    """`text` without control or format characters (a terminal would act on them: ESC
    sequences, bidi overrides), cut to `limit` characters with a trailing `…`."""
    out = "".join("\ufffd" if unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Zl", "Zp")
                  else ch for ch in text[:limit + 1])
    return out if len(out) <= limit else out[:limit - 1] + "…"


def _reject_constant(name: str) -> float:
    raise SchemaError(f"non-finite number {name} in JSON", "range")


def _finite_float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise SchemaError(f"number {text[:20]} out of range", "range")
    return v


def loads_strict(payload: bytes, limit: int = JSON_PAYLOAD_MAX) -> object:
    """JSON of at most `limit` bytes with finite numbers only (no NaN, Infinity, 1e400)."""
    if len(payload) > limit:
        raise SchemaError(f"payload of {len(payload)} bytes; at most {limit}", "size")
    try:
        return json.loads(payload, parse_constant=_reject_constant, parse_float=_finite_float)
    except SchemaError:
        raise
    except (ValueError, RecursionError) as exc:  # includes UnicodeDecodeError, huge ints
        raise SchemaError(f"not JSON: {str(exc)[:80]}", "json") from None


def _field(d: dict[str, object], name: str) -> object:
    if name not in d:
        raise SchemaError(f"missing field {name!r}", "field")
    return d[name]


def _int(d: dict[str, object], name: str, lo: int, hi: int) -> int:
    """The integer field `name` in [lo, hi] (a bool or a float is refused)."""
    v = _field(d, name)
    if isinstance(v, bool) or not isinstance(v, int):
        raise SchemaError(f"field {name!r} must be an integer", "field")
    if not lo <= v <= hi:
        raise SchemaError(f"field {name!r} = {str(v)[:20]} outside [{lo}, {hi}]", "range")
    return v


def _num(d: dict[str, object], name: str, limit: float, nullable: bool = False) -> float:
    """The number field `name` with |x| ≤ limit (null → NaN when `nullable`)."""
    v = _field(d, name)
    if v is None and nullable:
        return math.nan
    return _bounded(v, name, limit)


def _bounded(v: object, name: str, limit: float) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise SchemaError(f"field {name!r} must be a number", "field")
    if not abs(v) <= limit:  # ints beyond float range land here too (no OverflowError)
        raise SchemaError(f"field {name!r} outside ±{limit:g}", "range")
    return float(v)


def _text(d: dict[str, object], name: str, limit: int, default: str | None = None) -> str:
    v = d.get(name, default) if default is not None else _field(d, name)
    if not isinstance(v, str):
        raise SchemaError(f"field {name!r} must be a string", "field")
    return clean_text(v, limit)


def _object(payload: bytes, what: str) -> dict[str, object]:
    d = loads_strict(payload)
    if not isinstance(d, dict):
        raise SchemaError(f"not a fathom {what}: not a JSON object", "json")
    return d


def key(vehicle: str, what: str) -> str:
    """The Zenoh key of one vehicle's `telemetry`, `events`, `status`, `alive`, …"""
    return f"{KEY_PREFIX}/{vehicle}/{what}"


def vehicle_of(key_expr: str) -> str:
    """The vehicle segment of a `fathom/<vehicle>/…` key."""
    parts = str(key_expr).split("/")
    if len(parts) < 3 or parts[0] != KEY_PREFIX:
        raise SchemaError(f"not a fathom key: {key_expr[:80]!r}", "key")
    name = parts[1]
    if not name or len(name) > NAME_MAX or clean_text(name, NAME_MAX) != name:
        raise SchemaError(f"vehicle name {name[:NAME_MAX]!r} is not a printable name of at most "
                          f"{NAME_MAX} characters", "name")
    return name


@dataclass(slots=True)
class LinkHealth:
    """The service's view of its links when the record was made (for the operator)."""

    bits: int = 0  # LINK_* flags
    autopilot_age_s: float = math.nan  # since the last autopilot heartbeat
    gcs_age_s: float = math.nan  # since the last ground-station message

    def names(self) -> list[str]:
        """The names of the healthy links."""
        return [name for bit, name in LINK_NAMES.items() if self.bits & bit]


@dataclass(slots=True)
class TelemetrySample:
    """One state record as it crosses the wire; None values travel as NaN.

    Not frozen on purpose: a frozen dataclass's __init__ costs ~8 µs for these 24 fields,
    a third of the tick-side budget; treat instances as immutable all the same.
    """

    t: float  # service monotonic time (s)
    mode: int
    engaged: bool
    frame_altitude: bool  # the regulated quantity is altitude (else depth)
    depth: float | None  # last accepted depth measurement (m, down)
    altitude: float | None  # last accepted altitude measurement (m, up)
    depth_est: float | None  # ẑ
    altitude_est: float | None  # ĥ
    velocity: float | None  # ŵ heave velocity (m/s, down)
    delta: float | None  # δ̂ (m/s²)
    depth_std: float | None  # 1σ of ẑ
    r: float | None  # filtered reference in the regulated frame
    r_dot: float | None
    r_ddot: float | None
    target: float | None  # raw (clamped) setpoint
    thrust_n: float
    rpm_pct: float
    reasons: int  # service.core Reason bits
    estimate_healthy: bool = False
    altitude_healthy: bool = False
    depth_rejected: int = 0
    altitude_rejected: int = 0
    link: LinkHealth = field(default_factory=LinkHealth)
    seq: int = 0  # set by the publisher (counts records offered)


def _f(v: float | None) -> float:
    return math.nan if v is None else v


def _opt(v: float) -> float | None:
    return None if math.isnan(v) else v


def encode_record(s: TelemetrySample, seq: int) -> bytes:
    """The 84-byte wire form of one sample with its sequence number."""
    flags = ((ENGAGED if s.engaged else 0) | (FRAME_ALTITUDE if s.frame_altitude else 0)
             | (ESTIMATE_HEALTHY if s.estimate_healthy else 0)
             | (ALTITUDE_HEALTHY if s.altitude_healthy else 0))
    return _RECORD.pack(
        SCHEMA_VERSION, flags, s.mode & 0xFF, s.link.bits & 0xFF, seq & 0xFFFFFFFF, s.t,
        _f(s.depth), _f(s.altitude), _f(s.depth_est), _f(s.altitude_est), _f(s.velocity),
        _f(s.delta), _f(s.depth_std), _f(s.r), _f(s.r_dot), _f(s.r_ddot), _f(s.target),
        s.thrust_n, s.rpm_pct, s.reasons & 0xFFFFFFFF, min(s.depth_rejected, 0xFFFF),
        min(s.altitude_rejected, 0xFFFF), s.link.autopilot_age_s, s.link.gcs_age_s)


def decode_record(payload: bytes) -> TelemetrySample:
    """A sample from its wire form; refuses unknown versions, wrong sizes, unknown modes or
    flag bits, a time that is not finite and floats that are infinite or beyond ±VALUE_MAX
    (NaN is "unknown" and stays allowed)."""
    if len(payload) < 1 or payload[0] != SCHEMA_VERSION:
        got = payload[0] if payload else None
        raise SchemaError(f"telemetry schema version {got!r}; this build reads "
                          f"{SCHEMA_VERSION}", "version")
    if len(payload) != RECORD_BYTES:
        raise SchemaError(f"telemetry record of {len(payload)} bytes; expected {RECORD_BYTES}",
                          "size")
    fields = _RECORD.unpack(payload)
    (_, flags, mode, links, seq, t, depth, altitude, z_hat, h_hat, w_hat, delta, z_std, r,
     r_dot, r_ddot, target, thrust, rpm, reasons, z_rej, h_rej, ap_age, gcs_age) = fields
    if not abs(t) <= TIME_MAX:
        raise SchemaError(f"telemetry time {t!r} not finite or beyond ±{TIME_MAX:g}", "range")
    if mode not in KNOWN_MODES or flags & ~_FLAG_BITS or links & ~_LINK_BITS:
        raise SchemaError(f"telemetry mode {mode}, flags {flags:#x} or links {links:#x} "
                          f"unknown", "range")
    for v in (*fields[6:19], ap_age, gcs_age):
        if abs(v) > VALUE_MAX:  # NaN compares False: allowed
            raise SchemaError(f"telemetry value {v!r} beyond ±{VALUE_MAX:g}", "range")
    return TelemetrySample(
        t=t, mode=mode, engaged=bool(flags & ENGAGED),
        frame_altitude=bool(flags & FRAME_ALTITUDE), depth=_opt(depth),
        altitude=_opt(altitude), depth_est=_opt(z_hat), altitude_est=_opt(h_hat),
        velocity=_opt(w_hat), delta=_opt(delta), depth_std=_opt(z_std), r=_opt(r),
        r_dot=_opt(r_dot), r_ddot=_opt(r_ddot), target=_opt(target), thrust_n=thrust,
        rpm_pct=rpm, reasons=reasons, estimate_healthy=bool(flags & ESTIMATE_HEALTHY),
        altitude_healthy=bool(flags & ALTITUDE_HEALTHY), depth_rejected=z_rej,
        altitude_rejected=h_rej, link=LinkHealth(links, ap_age, gcs_age), seq=seq)


def record_dict(s: TelemetrySample) -> dict[str, object]:
    """A JSON-ready view of a sample (console snapshots and recordings); NaN becomes null."""
    out: dict[str, object] = {}
    for name in TelemetrySample.__slots__:
        v = getattr(s, name)
        if isinstance(v, LinkHealth):
            out["links"] = v.names()
            out["autopilot_age_s"] = _json_float(v.autopilot_age_s)
            out["gcs_age_s"] = _json_float(v.gcs_age_s)
        else:
            out[name] = _json_float(v) if isinstance(v, float) else v
    return out


def _json_float(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else round(v, 6)


@dataclass(frozen=True, slots=True)
class EventMessage:
    """One operator event on the wire: numbered by the publisher so gaps and order show."""

    seq: int
    t: float  # service monotonic time (s)
    wall: float  # UNIX time when published (s), for the shore's log
    code: str
    text: str
    severity: int  # syslog / MAV_SEVERITY
    run: str = ""  # the publisher's run id: seq restarts at 0 with each new run


def encode_event(e: EventMessage) -> bytes:
    """Compact JSON: {"v", "r", "n", "t", "w", "c", "x", "s"}."""
    return json.dumps({"v": SCHEMA_VERSION, "r": e.run, "n": e.seq, "t": round(e.t, 3),
                       "w": round(e.wall, 3), "c": e.code, "x": e.text, "s": e.severity},
                      separators=(",", ":"), ensure_ascii=False).encode()


def decode_event(payload: bytes) -> EventMessage:
    """An event from its JSON; refuses unknown versions, missing fields, wrong types,
    non-finite or out-of-range numbers and payloads over JSON_PAYLOAD_MAX bytes; the code and
    text come back cleaned of control characters and cut to CODE_MAX / TEXT_MAX."""
    d = _object(payload, "event")
    if d.get("v") != SCHEMA_VERSION:
        raise SchemaError(f"event schema version {str(d.get('v'))[:20]}; "
                          f"this build reads {SCHEMA_VERSION}", "version")
    return EventMessage(_int(d, "n", 0, SEQ_MAX), _num(d, "t", TIME_MAX),
                        _num(d, "w", TIME_MAX), _text(d, "c", CODE_MAX),
                        _text(d, "x", TEXT_MAX), _int(d, "s", 0, 7),
                        _text(d, "r", RUN_MAX, default=""))


def event_dict(e: EventMessage) -> dict[str, object]:
    """A JSON-ready view of an event with readable keys."""
    return {"seq": e.seq, "run": e.run, "t": e.t, "wall": e.wall, "code": e.code,
            "text": e.text, "severity": e.severity}


IDENTIFIED = ("alpha", "beta", "gamma", "delta")  # the heave-model parameters, wire order


@dataclass(frozen=True, slots=True)
class IdentificationMessage:
    """The online identifier's latest estimate of α, β, γ, δ and its confidence, on the wire.

    Numbered by the publisher (per run) like the records, so a console sees lost ones.
    Non-finite values travel as JSON null and come back as NaN.
    """

    seq: int
    t: float  # service monotonic time of the estimate (s)
    theta: tuple[float, float, float, float]  # α, β, γ, δ
    stderr: tuple[float, float, float, float]  # their 1σ
    confident: tuple[bool, bool, bool, bool]  # 2σ inside the parameter's drift threshold
    drift: float  # largest deviation of a confident parameter, in thresholds (1 = threshold)
    drifting: bool  # a drift event is standing (raised, not yet cleared)
    rows: int  # regression rows taken
    data_s: float  # seconds of accepted rows
    run: str = ""  # the publisher's run id: seq restarts at 0 with each new run


def _sig(v: float) -> float | None:
    """A float rounded to 6 significant digits for JSON; NaN/inf become null."""
    return float(f"{v:.6g}") if math.isfinite(v) else None


def _mask(flags: tuple[bool, ...]) -> int:
    """Bit i set where flags[i]."""
    return sum(1 << i for i, f in enumerate(flags) if f)


def encode_identification(m: IdentificationMessage) -> bytes:
    """Compact JSON: {"v", "r", "n", "t", "p", "e", "c", "d", "f", "k", "s"} (~150 bytes)."""
    return json.dumps({"v": IDENTIFICATION_VERSION, "r": m.run, "n": m.seq, "t": round(m.t, 3),
                       "p": [_sig(x) for x in m.theta], "e": [_sig(x) for x in m.stderr],
                       "c": _mask(m.confident), "d": _sig(m.drift), "f": m.drifting,
                       "k": m.rows, "s": round(m.data_s, 1)},
                      separators=(",", ":")).encode()


def _four(d: dict[str, object], name: str) -> tuple[float, float, float, float]:
    """The 4-element float list `name` (null → NaN); SchemaError for any other shape."""
    v = _field(d, name)
    if not isinstance(v, list) or len(v) != len(IDENTIFIED):
        raise SchemaError(f"identification field {name!r} must list {len(IDENTIFIED)} values")
    a, b, c, e = (math.nan if x is None else _bounded(x, name, VALUE_MAX) for x in v)
    return a, b, c, e


def decode_identification(payload: bytes) -> IdentificationMessage:
    """An estimate from its JSON; refuses unknown versions, missing fields, wrong shapes and
    types, out-of-range numbers and payloads over JSON_PAYLOAD_MAX bytes."""
    try:
        d = loads_strict(payload)
    except SchemaError as exc:
        raise SchemaError(f"not a fathom identification estimate: {exc}", exc.reason) from None
    if not isinstance(d, dict) or d.get("v") != IDENTIFICATION_VERSION:
        got = d.get("v") if isinstance(d, dict) else None
        raise SchemaError(f"identification schema version {str(got)[:20]}; "
                          f"this build reads {IDENTIFICATION_VERSION}", "version")
    try:
        mask = _int(d, "c", 0, (1 << len(IDENTIFIED)) - 1)
        c0, c1, c2, c3 = (bool(mask >> i & 1) for i in range(len(IDENTIFIED)))
        drifting = _field(d, "f")
        if not isinstance(drifting, bool):
            raise SchemaError("field 'f' must be true or false")
        return IdentificationMessage(
            _int(d, "n", 0, SEQ_MAX), _num(d, "t", TIME_MAX), _four(d, "p"), _four(d, "e"),
            (c0, c1, c2, c3), _num(d, "d", VALUE_MAX, nullable=True), drifting,
            _int(d, "k", 0, 1 << 53), _num(d, "s", VALUE_MAX), _text(d, "r", RUN_MAX, ""))
    except SchemaError as exc:
        raise SchemaError(f"not a fathom identification estimate: {exc}", exc.reason) from None


def identification_dict(m: IdentificationMessage) -> dict[str, object]:
    """A JSON-ready view with readable keys, shaped like the status queryable's
    `identification` (per parameter: value, stderr, confident)."""
    out: dict[str, object] = {"seq": m.seq, "run": m.run, "t": m.t}
    for i, name in enumerate(IDENTIFIED):
        out[name] = {"value": _sig(m.theta[i]), "stderr": _sig(m.stderr[i]),
                     "confident": m.confident[i]}
    out.update({"drift": _sig(m.drift), "drifting": m.drifting, "rows": m.rows,
                "data_s": m.data_s})
    return out


# -- fathom/<vehicle>/formation (issue #17, docs/formation.md) -------------------------------
FORMATION_VERSION = 1  # fathom/<vehicle>/formation: versioned on its own
PLAN_FIELDS = ("r", "r_dot", "r_ddot", "p", "p_dot", "p_ddot", "target", "max_speed_mps",
               "max_accel_mps2", "smoothing_s", "dt")  # the wire order of a plan
LIMIT_FIELDS = ("speed_pos", "speed_neg", "accel_pos", "accel_neg", "brake_pos", "brake_neg",
                "drag_linear", "drag_quad")  # the wire order of a plan's per-direction limits


@dataclass(frozen=True, slots=True)
class FormationMessage:
    """One vehicle's formation state: its reference as a plan a follower can roll forward,
    stamped with its wall clock, and what a follower must know to trust it."""

    seq: int
    wall: float  # UNIX time when the plan stood (s): the follower measures delay on it
    frame_altitude: bool  # the plan is in altitude (else depth)
    plan: tuple[float, ...]  # PLAN_FIELDS
    z: float  # the depth estimate (m)
    floor: float | None  # the believed floor depth (m), None while unknown
    engaged: bool
    failsafe: int  # latched failsafe Reason bits
    holding: bool  # in formation and holding: its own leader is lost
    leader: str = ""  # whom it follows ("" none)
    chain: tuple[str, ...] = ()  # the leaders upstream, nearest first
    error: float | None = None  # its own offset error (estimate − desired, m) while it follows
    run: str = ""  # the publisher's run id: seq restarts at 0 with each new run
    # LIMIT_FIELDS in the plan's frame: what its reference really runs within per direction
    # (None: an older publisher; max_speed_mps and max_accel_mps2 hold both ways)
    limits: tuple[float, ...] | None = None


def encode_formation(m: FormationMessage) -> bytes:
    """Compact JSON: {"v", "r", "n", "w", "a", "p", "z", "f", "e", "x", "h", "l", "c", "o"}
    and "q" (the plan's per-direction limits) when known."""
    d: dict[str, object] = {
        "v": FORMATION_VERSION, "r": m.run, "n": m.seq, "w": round(m.wall, 4),
        "a": m.frame_altitude, "p": [_sig(x) for x in m.plan],
        "z": _sig(m.z), "f": None if m.floor is None else _sig(m.floor),
        "e": m.engaged, "x": m.failsafe, "h": m.holding, "l": m.leader, "c": list(m.chain),
        "o": None if m.error is None else _sig(m.error)}
    if m.limits is not None:
        d["q"] = [_sig(x) for x in m.limits]
    return json.dumps(d, separators=(",", ":"), ensure_ascii=False).encode()


def _limits(d: dict[str, object]) -> tuple[float, ...] | None:
    """The optional "q" of a formation message: LIMIT_FIELDS, speeds and accelerations
    positive, drag terms not negative (absent or null: an older publisher)."""
    q = d.get("q")
    if q is None:
        return None
    if not isinstance(q, list) or len(q) != len(LIMIT_FIELDS):
        raise SchemaError(f"formation field 'q' must list {len(LIMIT_FIELDS)} numbers")
    values = tuple(_bounded(x, "q", VALUE_MAX) for x in q)
    if not all(v > 0.0 for v in values[:6]) or not all(v >= 0.0 for v in values[6:]):
        raise SchemaError("formation plan limits must be positive", "range")
    return values


def _flag(d: dict[str, object], name: str) -> bool:
    v = _field(d, name)
    if not isinstance(v, bool):
        raise SchemaError(f"field {name!r} must be true or false")
    return v


def _names(d: dict[str, object], name: str, most: int) -> tuple[str, ...]:
    v = _field(d, name)
    if not isinstance(v, list) or len(v) > most or not all(isinstance(x, str) for x in v):
        raise SchemaError(f"field {name!r} must list at most {most} names")
    return tuple(clean_text(x, NAME_MAX) for x in v)


def formation_dict(m: FormationMessage) -> dict[str, object]:
    """A JSON-ready view with readable keys (console snapshots and recordings)."""
    return {"seq": m.seq, "run": m.run, "wall": m.wall,
            "frame": "altitude" if m.frame_altitude else "depth",
            "plan": dict(zip(PLAN_FIELDS, (_sig(x) for x in m.plan), strict=True)),
            "z": _sig(m.z), "floor": None if m.floor is None else _sig(m.floor),
            "engaged": m.engaged, "failsafe": m.failsafe, "holding": m.holding,
            "leader": m.leader, "chain": list(m.chain),
            "error": None if m.error is None else _sig(m.error),
            "limits": None if m.limits is None else dict(
                zip(LIMIT_FIELDS, (_sig(x) for x in m.limits), strict=True))}


def decode_formation(payload: bytes) -> FormationMessage:
    """A formation message from its JSON; refuses unknown versions, missing fields, wrong
    shapes and types, non-finite or out-of-range numbers and oversized payloads."""
    d = _object(payload, "formation message")
    if d.get("v") != FORMATION_VERSION:
        raise SchemaError(f"formation schema version {str(d.get('v'))[:20]}; this build "
                          f"reads {FORMATION_VERSION}", "version")
    plan = _field(d, "p")
    if not isinstance(plan, list) or len(plan) != len(PLAN_FIELDS):
        raise SchemaError(f"formation field 'p' must list {len(PLAN_FIELDS)} numbers")
    values = tuple(_bounded(x, "p", VALUE_MAX) for x in plan)
    if not all(v > 0.0 for v in values[7:9]) or values[9] < 0.0 or values[10] <= 0.0:
        raise SchemaError("formation plan limits must be positive", "range")
    floor = _field(d, "f")
    err = d.get("o")
    return FormationMessage(
        _int(d, "n", 0, SEQ_MAX), _num(d, "w", TIME_MAX), _flag(d, "a"), values,
        _num(d, "z", VALUE_MAX), None if floor is None else _bounded(floor, "f", VALUE_MAX),
        _flag(d, "e"), _int(d, "x", 0, SEQ_MAX), _flag(d, "h"), _text(d, "l", NAME_MAX),
        _names(d, "c", 16), None if err is None else _bounded(err, "o", VALUE_MAX),
        _text(d, "r", RUN_MAX, default=""), _limits(d))
