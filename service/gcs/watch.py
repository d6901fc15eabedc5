"""`fathom gcs watch`: a ground station that stays connected for the dive, so the service
hears a GCS heartbeat (1 Hz, signed with the key) and does not report "ground station lost"
between one-shot commands; it prints what the vehicle says and a status line now and then."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import time
from collections.abc import Callable

from service.gcs.client import PymavlinkClient, describe_heartbeat, fmt_value

SIGNAL_NAMES = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}


def status_line(client: PymavlinkClient, now: float) -> str:
    """One line: the vehicle's mode and engagement, its depth, how long since it was heard."""
    if client.heartbeats_heard == 0:
        return "status: waiting for the vehicle's heartbeat"
    line = f"status: {describe_heartbeat(client.snapshot.heartbeat)}"
    depth = client.snapshot.values.get("FTH_Z")
    if depth is not None:
        line += f", depth {fmt_value(depth)} m"
    silent = now - client.last_heard
    if silent > 3.0:
        line += f", silent for {silent:.0f} s"
    return line + f", {client.heartbeats_heard} heartbeats heard"


async def watch(client: PymavlinkClient, every_s: float,
                say: Callable[[str], None]) -> int:
    """Keep the session open until SIGINT/SIGTERM: each STATUSTEXT as a line, a status line
    every `every_s`; the client heartbeats meanwhile. Exit code 0."""
    stopped: list[str] = []
    done = asyncio.Event()
    loop = asyncio.get_running_loop()

    def stop(sig: signal.Signals) -> None:
        stopped.append(SIGNAL_NAMES.get(sig, sig.name))
        done.set()

    for sig in SIGNAL_NAMES:
        loop.add_signal_handler(sig, stop, sig)
    client.on_text = lambda text: say(f"says: {text}")
    say(f"watching {client.url} (heartbeat 1 Hz{', signed' if client.signing_key else ''})")
    try:
        while not done.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(done.wait(), every_s)
            if not done.is_set():
                say(status_line(client, time.monotonic()))
    finally:
        for sig in SIGNAL_NAMES:
            loop.remove_signal_handler(sig)
        client.on_text = None
    say(f"watch ended ({stopped[0]}): {client.heartbeats_heard} heartbeats heard, "
        f"{len(client.snapshot.texts)} texts")
    return 0
