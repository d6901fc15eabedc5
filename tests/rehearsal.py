"""Test-only entry point: `fathom run` with rehearsal plug-ins the product does not carry.

    python3 tests/rehearsal.py [--task-fault S] [--stall S] run [fathom run's options]

`--task-fault S`: a background task raises once, S s after start (then restarts and idles),
as a bug in a task would — the supervisor must release, latch TASK_FAILED and say it.
`--stall S`: SIGUSR1 blocks the event loop for S s, exactly like a tick stuck in a blocking
call, so no tick runs and systemd's watchdog goes unfed. Flight code has no hook for either:
the fault is brought in here, by the test, through the runtime's ordinary plug-in API.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from service.runtime.host import Host, PluginBase


class TaskFault(PluginBase):
    """A supervised task whose first run raises after `delay_s`; restarted, it idles."""

    name = "rehearsal task fault"

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self.fired = False

    def install(self, host: Host) -> None:
        """Spawn the task."""
        async def injected() -> None:
            if self.fired:
                await asyncio.Event().wait()
            await asyncio.sleep(self.delay_s)
            self.fired = True
            raise RuntimeError("injected task fault (tests/rehearsal.py --task-fault)")

        host.spawn("injected", injected)


def install_stall_hook(loop: asyncio.AbstractEventLoop, seconds: float) -> float | None:
    """SIGUSR1 blocks `loop` for `seconds` (the handler sleeps on the loop); None if it
    cannot be installed here or `seconds` is not positive."""
    if not seconds > 0:
        return None
    try:
        loop.add_signal_handler(signal.SIGUSR1, time.sleep, seconds)
    except (NotImplementedError, RuntimeError, ValueError):
        return None
    return seconds


class Stall(PluginBase):
    """The stall hook, installed inside the service's loop."""

    name = "rehearsal stall"

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds

    def install(self, host: Host) -> None:
        """SIGUSR1 → block the loop."""
        install_stall_hook(asyncio.get_running_loop(), self.seconds)


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the rehearsal options, then run `fathom run` with the extra plug-ins."""
    from service.cli import build_parser
    from service.runtime import app, cli

    own = argparse.ArgumentParser(prog="rehearsal")
    own.add_argument("--task-fault", type=float, default=None, metavar="S")
    own.add_argument("--stall", type=float, default=None, metavar="S")
    opts, rest = own.parse_known_args(list(sys.argv[1:] if argv is None else argv))
    args = build_parser("run").parse_args(rest)
    if args.command != "run":
        own.error("only `run` can be rehearsed")
    plugins = app.default_plugins()
    if opts.task_fault is not None:
        plugins.append(TaskFault(opts.task_fault))
    if opts.stall is not None:
        plugins.append(Stall(opts.stall))
    return cli.run(args, plugins)


if __name__ == "__main__":
    raise SystemExit(main())
