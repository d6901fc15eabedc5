"""Dotted overrides written into a TOML config file in place, keeping its comments, order and
layout (a tomlkit round-trip, not a rewrite): what `fathom identify --write-config` and
`fathom gains --write` do to the vehicle's profile. Validated as a whole before the atomic
write, so a file is never left holding a configuration that does not load."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import tomlkit
from tomlkit.exceptions import TOMLKitError

from config.load import atomic_write, from_table
from config.schema import ConfigError
from config.settings import Settings


def update_file(path: str | os.PathLike[str], overrides: Mapping[str, object]) -> Settings:
    """Set each dotted key (`vehicle.model.beta`) in the file, creating the tables it needs;
    every other line stays as it was. The settings the file now holds."""
    p = Path(path)
    try:
        doc = tomlkit.parse(p.read_text(encoding="utf-8") if p.exists() else "")
    except (OSError, TOMLKitError) as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    for dotted, value in overrides.items():
        *tables, key = dotted.split(".")
        node: Any = doc
        for part in tables:
            if part not in node:
                node[part] = tomlkit.table()
            node = node[part]
        node[key] = value
    settings = from_table(doc.unwrap())
    atomic_write(p, tomlkit.dumps(doc))
    return settings
