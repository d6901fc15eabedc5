"""The import rules of the house (ARCHITECTURE.md, docs/architecture.md), checked over the AST of
every product module: imports point one way (service → sim → protocol → config), the control
core stays pure, the shore wings keep off the runtime and the core, and no module hides an edge
behind `importlib`. Every import counts, including ones inside functions and TYPE_CHECKING.

All violations are reported at once, each as file:line. An edge still being moved is listed in
PENDING with its reason; its test is xfail(strict=True), so it fails the day the edge is gone
and the entry must then be deleted — the rules themselves are never relaxed here.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PRODUCT = ("config", "protocol", "sim", "service")
STDLIB = frozenset(sys.stdlib_module_names)
FIRST_PARTY = frozenset(PRODUCT)

# The wings of service/: shore applications that talk to the vehicle only over the wire.
WINGS = ("service.gcs", "service.console", "service.demo")
# What the pure control core may import from outside the standard library.
CORE_THIRD_PARTY = frozenset({"numpy", "filterpy", "control", "mypy_extensions"})
# mypy_extensions: `mypyc_attr`, a compile-time marker for mypyc (config/native.py), no-op in Python
COMPILE_MARKER = "mypy_extensions"
# config/native.py picks the compiled or the source modules of one fixed set: its finder loads
# the very modules the import statements name, so it hides no edge
IMPORT_MACHINERY = {"config.native": ("importlib.abc", "importlib.machinery", "importlib.util")}
# Standard-library modules that mean I/O, a clock or a loop: never in the core.
CORE_FORBIDDEN_STDLIB = frozenset({
    "asyncio", "time", "datetime", "socket", "select", "selectors", "threading",
    "multiprocessing", "subprocess", "signal", "os", "logging", "io", "pathlib", "shutil",
    "tempfile", "sys", "termios", "curses"})


@dataclass(frozen=True)
class Import:
    """One import edge: the importing module, where, and the module it names."""

    module: str  # dotted name of the importing module
    path: str  # file, relative to the repo
    line: int
    target: str  # dotted name imported (absolute)

    @property
    def where(self) -> str:
        return f"{self.path}:{self.line}"


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _product_files() -> list[Path]:
    return sorted(p for top in PRODUCT for p in (ROOT / top).rglob("*.py"))


def _imports(path: Path) -> list[Import]:
    """Every import in one file, relative ones made absolute."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    rel = str(path.relative_to(ROOT))
    out: list[Import] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=rel)):
        if isinstance(node, ast.Import):
            out += [Import(module, rel, node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            if target == "__future__":
                continue
            if target == "importlib":  # `from importlib import metadata` is importlib.metadata
                out += [Import(module, rel, node.lineno, f"importlib.{a.name}")
                        for a in node.names]
                continue
            out.append(Import(module, rel, node.lineno, target))
            # `from pkg import sub` may name a submodule: count pkg.sub as an edge too
            if target.split(".")[0] in FIRST_PARTY:
                out += [Import(module, rel, node.lineno, f"{target}.{a.name}")
                        for a in node.names if a.name != "*"]
    return out


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _part(module: str) -> str:
    """The part a product module belongs to: config, protocol, sim, service.core, … ."""
    parts = module.split(".")
    if parts[0] == "service" and len(parts) > 1 and parts[1] in {
            "core", "runtime", "offline", "gcs", "console", "demo"}:
        return ".".join(parts[:2])
    return parts[0]


def _existing(target: str) -> bool:
    """Whether a first-party dotted name is a module or package in the tree (a `from pkg
    import name` also yields pkg.name, which is only an edge when it is a module)."""
    p = ROOT.joinpath(*target.split("."))
    return p.with_suffix(".py").exists() or (p / "__init__.py").exists()


def violations(imp: Import) -> list[str]:
    """The rules this one import breaks, each as a sentence."""
    src, tgt = _part(imp.module), imp.target
    top = tgt.split(".")[0]
    out: list[str] = []
    if top == "importlib" and not _under(tgt, "importlib.metadata") and \
            tgt not in IMPORT_MACHINERY.get(imp.module, ()):
        # importlib.metadata reads package metadata (a version string); it hides no edge
        out.append("importlib in product code hides an import edge")
    if top in FIRST_PARTY and not _existing(tgt):
        return out  # a name imported from a package, not a module
    third = top not in STDLIB and top not in FIRST_PARTY
    if src == "config":
        if top in FIRST_PARTY and top != "config":
            out.append("config imports only the standard library and numpy")
        if third and top not in {"numpy", COMPILE_MARKER}:
            out.append("config imports only the standard library and numpy")
    elif src == "protocol":
        if top in FIRST_PARTY and top not in {"config", "protocol"}:
            out.append("protocol imports only config from first-party code")
    elif src == "sim":
        if top == "service":
            out.append("sim imports only config and protocol from first-party code")
    elif src == "service.core":
        if top in FIRST_PARTY and top != "config" and not _under(tgt, "service.core"):
            out.append("service/core imports only config from first-party code")
        if third and top not in CORE_THIRD_PARTY:
            out.append("service/core imports only numpy, filterpy and control outside stdlib")
        if top in CORE_FORBIDDEN_STDLIB:
            out.append("service/core does no I/O, reads no clock and runs no loop")
    elif src in WINGS:
        if _under(tgt, "service.runtime") or _under(tgt, "service.core"):
            out.append(f"{src} (a shore wing) never imports service/runtime or service/core")
        allowed = {src, "service.gcs", "service.console", "service.offline"} \
            if src == "service.demo" else {src}
        if top == "service" and _part(tgt) not in allowed | {"service"}:
            out.append(f"{src} may use only {', '.join(sorted(allowed))} inside service/")
    return out


def all_violations() -> list[tuple[Import, str]]:
    return [(imp, why) for path in _product_files() for imp in _imports(path)
            for why in violations(imp)]


def _edge(imp: Import) -> tuple[str, str]:
    return imp.path, imp.target


# Edges still being moved by the redesign (issue #13): (file, imported module) → reason.
PENDING: dict[tuple[str, str], str] = {}


def _fmt(found: list[tuple[Import, str]]) -> str:
    return "\n".join(f"{imp.where}: imports {imp.target}: {why}" for imp, why in found)


def test_the_import_rules_hold_over_every_product_module() -> None:
    found = [(imp, why) for imp, why in all_violations() if _edge(imp) not in PENDING]
    assert not found, f"{len(found)} import rule violation(s):\n{_fmt(found)}"


@pytest.mark.parametrize("edge", [
    pytest.param(edge, id=f"{edge[0]}->{edge[1]}",
                 marks=pytest.mark.xfail(strict=True, reason=PENDING[edge]))
    for edge in sorted(PENDING)])
def test_pending_edges(edge: tuple[str, str]) -> None:
    """One xfail per edge still being moved; strict, so its removal is noticed."""
    found = [(imp, why) for imp, why in all_violations() if _edge(imp) == edge]
    assert not found, f"{PENDING[edge]}:\n{_fmt(found)}"


def test_the_checker_sees_each_kind_of_violation() -> None:
    """The rules fire on the edges they forbid (so a quiet run means something)."""
    cases = {
        ("config.load", "protocol.mavlink.dialect"): "config",
        ("config.load", "zenoh"): "config",
        ("protocol.telemetry", "service.core.tick"): "protocol",
        ("sim.world", "service.core.tick"): "sim",
        ("service.core.tick", "protocol.mavlink.dialect"): "service/core",
        ("service.core.tick", "asyncio"): "service/core",
        ("service.core.tick", "pymavlink"): "service/core",
        ("service.gcs.client", "service.runtime.app"): "shore wing",
        ("service.console.model", "service.core.tick"): "shore wing",
        ("service.console.model", "service.offline.metrics"): "may use only",
        ("service.offline.replay", "importlib"): "importlib",
    }
    for (module, target), words in cases.items():
        imp = Import(module, module.replace(".", "/") + ".py", 1, target)
        assert any(words in why for why in violations(imp)), (module, target)
    fine = [("service.core.tick", "config.types"), ("service.core.observer", "filterpy.kalman"),
            ("service.gcs.client", "config.types"), ("service.runtime.app", "service.core.tick"),
            ("protocol.telemetry", "importlib.metadata"), ("sim.world", "protocol.mavlink.link")]
    for module, target in fine:
        imp = Import(module, module.replace(".", "/") + ".py", 1, target)
        assert not violations(imp), (module, target)
