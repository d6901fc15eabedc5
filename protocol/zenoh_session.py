"""Zenoh session configuration from the `[telemetry]` settings (mode, endpoints, lease, TLS, auth).

The publisher on the vehicle and the shore console build their session config here, so both
ends of the radio agree on lease, reconnection and security. The JSON5 keys are those of
zenoh 1.10's DEFAULT_CONFIG (`transport/link/tx/lease`, `connect/retry`, `transport/auth/…`).
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from config.schema import ConfigError
from config.settings import TelemetrySettings

KEEP_ALIVES_PER_LEASE = 4  # zenoh's default: a keep-alive every lease/4


def _put(conf: zenoh.Config, key: str, value: object) -> None:
    conf.insert_json5(key, json.dumps(value))


def read_password(path: str) -> str:
    """The zenoh password from its file (first line); a missing file is a config error."""
    try:
        return Path(path).read_text(encoding="utf-8").splitlines()[0].strip()
    except (OSError, IndexError) as exc:
        raise ConfigError(f"telemetry.password_file: cannot read {path!r}: {exc}") from None


def session_config(t: TelemetrySettings, *, mode: str | None = None,
                   listen: Sequence[str] | None = None,
                   connect: Sequence[str] | None = None) -> zenoh.Config:
    """A zenoh.Config for these settings; `mode`/`listen`/`connect` override the file's."""
    conf = zenoh.Config()
    _put(conf, "mode", mode or t.mode)
    _put(conf, "listen/endpoints", list(t.listen if listen is None else listen))
    _put(conf, "connect/endpoints", list(t.connect if connect is None else connect))
    # A peer never fails at open because the other end is not up yet (the radio may be down
    # at boot): it keeps retrying in the background, quickly enough to recover soon after a
    # cut. (A client cannot open without a router; the publisher retries the open itself.)
    _put(conf, "connect/exit_on_failure", False)
    retry = {"period_init_ms": 250, "period_max_ms": int(t.retry_max_s * 1000),
             "period_increase_factor": 2}
    _put(conf, "connect/retry", retry)
    _put(conf, "listen/retry", retry)
    _put(conf, "scouting/multicast/enabled", t.scouting)
    _put(conf, "transport/link/tx/lease", int(t.lease_s * 1000))
    _put(conf, "transport/link/tx/keep_alive", KEEP_ALIVES_PER_LEASE)
    # A handshake stuck behind TCP's SYN back-off after a cut is abandoned after one lease
    # (at least 3 s) and retried afresh, instead of zenoh's default 10 s.
    _put(conf, "transport/unicast/open_timeout", int(max(t.lease_s, 3.0) * 1000))
    _put(conf, "timestamping/enabled", True)  # the events cache orders by timestamp
    if any(binds_port_zero(ep) for ep in (t.listen if listen is None else listen)):
        # the OS picks the port; zenoh tells which only through its admin space (read-only)
        _put(conf, "adminspace", {"enabled": True, "permissions": {"read": True,
                                                                   "write": False}})
    tls: dict[str, object] = {}
    if t.tls_root_ca:
        tls["root_ca_certificate"] = t.tls_root_ca
    if t.tls_cert and t.tls_key:
        tls.update(listen_certificate=t.tls_cert, listen_private_key=t.tls_key,
                   connect_certificate=t.tls_cert, connect_private_key=t.tls_key)
    elif t.tls_cert or t.tls_key:
        raise ConfigError("telemetry.tls_cert/tls_key: set both or neither")
    if t.tls_mtls:
        if not (t.tls_cert and t.tls_root_ca):
            raise ConfigError("telemetry.tls_mtls: needs tls_cert, tls_key and tls_root_ca")
        tls["enable_mtls"] = True
    for k, v in tls.items():
        _put(conf, f"transport/link/tls/{k}", v)
    if t.user or t.password_file:
        if not (t.user and t.password_file):
            raise ConfigError("telemetry.user/password_file: set both or neither")
        _put(conf, "transport/auth/usrpwd/user", t.user)
        _put(conf, "transport/auth/usrpwd/password", read_password(t.password_file))
    if t.auth_dictionary_file:
        _put(conf, "transport/auth/usrpwd/dictionary_file", t.auth_dictionary_file)
    return conf


def latest_value_publisher(session: zenoh.Session, key_expr: str,
                           encoding: zenoh.Encoding) -> zenoh.Publisher:
    """A publisher whose newest value is all that matters (records, estimates, formation
    states): best effort, congestion DROP (a full queue drops rather than waits), priority
    DATA, express."""
    return session.declare_publisher(
        key_expr, encoding=encoding, congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.DATA, reliability=zenoh.Reliability.BEST_EFFORT, express=True)


def put_counted(pub: zenoh.Publisher, payload: bytes, what: str,
                log: logging.Logger) -> bool:
    """Put `payload`; a refusal (zenoh raises ZError) is logged and returns False, so a
    worker thread never dies of one and its caller counts it."""
    try:
        pub.put(payload)
    except Exception as exc:  # zenoh raises ZError; never let the worker die
        log.warning("%s put failed: %s", what, exc)
        return False
    return True


def release(session: zenoh.Session | None, entities: Sequence[Any]) -> None:
    """Undeclare `entities` in order (None ones skipped), then close `session`; whatever
    zenoh raises on the way is ignored (closing must finish)."""
    for obj in entities:
        if obj is not None:
            with contextlib.suppress(Exception):
                obj.undeclare()
    if session is not None:
        with contextlib.suppress(Exception):
            session.close()  # type: ignore[no-untyped-call]


def binds_port_zero(endpoint: str) -> bool:
    """Whether a listen endpoint (`tcp/127.0.0.1:0`, `tls/[::1]:0#iface=lo`) lets the OS pick
    its port."""
    address = endpoint.split("#", 1)[0].split("?", 1)[0]
    return address.rpartition(":")[2] == "0"


def listening(session: zenoh.Session, timeout_s: float = 2.0) -> list[str]:
    """The endpoints `session` listens on, with the ports the OS picked: read from zenoh's
    admin space, which `session_config` enables when a listen endpoint asks for port 0
    (zenoh's Python API has no other way to tell); [] when the admin space is off."""
    zid = str(session.zid())
    for reply in session.get(f"@/{zid}/*", timeout=timeout_s):
        if reply.ok is None:
            continue
        with contextlib.suppress(ValueError, UnicodeDecodeError):
            d = json.loads(reply.ok.payload.to_bytes())
            if isinstance(d, dict) and isinstance(d.get("locators"), list):
                return [str(x) for x in d["locators"]]
    return []
