"""The compiled control core (config/native.py): it runs when the install built it from these
very sources, never when the sources changed after the build, and it computes what the
pure-Python core computes, bit for bit."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from config import native
from config.settings import Settings
from service.offline import closed_loop
from sim import scenarios

ROOT = Path(__file__).resolve().parents[1]
compiled = pytest.mark.skipif(
    not native.built(), reason="the install built no compiled core (no C compiler, or "
                               "FATHOM_PURE=1 when installed): only the sources run")

PROBE = ("import config.native as n, service.core.tick as t, service.core.observer as o; "
         "print(n.status()); print(t.__file__); print(o.__file__)")


def _probe(root: Path, **env: str) -> list[str]:
    """What a fresh interpreter importing the core from `root` reports: the status, and the
    files the tick and the observer were loaded from."""
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=root, capture_output=True,
                         text=True, timeout=60, check=True,
                         env={**os.environ, "PYTHONPATH": str(root), **env})
    return out.stdout.splitlines()


def _digest(name: str, seed: int, pure: bool) -> str:
    """SHA-256 of every column of a catalog run, in a fresh interpreter (pure: FATHOM_PURE)."""
    code = (f"import hashlib, numpy as np; from config.settings import Settings; "
            f"from service.offline import closed_loop; from sim import scenarios; "
            f"tr = closed_loop.run(scenarios.get({name!r}), None, Settings(), seed={seed}); "
            f"h = hashlib.sha256(); "
            f"[h.update(k.encode() + np.ascontiguousarray(tr[k]).tobytes()) "
            f"for k in sorted(tr.columns)]; print(h.hexdigest())")
    env = {**os.environ, native.PURE_ENV: "1" if pure else ""}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=300, check=True, env=env)
    return out.stdout.strip()


@compiled
def test_the_suite_runs_the_compiled_core_the_install_built() -> None:
    assert native.status() == "compiled (mypyc)"
    assert sys.modules["service.core.tick"].__file__.endswith(".so")  # type: ignore[union-attr]


@compiled
def test_FATHOM_PURE_runs_the_sources() -> None:
    status, tick, observer = _probe(ROOT, FATHOM_PURE="1")
    assert status == "pure Python: FATHOM_PURE is set"
    assert tick.endswith("service/core/tick.py") and observer.endswith("observer.py")


@compiled
def test_a_source_edited_after_the_build_runs_as_source_not_stale_compiled(
        tmp_path: Path) -> None:
    for part in ("config", "service"):
        shutil.copytree(ROOT / part, tmp_path / part,
                        ignore=shutil.ignore_patterns("__pycache__"))
    status, tick, _ = _probe(tmp_path)
    assert status == "compiled (mypyc)" and tick.endswith(".so")  # the copy as built
    governor = tmp_path / "service" / "core" / "governor.py"
    governor.write_text(governor.read_text() + "\n# an edit after the build\n")
    status, tick, observer = _probe(tmp_path)
    assert status.startswith("pure Python: compiled from older sources")
    # all or none: even the modules that did not change load from their sources
    assert tick.endswith("tick.py") and observer.endswith("observer.py")
    (tmp_path / "config" / "native.json").unlink()
    assert _probe(tmp_path)[0].startswith("pure Python: compiled, but native.json is missing")


def test_a_tree_without_extensions_runs_the_sources_and_says_why(tmp_path: Path) -> None:
    for part in ("config", "service"):  # as an install without a C compiler leaves it
        shutil.copytree(ROOT / part, tmp_path / part, ignore=shutil.ignore_patterns(
            "__pycache__", "*.so", "native.json"))
    status, tick, _ = _probe(tmp_path)
    assert status.startswith("pure Python: not compiled") and tick.endswith("tick.py")


@compiled
@pytest.mark.parametrize("name", ["quick-steps-noise", "terrain-steps"])
def test_compiled_and_pure_cores_fly_a_catalog_run_bit_identically(name: str) -> None:
    assert _digest(name, 3, pure=False) == _digest(name, 3, pure=True)


def test_the_digest_covers_every_module_of_the_set() -> None:
    assert all(native.source(m).is_file() for m in native.COMPILED)
    h = hashlib.sha256()
    for m in native.COMPILED:
        h.update(m.encode() + b"\0" + native.source(m).read_bytes() + b"\0")
    assert native.digest() == h.hexdigest()


def test_compiled_values_copy_and_pickle_like_python_ones() -> None:
    import copy
    import pickle

    from config.types import Measurement
    from service.core.state import CoreState

    m = Measurement(1.0, "depth", 2.5)
    assert pickle.loads(pickle.dumps(m)) == m and copy.deepcopy(m) is m
    settings = Settings()
    assert pickle.loads(pickle.dumps(settings)) == settings
    state = CoreState.initial(settings)
    fork = state.copy()
    assert fork == state and fork.observer is not state.observer
    tr = closed_loop.run(scenarios.get("step-noise"), None, settings, seed=1)
    assert np.isfinite(tr["value"]).all()
