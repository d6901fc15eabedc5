"""Typed, documented settings fields and the validator that builds dataclasses from TOML tables.

Every settings field carries its allowed range (or choices) and a one-line doc in its
metadata, so validation errors, `docs/configuration.md` and the MAVLink parameter table are
all derived from one declaration.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration problem, said in one line: key path, value, and what is allowed."""


def num(default: float, lo: float, hi: float, doc: str, unit: str = "") -> Any:
    """A float field allowed in [lo, hi]."""
    return dataclasses.field(
        default=default, metadata={"lo": lo, "hi": hi, "doc": doc, "unit": unit})


def integer(default: int, lo: int, hi: int, doc: str, unit: str = "") -> Any:
    """An integer field allowed in [lo, hi]."""
    return dataclasses.field(
        default=default, metadata={"lo": lo, "hi": hi, "doc": doc, "unit": unit})


def choice(default: str, choices: tuple[str, ...], doc: str) -> Any:
    """A string field that must be one of `choices`."""
    return dataclasses.field(default=default, metadata={"choices": choices, "doc": doc})


def text(default: str, doc: str) -> Any:
    """A free string field."""
    return dataclasses.field(default=default, metadata={"doc": doc})


def flag(default: bool, doc: str) -> Any:
    """A boolean field."""
    return dataclasses.field(default=default, metadata={"doc": doc})


def strings(default: tuple[str, ...], doc: str) -> Any:
    """A list-of-strings field (stored as a tuple)."""
    return dataclasses.field(default=default, metadata={"doc": doc})


def section(cls: Callable[[], T], doc: str) -> Any:
    """A nested table."""
    return dataclasses.field(default_factory=cls, metadata={"doc": doc})


def _describe_allowed(meta: Mapping[str, Any], kind: str) -> str:
    if "choices" in meta:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    if "lo" in meta:
        return f"{kind} in [{meta['lo']}, {meta['hi']}]"
    return kind


def _fail(path: str, value: object, allowed: str) -> ConfigError:
    return ConfigError(f"{path}: got {value!r} ({type(value).__name__}); expected {allowed}")


def _convert(path: str, hint: Any, value: object, meta: Mapping[str, Any]) -> object:
    """Check one value against its declared type and bounds; return the typed value."""
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if not isinstance(value, Mapping):
            raise _fail(path, value, "a table")
        return build(hint, value, path)
    if hint is bool:
        if not isinstance(value, bool):
            raise _fail(path, value, "true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(path, value, _describe_allowed(meta, "an integer"))
        if "lo" in meta and not meta["lo"] <= value <= meta["hi"]:
            raise _fail(path, value, _describe_allowed(meta, "an integer"))
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _fail(path, value, _describe_allowed(meta, "a number"))
        f = float(value)
        if not math.isfinite(f) or ("lo" in meta and not meta["lo"] <= f <= meta["hi"]):
            raise _fail(path, value, _describe_allowed(meta, "a number"))
        return f
    if hint is str:
        if not isinstance(value, str):
            raise _fail(path, value, _describe_allowed(meta, "a string"))
        if "choices" in meta and value not in meta["choices"]:
            raise _fail(path, value, _describe_allowed(meta, "a string"))
        return value
    origin = typing.get_origin(hint)
    if origin is tuple:
        if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
            raise _fail(path, value, "a list of strings")
        return tuple(value)
    if origin in (typing.Union, types.UnionType):
        raise ConfigError(f"{path}: unsupported optional field type")  # never declared
    raise ConfigError(f"{path}: unsupported field type {hint!r}")


def build(cls: type[T], table: Mapping[str, object], path: str = "") -> T:
    """Build dataclass `cls` from a TOML table: unknown keys and bad values are errors."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for key in table:
        if key not in fields:
            where = f"{path}.{key}" if path else key
            allowed = ", ".join(sorted(fields))
            raise ConfigError(f"{where}: unknown key; allowed here: {allowed}")
    kwargs: dict[str, object] = {}
    for name, f in fields.items():
        if name in table:
            where = f"{path}.{name}" if path else name
            kwargs[name] = _convert(where, hints[name], table[name], f.metadata)
    return cls(**kwargs)


def validate_value(cls: type[Any], name: str, value: object, path: str = "") -> object:
    """Validate a single field of `cls` (used by runtime parameter sets)."""
    hints = typing.get_type_hints(cls)
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return _convert(f"{path}.{name}" if path else name, hints[name], value, f.metadata)


def iter_fields(cls: type[Any], path: str = "") -> typing.Iterator[
        tuple[str, dataclasses.Field[Any], Any]]:
    """Every leaf field of a settings tree, depth first: (key path, field, type hint)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        where = f"{path}.{f.name}" if path else f.name
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            yield from iter_fields(hint, where)
        else:
            yield where, f, hint


def to_table(obj: object) -> dict[str, object]:
    """A settings dataclass as nested plain tables (for writing TOML and digests)."""
    out: dict[str, object] = {}
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            out[f.name] = to_table(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out
