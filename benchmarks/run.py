"""Run every benchmark (`python3 benchmarks/run.py [--out FILE] [topic ...]`) and write
their Markdown, headed by the machine and the date, to FILE (default benchmarks/results.md)
and to the terminal.

Each `benchmarks/bench_<topic>.py` defines `main() -> str | None` that measures and returns
(or prints) a Markdown section; `peer` is `peer_control.py`, the python-control peer the speed
figures are compared with. Copy the figures into docs/benchmarks.md.
"""

from __future__ import annotations

import datetime
import importlib.util
import os
import platform
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
OTHERS = {"peer": "peer_control.py"}  # topics whose file is not bench_<topic>.py


def machine() -> str:
    """One line naming the machine and the date, for the benchmark record."""
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return (f"{now}, {os.cpu_count()} cores, {cpu}, Python {platform.python_version()}, "
            f"{platform.system()} {platform.release()}, load average "
            f"{os.getloadavg()[0]:.1f} at the start, control core {_core()}")


def _core() -> str:
    """Which control core the benchmarks run (config/native.py: compiled or pure Python)."""
    from config import native
    return native.status()


def path_of(topic: str) -> Path:
    """The file of a benchmark topic."""
    return HERE / OTHERS.get(topic, f"bench_{topic}.py")


def main(argv: list[str]) -> int:
    """Run the named benchmarks (all when none are named) and write their results."""
    out = HERE / "results.md"
    if argv[:1] == ["--out"]:
        if len(argv) < 2:
            print("run.py: --out needs a FILE", file=sys.stderr)
            return 2
        out, argv = Path(argv[1]), argv[2:]
    if not out.parent.is_dir():
        print(f"run.py: --out {out}: no such folder {out.parent}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(HERE.parent))
    sys.path.insert(0, str(HERE))
    topics = argv or [*sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py")),
                      *OTHERS]
    missing = [t for t in topics if not path_of(t).exists()]
    if missing:
        print(f"run.py: no benchmark {', '.join(missing)}", file=sys.stderr)
        return 2
    sections = [f"Machine: {machine()}\n"]
    print(sections[0])
    for topic in topics:
        path = path_of(topic)
        spec = importlib.util.spec_from_file_location(path.stem, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[path.stem] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
        section = module.main()
        if section:
            print(section)
            sections.append(section)
    out.write_text("\n".join(sections), encoding="utf-8")
    print(f"written to {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
