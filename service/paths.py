"""The files a command is given, checked before it starts (issue #15).

A missing or unreadable input file, or an output into a folder that does not exist, is a usage
error: the command says so in one line and exits 2 before doing any work. No command creates a
folder for an output path it was given (a typo would scatter files, `/nonexistent/dir` would
be made as root); only a folder a command owns, such as `fathom demo --out`, is created.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path


def input_problem(path: str | os.PathLike[str]) -> str | None:
    """What keeps `path` from being read as an input file, or None."""
    p = Path(path)
    if not p.exists():
        return f"{p}: no such file"
    if p.is_dir():
        return f"{p}: is a folder, not a file"
    if not os.access(p, os.R_OK):
        return f"{p}: cannot read it (permission denied)"
    return None


def output_problem(path: str | os.PathLike[str]) -> str | None:
    """What keeps `path` from being written as an output file, or None."""
    p = Path(path)
    folder = p.parent
    if p.is_dir():
        return f"{p}: is a folder; give a file name"
    if not folder.is_dir():
        return f"{p}: no folder {folder} (create it first)"
    if not os.access(folder, os.W_OK | os.X_OK):
        return f"{p}: cannot write in {folder} (permission denied)"
    return None


def first_problem(inputs: Iterable[str | os.PathLike[str] | None] = (),
                  outputs: Iterable[str | os.PathLike[str] | None] = ()) -> str | None:
    """The first problem of the given inputs, then outputs (None entries are skipped)."""
    for path in inputs:
        if path is not None and (why := input_problem(path)):
            return why
    for path in outputs:
        if path is not None and (why := output_problem(path)):
            return why
    return None
