"""Which configuration changes `systemctl reload fathom` (SIGHUP) may apply in flight.

A reload re-reads the config file and compares it with the running settings key by key.
Gains, reference limits, observer noise and gating, safety limits and timeouts, the
ground-station telemetry rate, the setpoint-stream timeout and the log level apply at once
(the control core takes them bumplessly through `ControlCore.apply_settings`; they are the
same keys the ground station may set in flight as `FTH_*` parameters). Everything bound when
the process starts — the links and their URLs, MAVLink identities, the thruster sink and its
PWM mapping, the depth source and its pressure scale, the tick rate, the Zenoh session and
its record rate, the recorder, the online identifier, the state directory, and the vehicle's
believed physics — is refused with a reason and keeps its running value until the next
restart. A key nobody classified is refused too: unknown means unsafe.

A file that does not load (bad TOML, unknown key, value out of range, fields that are fatal
together — `config.settings.conflicts`) raises `ConfigError` before any of this runs; the
caller logs it and keeps the running configuration. So does a plan whose mix of applied and
kept values is fatal together.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from config.load import from_table, load
from config.schema import ConfigError, iter_fields, to_table
from config.settings import Settings

# (key or key prefix, why it cannot change in flight). An exact key on the safe list wins
# over a refused table (mavlink.telemetry_hz inside mavlink); otherwise refusals are checked
# before safe prefixes, so a specific refusal inside a safe table (observer.fusion) wins.
REFUSED: tuple[tuple[str, str], ...] = (
    ("observer.fusion", "changes the observer's state layout; restart to apply"),
    ("observer.drag_input", "the observer's prediction model is built at start; restart to "
                            "apply"),
    ("vehicle.name", "the vehicle id is the Zenoh key and identity; restart to apply"),
    ("vehicle.model", "the believed physics are built into the observer and the controllers "
                      "at start; change them on deck and restart"),
    ("vehicle.thrusters", "the thruster curve is built into the command map at start; change "
                          "it on deck and restart"),
    ("mavlink.autopilot_url", "links are opened at start; restart to apply"),
    ("mavlink.gcs_url", "links are opened at start; restart to apply"),
    ("mavlink.system_id", "MAVLink identity is fixed while the links are up; restart to apply"),
    ("mavlink.component_id", "MAVLink identity is fixed while the links are up; restart to "
                             "apply"),
    ("mavlink.autopilot_component_id", "MAVLink identity is fixed while the links are up; "
                                       "restart to apply"),
    ("mavlink.sink", "switching the thruster sink in flight would drop or double commands; "
                     "restart to apply"),
    ("mavlink.sink_system_id", "the sink's source id is fixed while the link is up; restart "
                               "to apply"),
    ("mavlink.throttle_channel", "moving thrust to another RC channel in flight would leave "
                                 "an override on the old one; restart to apply"),
    ("mavlink.pwm_neutral", "the PWM mapping would step the applied thrust; restart to apply"),
    ("mavlink.pwm_span", "the PWM mapping would step the applied thrust; restart to apply"),
    ("mavlink.depth_source", "switching the depth source in flight steps the measured depth; "
                             "restart at the surface to apply"),
    ("mavlink.water_density", "rescales the measured depth in flight; restart at the surface "
                              "to apply"),
    ("mavlink.gravity", "rescales the measured depth in flight; restart at the surface to "
                        "apply"),
    ("mavlink.sensor_rate_hz", "message rates are requested from the autopilot at start; "
                               "restart to apply"),
    ("mavlink.tick_hz", "the tick period is the loop's clock and the filters' sample time; "
                        "restart to apply"),
    ("mavlink.signing_key_file", "signing keys are loaded when the link opens; restart to "
                                 "apply"),
    ("mavlink.param_file", "the parameter store is opened at start; restart to apply"),
    ("telemetry.rate_hz", "the Zenoh publisher's decimation is set when it starts; restart to "
                          "apply"),
    ("telemetry", "the Zenoh session is opened at start; restart to apply"),
    ("recorder", "recording files are open; restart to apply"),
    ("identification", "the online identifier is set up at start; restart to apply"),
    ("service.state_dir", "persisted state is opened at start; restart to apply"),
    ("formation.enabled", "the formation link is opened at start; restart to apply"),
)

# Keys (or prefixes) whose new values the running service takes at once.
SAFE: tuple[str, ...] = (
    "observer",              # noise, gating and health limits are read every step
    "reference",             # speed and acceleration limits
    "controllers",           # gains, LQR weights, bumpless time, start-up default
    "safety",                # limits, timeouts and failsafe reactions
    "mavlink.telemetry_hz",  # NAMED_VALUE_FLOAT rate (the GCS services re-read it per tick)
    "mavlink.setpoint_timeout_s",  # stale setpoint stream (read per message; FTH_SP_TMO)
    "service.log_level",
    "formation",             # leader, offset, frame, limits: read every tick (not `enabled`)
)


def _matches(key: str, prefix: str) -> bool:
    return key == prefix or key.startswith(prefix + ".")


def refusal(key: str) -> str | None:
    """Why `key` cannot change in flight, or None when it may."""
    if key in SAFE:
        return None
    for prefix, reason in REFUSED:
        if _matches(key, prefix):
            return reason
    if any(_matches(key, p) for p in SAFE):
        return None
    return "not known to be safe in flight; restart to apply"


@dataclass(frozen=True)
class Change:
    """One key whose value differs between the running and the re-read configuration."""

    key: str
    old: object
    new: object

    def __str__(self) -> str:
        return f"{self.key}: {self.old!r} -> {self.new!r}"


def diff(old: Settings, new: Settings) -> list[Change]:
    """Every leaf key whose value differs, in declaration order."""
    a, b = _flat(old), _flat(new)
    return [Change(k, a[k], b[k]) for k in a if a[k] != b[k]]


def _flat(settings: Settings) -> dict[str, object]:
    table = to_table(settings)
    out: dict[str, object] = {}
    for key, _field, _hint in iter_fields(Settings):
        node: object = table
        for part in key.split("."):
            assert isinstance(node, dict)
            node = node[part]
        out[key] = node
    return out


def _set(table: dict[str, object], key: str, value: object) -> None:
    parts = key.split(".")
    node = table
    for part in parts[:-1]:
        child = node[part]
        assert isinstance(child, dict)
        node = child
    node[parts[-1]] = list(value) if isinstance(value, tuple) else value


def plan_reload(old: Settings, new: Settings) -> tuple[Settings, list[str]]:
    """The settings to run with after a reload, and one line per refused change.

    The result is `old` with every safe change of `new` applied; each refused change keeps
    its running value and is reported as `"key: old -> new refused: reason"`. The mix is
    checked together like a file: when a change that applies conflicts with the running
    value of one that does not, the whole reload is refused (`ConfigError`).
    """
    table = to_table(old)
    refused: list[str] = []
    for change in diff(old, new):
        why = refusal(change.key)
        if why is None:
            _set(table, change.key, change.new)
        else:
            refused.append(f"{change} refused: {why}")
    try:
        planned = from_table(table)
    except ConfigError as exc:
        raise ConfigError(f"the changes that apply in flight do not fit the running values "
                          f"of those that need a restart: {exc}") from None
    return planned, refused


def applied(old: Settings, planned: Settings) -> list[str]:
    """One line per change a plan applied (for the reload log record)."""
    return [str(c) for c in diff(old, planned)]


def reload_file(path: str | Path, running: Settings) -> tuple[Settings, list[str], list[str]]:
    """Re-read `path` and plan against `running`: (settings, applied, refused).

    Raises `ConfigError` when the file does not load; the running settings then stay.
    """
    planned, refused = plan_reload(running, load(path))
    return planned, applied(running, planned), refused
