"""Zenoh telemetry: what publishing costs the tick, bytes per record, loopback latency.

Real sessions on loopback TCP (explicit endpoints, scouting off): the publisher listens,
a subscriber session connects through a byte-counting TCP relay, so the wire bytes are those
zenoh really sends. Target: ≤ 20 µs per record on the tick's side.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import socket
import statistics
import threading
import time

import zenoh

from config.load import with_overrides
from config.settings import Settings
from config.types import Measurement, Mode
from protocol.telemetry import TelemetryPublisher
from protocol.telemetry_schema import (
    RECORD_BYTES,
    EventMessage,
    LinkHealth,
    decode_record,
    encode_event,
    key,
)
from protocol.zenoh_session import session_config
from service.core.tick import ControlCore, TickInputs
from service.runtime.telemetry_adapter import sample_from_record

TCPIP_HEADER_BYTES = 52  # IPv4 20 + TCP 20 + timestamps 12, per segment


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class CountingRelay:
    """A loopback TCP relay that counts the bytes going each way."""

    def __init__(self, target_port: int) -> None:
        self.port = _free_port()
        self.down = 0  # publisher → subscriber
        self._target = target_port
        self._srv = socket.create_server(("127.0.0.1", self.port))
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._srv.accept()
            except OSError:
                return
            try:
                upstream = socket.create_connection(("127.0.0.1", self._target))
            except OSError:  # the publisher is not listening yet: zenoh will retry
                client.close()
                continue
            for a, b, down in ((client, upstream, False), (upstream, client, True)):
                threading.Thread(target=self._pump, args=(a, b, down), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket, down: bool) -> None:
        with contextlib.suppress(OSError):
            while data := src.recv(65536):
                if down:
                    self.down += len(data)
                dst.sendall(data)

    def close(self) -> None:
        """Stop accepting."""
        self._srv.close()


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def main() -> str:
    """Measure and return the Markdown section."""
    port = _free_port()
    settings = with_overrides(Settings(), {"telemetry.listen": [f"tcp/127.0.0.1:{port}"],
                                           "telemetry.rate_hz": 100.0,
                                           "telemetry.queue": 100_000})
    relay = CountingRelay(port)
    arrivals: dict[int, float] = {}
    pub = TelemetryPublisher(settings, dict)
    pub.start()
    sub = zenoh.open(session_config(settings.telemetry, listen=[],
                                    connect=[f"tcp/127.0.0.1:{relay.port}"]))
    sub.declare_subscriber(key("medusa", "telemetry"), lambda s: arrivals.__setitem__(
        decode_record(s.payload.to_bytes()).seq, time.perf_counter()))
    deadline = time.monotonic() + 20
    while not pub.connected and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # subscriber declared on the publisher's side

    core = ControlCore(Settings())
    core.set_mode(0.0, Mode.DEPTH_PRECISE)
    record = core.tick(TickInputs(0.0, (Measurement(0.0, "depth", 1.0),))).record
    link = LinkHealth(0b1011, 0.1, 0.4)

    # 1. tick-side cost, hot: back-to-back offers (every one due at 100 Hz)
    n_hot = 20_000
    samples = [dataclasses.replace(sample_from_record(record, link), t=k * 0.01)
               for k in range(n_hot)]
    hot = []
    for s in samples:
        t0 = time.perf_counter_ns()
        pub.offer(s)
        hot.append(time.perf_counter_ns() - t0)
    time.sleep(2.0)
    # 2. as the runtime's tick hook does it: sleep to the next tick, run the core's tick,
    #    then time adapter + offer (the tick's own record); also the same right after a
    #    sleep with no tick before it (cold caches), and an empty timed region after a sleep
    paced, cold, empty, sent_at = [], [], [], {}
    base = pub.stats.queued
    for k in range(500):
        time.sleep(0.01)
        t = 1000.0 + k * 0.02
        out = core.tick(TickInputs(t, (Measurement(t, "depth", 1.0),)))
        t0 = time.perf_counter_ns()
        pub.offer(sample_from_record(out.record, link))
        paced.append(time.perf_counter_ns() - t0)
        sent_at[base + 2 * k] = t0 / 1e9
        time.sleep(0.01)
        rec = dataclasses.replace(out.record, t=t + 0.01)
        time.sleep(0.01)
        t0 = time.perf_counter_ns()
        pub.offer(sample_from_record(rec, link))
        cold.append(time.perf_counter_ns() - t0)
        sent_at[base + 2 * k + 1] = t0 / 1e9
        time.sleep(0.01)
        t0 = time.perf_counter_ns()
        empty.append(time.perf_counter_ns() - t0)
    time.sleep(2.0)
    latency = [(arrivals[s] - t) * 1e3 for s, t in sent_at.items() if s in arrivals]
    # 3. wire bytes per record (zenoh framing included, TCP/IP headers estimated)
    before, n_wire = relay.down, 1000
    for k in range(n_wire):
        pub.offer(dataclasses.replace(samples[0], t=2000.0 + k * 0.01))
        time.sleep(0.01)
    time.sleep(1.5)
    wire = (relay.down - before) / n_wire
    event_bytes = len(encode_event(EventMessage(123, 4567.891, time.time(), "engaged",
                                                "engaged precise", 6, "0123abcd")))
    st = pub.stats
    pub.close()
    sub.close()  # type: ignore[no-untyped-call]
    relay.close()
    rate = settings.telemetry.rate_hz
    kbit_5hz = 5 * (wire + TCPIP_HEADER_BYTES) * 8 / 1000
    return "\n".join([
        "## Telemetry (Zenoh)", "",
        f"`benchmarks/bench_telemetry.py`: the real `TelemetryPublisher` at {rate:g} Hz, "
        "a subscriber session over loopback TCP through a byte-counting relay.", "",
        "| measure | value |", "|---|---|",
        f"| `offer()` on the tick, back to back (n={n_hot}) | median "
        f"{statistics.median(hot) / 1e3:.2f} µs, p99 {_pct(hot, 0.99) / 1e3:.2f} µs |",
        f"| adapter + `offer()` right after the core's tick, as the runtime's hook (n=500) "
        f"| median {statistics.median(paced) / 1e3:.1f} µs, p99 "
        f"{_pct(paced, 0.99) / 1e3:.1f} µs, max {max(paced) / 1e3:.0f} µs |",
        f"| adapter + `offer()` straight after a 10 ms sleep (cold caches, n=500) | median "
        f"{statistics.median(cold) / 1e3:.1f} µs, p99 {_pct(cold, 0.99) / 1e3:.1f} µs |",
        f"| empty timed region after the same sleep (the VM's floor) | median "
        f"{statistics.median(empty) / 1e3:.1f} µs, p99 {_pct(empty, 0.99) / 1e3:.1f} µs |",
        f"| record payload | {RECORD_BYTES} bytes |",
        f"| on the wire per record (zenoh framing, express) | {wire:.0f} bytes "
        f"(+ ~{TCPIP_HEADER_BYTES} TCP/IP) → {kbit_5hz:.1f} kbit/s at 5 Hz |",
        f"| event payload (JSON, typical) | {event_bytes} bytes |",
        f"| offer → subscriber callback, loopback (n={len(latency)}) | median "
        f"{statistics.median(latency):.2f} ms, p99 {_pct(latency, 0.99):.2f} ms |",
        f"| dropped / put errors during the run | {st.dropped} / {st.put_errors} |",
        "",
        "The latency includes the publisher worker's poll period (10 ms): the worker polls "
        "instead of being woken, because waking a thread from the tick costs a futex call "
        "(~25 µs here) — more than the whole `offer()`.",
    ]) if not math.isnan(wire) else ""


if __name__ == "__main__":
    print(main())
