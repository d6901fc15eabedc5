"""Build: the control core compiled with mypyc when a C compiler is at hand (issue #14: the
tick's budget), the same sources as pure Python when not. `FATHOM_PURE=1 pip install …`
skips the compilation; config/native.py decides at import which of the two runs.
Everything else about the package is in pyproject.toml."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

from setuptools import setup
from setuptools.command.build_ext import build_ext

sys.path.insert(0, str(Path(__file__).resolve().parent))
from config import native  # the set and its digest: one place


class OptionalBuildExt(build_ext):
    """Compile the core if possible; a failed compile leaves the pure-Python core, said once."""

    def run(self) -> None:
        """Build the extensions, then record the sources they were built from."""
        try:
            super().run()
        except Exception as exc:  # no compiler, missing headers: the sources still run
            print(f"fathom: the compiled core was not built ({exc}); the pure-Python core "
                  "runs instead", file=sys.stderr)
            return
        if not self.extensions:
            return
        # beside the sources for an editable install, in the wheel's tree otherwise
        inplace = self.inplace or getattr(self, "editable_mode", False)
        native.write_manifest(native.MANIFEST if inplace
                              else Path(self.build_lib) / "config" / native.MANIFEST.name)


def extensions() -> list[Any]:
    """mypyc's extensions for the set, or none (FATHOM_PURE=1, or mypyc missing)."""
    if os.environ.get(native.PURE_ENV, "") not in ("", "0"):
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        return []
    paths = [str(native.source(m).relative_to(native.ROOT)) for m in native.COMPILED]
    try:
        # no debug info: it would carry the build folder's path, and deploy/install.sh names
        # a release by its wheel's file hashes (the same source must give the same release)
        return list(mypycify(paths, group_name=native.GROUP, opt_level="3", debug_level="0"))
    except (Exception, SystemExit) as exc:  # mypy refused the sources: they still run
        print(f"fathom: mypyc did not compile the core ({exc}); the pure-Python core runs "
              "instead", file=sys.stderr)
        return []


setup(ext_modules=extensions(), cmdclass={"build_ext": OptionalBuildExt})
