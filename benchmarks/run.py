"""Run every benchmark (`python3 benchmarks/run.py [topic ...]`) and print their Markdown.

Each `benchmarks/bench_<topic>.py` defines `main() -> str | None` that measures and returns
(or prints) a Markdown section; copy the figures into docs/benchmarks.md with the header this
prints (machine and date).
"""

from __future__ import annotations

import datetime
import importlib.util
import os
import platform
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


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
    today = datetime.date.today().isoformat()
    return (f"{today}, {os.cpu_count()} cores, {cpu}, Python {platform.python_version()}, "
            f"{platform.system()} {platform.release()}")


def main(argv: list[str]) -> int:
    """Run the named benchmarks (all when none are named)."""
    sys.path.insert(0, str(HERE.parent))
    topics = argv or sorted(p.stem.removeprefix("bench_") for p in HERE.glob("bench_*.py"))
    print(f"Machine: {machine()}\n")
    for topic in topics:
        path = HERE / f"bench_{topic}.py"
        spec = importlib.util.spec_from_file_location(f"bench_{topic}", path)
        if spec is None or spec.loader is None:
            print(f"no benchmark {topic!r}", file=sys.stderr)
            return 2
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        out = module.main()
        if out:
            print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
