"""Which control core runs: the mypyc-compiled one, or the same sources as pure Python.

The modules in COMPILED are typed Python that `setup.py` also compiles with mypyc into C
extensions next to the sources (issue #14: the tick's budget); the build writes the sources'
digest to `native.json`. Python imports an extension before its `.py`, so an extension built
from older sources would run stale code after an edit: `choose()` (called by config's
`__init__`, before any compiled module loads) compares the digest and, when it differs, when
the build made none, or when FATHOM_PURE=1, loads every module of the set from its source —
all or none, because compiled modules reach into each other's classes natively.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from pathlib import Path
from types import ModuleType

COMPILED: tuple[str, ...] = (
    "config.frozen", "config.types", "config.vehicle",
    "service.core.controllers", "service.core.envelope", "service.core.excitation",
    "service.core.formation", "service.core.governor", "service.core.modes",
    "service.core.monitors", "service.core.observer", "service.core.profile",
    "service.core.reference", "service.core.state", "service.core.tick",
)
GROUP = "service.core.native"  # the compiled set's shared library: service/core/native__mypyc*.so
ROOT = Path(__file__).resolve().parent.parent
MANIFEST = Path(__file__).with_name("native.json")
PURE_ENV = "FATHOM_PURE"

_status: str | None = None  # chosen once per process


def source(module: str) -> Path:
    """The `.py` file of a module of the set."""
    return ROOT.joinpath(*module.split(".")).with_suffix(".py")


def digest() -> str:
    """SHA-256 over the set's sources, in order: what a build was made from."""
    h = hashlib.sha256()
    for module in COMPILED:
        h.update(module.encode() + b"\0" + source(module).read_bytes() + b"\0")
    return h.hexdigest()


def built() -> list[Path]:
    """The set's extension files present beside the sources."""
    found = []
    for module in COMPILED:
        stem = source(module).with_suffix("")
        found += [p for s in importlib.machinery.EXTENSION_SUFFIXES
                  if (p := stem.with_name(stem.name + s)).exists()]
    return found


def _pure_reason(found: list[Path]) -> str | None:
    """Why the sources must run, given the extensions `found` (None: they are the sources,
    compiled)."""
    if os.environ.get(PURE_ENV, "") not in ("", "0"):
        return f"{PURE_ENV} is set"
    if len(found) < len(COMPILED):
        return "not compiled (no C compiler at install, or FATHOM_PURE=1 when built)"
    try:
        made_from = json.loads(MANIFEST.read_text(encoding="utf-8"))["digest"]
    except (OSError, ValueError, KeyError, TypeError):
        return f"compiled, but {MANIFEST.name} is missing or unreadable: running the sources"
    if made_from != digest():
        return ("compiled from older sources: running the sources "
                "(`pip install -e .` rebuilds)")
    return None


class _SourceFinder(importlib.abc.MetaPathFinder):
    """Finds the modules of the set as their `.py` sources, ahead of their extensions."""

    def find_spec(self, fullname: str, path: Sequence[str] | None,
                  target: ModuleType | None = None) -> ModuleSpec | None:
        """The source's spec for a module of the set; None lets the usual finders answer."""
        if fullname not in COMPILED:
            return None
        return importlib.util.spec_from_file_location(fullname, source(fullname))


def choose() -> str:
    """Pick the core once per process, before any module of the set loads (config's
    `__init__` calls this first, and every module of the set imports config); the choice."""
    global _status
    if _status is None:
        found = built()
        reason = _pure_reason(found)
        if reason is None:
            _status = "compiled (mypyc)"
        else:
            if found:  # extensions beside the sources would be imported first: go around them
                sys.meta_path.insert(0, _SourceFinder())
            _status = f"pure Python: {reason}"
    return _status


def status() -> str:
    """Which core this process runs, in words (`fathom --version` prints it)."""
    return choose()


def write_manifest(path: Path = MANIFEST) -> None:
    """Record the digest of the sources a build compiled (setup.py calls this)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"digest": digest(), "modules": list(COMPILED)}) + "\n",
                        encoding="utf-8")
