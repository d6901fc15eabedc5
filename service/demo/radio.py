"""A float-antenna radio in user space for the fleet demo: a TCP relay between a vehicle's
Zenoh sessions and the fleet's router that delays every chunk and "loses" some.

Zenoh runs over TCP, and TCP over a lossy radio does not lose data: it resends it. So a lost
chunk here arrives one retransmission timeout later (again with the same chance), and
everything behind it waits (TCP's head-of-line blocking), which is what a follower sees of
a 20 % loss: late, bunched states. No root, no namespaces (tests/lossy_link.py emulates the
radio at the IP level for the telemetry tests; this is the demo's portable stand-in).
"""

from __future__ import annotations

import asyncio
import contextlib
import random
from dataclasses import dataclass


@dataclass(frozen=True)
class RadioModel:
    """The radio between one vehicle and the router."""

    delay_s: float = 0.2  # one way
    loss: float = 0.2  # the share of chunks lost (each resent after `rto_s`)
    rto_s: float = 0.4  # TCP's retransmission timeout on this link

    def __post_init__(self) -> None:
        if not (0.0 <= self.loss < 1.0 and self.delay_s >= 0.0 and self.rto_s > 0.0):
            raise ValueError(f"radio: loss {self.loss} must be in [0, 1), delay ≥ 0, rto > 0")


@dataclass
class RadioStats:
    """What the relay did."""

    chunks: int = 0
    resent: int = 0


class RadioRelay:
    """Listens on a loopback port the OS picks; each connection is relayed to `target`."""

    CHUNK = 1024  # bytes per radio frame

    def __init__(self, target: tuple[str, int], model: RadioModel, seed: int = 0) -> None:
        self.target = target
        self.model = model
        self.rng = random.Random(seed)
        self.stats = RadioStats()
        self.port = 0
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[None]] = set()

    async def start(self) -> int:
        """Listen; the port bound."""
        self._server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        self.port = int(self._server.sockets[0].getsockname()[1])
        return self.port

    async def close(self) -> None:
        """Stop listening and drop every relayed connection."""
        if self._server is not None:
            self._server.close()
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_r, up_w = await asyncio.open_connection(*self.target)
        except OSError:
            writer.close()
            return
        for src, dst in ((reader, up_w), (up_r, writer)):
            task = asyncio.ensure_future(self._pump(src, dst))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    def _arrival(self, now: float, last: float) -> float:
        """When a chunk read now arrives: the delay, a timeout per loss, never before the
        chunk ahead of it (the stream is in order)."""
        due = now + self.model.delay_s
        while self.rng.random() < self.model.loss:
            due += self.model.rto_s
            self.stats.resent += 1
        return max(due, last)

    async def _pump(self, src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def deliver() -> None:
            while True:
                due, data = await queue.get()
                if not data:
                    break
                await asyncio.sleep(max(due - loop.time(), 0.0))
                dst.write(data)
                await dst.drain()

        sender = asyncio.ensure_future(deliver())
        last = 0.0
        try:
            while data := await src.read(self.CHUNK):
                self.stats.chunks += 1
                last = self._arrival(loop.time(), last)
                queue.put_nowait((last, data))
            queue.put_nowait((last, b""))
            await sender
        except (OSError, asyncio.IncompleteReadError):
            pass
        finally:
            sender.cancel()
            dst.close()
