"""Supervision: a task, tick hook or the tick itself that raises is a fault.

A fault releases the thrusters at once, latches `Reason.TASK_FAILED` (the core gets it every
tick, the heartbeat says CRITICAL, engaging is refused) and tells the operator once; the
failed background task is restarted after `TASK_RESTART_S`, the fault staying latched until
the operator disengages (the acknowledgement).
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
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._factories: dict[str, TaskFactory] = {}

    def fault(self, where: str, exc: BaseException | None) -> None:
        """A task or hook raised: release the thrusters, latch TASK_FAILED, tell the operator."""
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
        """Operator acknowledgement (disengage): clear latched runtime faults."""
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
        self.fault(name, task.exception())
        asyncio.get_running_loop().call_later(TASK_RESTART_S, self._restart, name)

    def _restart(self, name: str) -> None:
        if not self.stopping:
            self.spawn(name, self._factories[name])

    async def stop(self) -> None:
        """Cancel every task and wait for them (service stopping; nothing is a fault now)."""
        self.stopping = True
        for task in self._tasks.values():
            task.cancel()
        for task in self._tasks.values():
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
