"""Supervision: a task, tick hook or the tick itself that raises is a fault.

A fault releases the thrusters at once, latches `Reason.TASK_FAILED` (the core gets it every
tick, the heartbeat says CRITICAL) and tells the operator once; the failed background task is
restarted after `TASK_RESTART_S`. The latch stays until the operator's one acknowledgement,
an engage, which is refused while the cause persists: a task not yet restarted, or the tick
or a tick hook (or the autopilot's inputs) that raised since the latest tick began
(`persisting`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

from config.types import Reason, Severity
from protocol.mavlink.identity import fit
from service.runtime.host import Host, TaskFactory

log = logging.getLogger("fathom.runtime")

TASK_RESTART_S = 1.0  # a failed background task is restarted after this (faults stay)


class Supervisor:
    """The latched runtime faults and the supervised background tasks."""

    def __init__(self, host: Host) -> None:
        self.host = host
        self.faults = 0  # latched runtime fault bits (TASK_FAILED) until acknowledged
        self.fault_text = ""
        self.stopping = False
        self.down: set[str] = set()  # failed tasks not restarted yet
        self.raised: set[str] = set()  # what raised since the latest tick began
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._factories: dict[str, TaskFactory] = {}

    def fault(self, where: str, exc: BaseException | None) -> None:
        """The tick, a tick hook or the inputs raised: release, latch, tell the operator."""
        self.raised.add(where)
        self._latch(where, exc)

    def tick_begins(self) -> None:
        """A new tick judges its tick and hooks afresh (what raised before may run fine)."""
        self.raised.clear()

    def persisting(self) -> list[str]:
        """Where a latched fault's cause is still present (empty: it may be acknowledged)."""
        return sorted(self.down | self.raised)

    def _latch(self, where: str, exc: BaseException | None) -> None:
        """Release the thrusters, latch TASK_FAILED, tell the operator (once)."""
        first = not self.faults
        self.faults |= Reason.TASK_FAILED
        what = type(exc).__name__ if exc is not None else "stopped"
        repeated = self.fault_text == f"{where}: {what}"
        self.fault_text = f"{where}: {what}"
        if exc is not None and not repeated:  # a tick that raises every time logs once
            log.error("task %s failed", where, exc_info=exc,
                      extra={"event": "task_failed", "fields": {"task": where}})
        self.host.thrusters.release_now()
        if first:
            self.host.say(fit(f"FAILSAFE task {where} failed: {what}"),
                          Severity.CRITICAL, "task_failed")

    def acknowledge(self) -> None:
        """The operator's acknowledgement (an accepted engage): clear the latched faults."""
        if self.faults:
            self.host.say(fit(f"fault acknowledged: {self.fault_text}"),
                          Severity.NOTICE, "acknowledged")
        self.faults, self.fault_text = 0, ""

    def spawn(self, name: str, factory: TaskFactory) -> None:
        """Run `factory()` as a task named `name`, supervised."""
        self._factories[name] = factory
        task = asyncio.get_running_loop().create_task(factory(), name=name)
        self._tasks[name] = task
        task.add_done_callback(self._task_done)

    def _task_done(self, task: asyncio.Task[None]) -> None:
        if self.stopping or task.cancelled():
            return
        name = task.get_name()
        self.down.add(name)
        self._latch(name, task.exception())
        asyncio.get_running_loop().call_later(TASK_RESTART_S, self._restart, name)

    def _restart(self, name: str) -> None:
        if not self.stopping:
            self.spawn(name, self._factories[name])
            self.down.discard(name)

    async def stop(self) -> None:
        """Cancel every task and wait for them (service stopping; nothing is a fault now)."""
        self.stopping = True
        for task in self._tasks.values():
            task.cancel()
        for task in self._tasks.values():
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
