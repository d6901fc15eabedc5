"""Load, override, digest and write Fathom settings files (TOML)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from config.schema import ConfigError, build, to_table
from config.settings import Settings, check_together

DEFAULT_CONFIG = Path(__file__).with_name("medusa.toml")


def from_table(table: Mapping[str, object]) -> Settings:
    """Settings from plain tables, each field checked alone and all together: the one way a
    file, `--set`, a parameter set, the persisted parameters or a reload become settings."""
    return check_together(build(Settings, table))


def parse(text: str, source: str = "<config>") -> Settings:
    """Settings from TOML text; every problem is a one-line `ConfigError`."""
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    return from_table(table)


def load(path: str | os.PathLike[str] | None = None) -> Settings:
    """Settings from a TOML file (the shipped Medusa profile when `path` is None)."""
    p = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read config: {exc.strerror}") from None
    return parse(text, str(p))


def with_overrides(settings: Settings, overrides: Mapping[str, object]) -> Settings:
    """A copy of `settings` with dotted key paths replaced, validated like the file itself."""
    table = to_table(settings)
    for dotted, value in overrides.items():
        node: dict[str, Any] = table
        parts = dotted.split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if not isinstance(child, dict):
                raise ConfigError(f"{dotted}: unknown key")
            node = child
        if parts[-1] not in node:
            raise ConfigError(f"{dotted}: unknown key")
        node[parts[-1]] = value
    return from_table(table)


def digest(settings: Settings) -> str:
    """A short stable fingerprint of the effective settings (shown in status)."""
    blob = json.dumps(to_table(settings), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write non-finite number {v!r}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps(table: Mapping[str, object], prefix: str = "") -> str:
    """Plain nested tables as TOML text: each table's scalars under its header, then its
    sub-tables."""
    scalars = [f"{k} = {_toml_value(v)}" for k, v in table.items() if not isinstance(v, Mapping)]
    parts = []
    if prefix:
        parts.append("\n".join([f"[{prefix}]", *scalars]))
    elif scalars:
        parts.append("\n".join(scalars))
    for key, value in table.items():
        if isinstance(value, Mapping):
            parts.append(dumps(value, f"{prefix}.{key}" if prefix else key))
    return "\n\n".join(parts)


def atomic_write(path: str | os.PathLike[str], data: str) -> None:
    """Write a file so that a crash leaves either the old or the new content, never a mix."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
        dir_fd = os.open(p.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
