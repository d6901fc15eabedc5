"""A float-antenna radio in user space: two network namespaces joined by a lossy forwarder.

This kernel has no `tc netem`, so the radio is emulated here. `LossyLink` creates namespaces
`<vehicle>` and `<shore>`, one TUN device in each (10.77.0.1 ↔ 10.77.0.2, point to point),
and forwards IP packets between them on two threads per direction that drop a share of the
packets, delay each, serialise them at a fixed bit rate (a bounded modem buffer; overflow
drops) and can cut the link entirely. TUN rather than veth + AF_PACKET: TUN packets carry
finished checksums and are MTU-sized (no offloads), so they can be re-injected as they are.
Needs root (`ip netns`, /dev/net/tun); `available()` says why not when it cannot run.
"""

from __future__ import annotations

import contextlib
import fcntl
import heapq
import os
import random
import select
import shutil
import struct
import subprocess
import threading
import time
import uuid
from dataclasses import dataclass, field

TUNSETIFF = 0x400454CA
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000
VEHICLE_IP, SHORE_IP = "10.77.0.1", "10.77.0.2"


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


def available() -> str | None:
    """None when namespaces and TUN work here; else the reason they do not."""
    if os.geteuid() != 0:
        return "needs root for ip netns and /dev/net/tun"
    if shutil.which("ip") is None:
        return "no iproute2 `ip` command"
    if not os.path.exists("/dev/net/tun"):
        return "no /dev/net/tun"
    probe = f"fthprobe{uuid.uuid4().hex[:6]}"
    try:
        _ip("netns", "add", probe)
    except (subprocess.CalledProcessError, OSError) as exc:
        return f"ip netns add failed: {exc}"
    with contextlib.suppress(Exception):
        _ip("netns", "del", probe)
    return None


def _open_tun(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    return fd


@dataclass
class Impairment:
    """What the radio does to every packet in one direction."""

    drop: float = 0.20  # probability a packet is lost
    delay_s: float = 0.100  # one-way latency
    rate_bps: float = 256_000.0  # serialisation rate
    buffer_bytes: int = 32_000  # modem buffer; packets beyond it are dropped


@dataclass
class DirectionStats:
    """Counters of one direction."""

    packets: int = 0
    bytes: int = 0
    dropped_random: int = 0
    dropped_cut: int = 0
    dropped_full: int = 0
    delivered: int = 0


@dataclass
class _Direction:
    src: int
    dst: int
    imp: Impairment
    stats: DirectionStats = field(default_factory=DirectionStats)
    queue: list[tuple[float, int, bytes]] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)
    busy_until: float = 0.0
    queued_bytes: int = 0


class LossyLink:
    """Namespaces + TUN + the impairing forwarder; a context manager that cleans up."""

    def __init__(self, imp: Impairment | None = None, seed: int = 6) -> None:
        tag = uuid.uuid4().hex[:6]
        self.vehicle_ns, self.shore_ns = f"fth-veh-{tag}", f"fth-shr-{tag}"
        self._devs = (f"fthv{tag}", f"fths{tag}")
        self._imp = imp or Impairment()
        self._rng = random.Random(seed)
        self._cut = threading.Event()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._fds: list[int] = []
        self.directions: dict[str, _Direction] = {}

    def __enter__(self) -> LossyLink:
        try:
            self._setup()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _setup(self) -> None:
        for ns in (self.vehicle_ns, self.shore_ns):
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        fv, fs = (_open_tun(d) for d in self._devs)
        self._fds = [fv, fs]
        for dev, ns, me, peer in ((self._devs[0], self.vehicle_ns, VEHICLE_IP, SHORE_IP),
                                  (self._devs[1], self.shore_ns, SHORE_IP, VEHICLE_IP)):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", me, "peer", peer, "dev", dev)
            _ip("-n", ns, "link", "set", dev, "mtu", "1400", "up")
        self.directions = {"up": _Direction(fv, fs, self._imp),  # vehicle → shore
                           "down": _Direction(fs, fv, self._imp)}
        for name, d in self.directions.items():
            for target in (self._reader, self._writer):
                t = threading.Thread(target=target, args=(d,), name=f"radio-{name}",
                                     daemon=True)
                t.start()
                self._threads.append(t)

    def cut(self) -> None:
        """The radio goes out of range: every packet is lost until `restore()`."""
        self._cut.set()

    def restore(self) -> None:
        """The radio is back."""
        self._cut.clear()

    def _reader(self, d: _Direction) -> None:
        """Take packets from the source TUN and schedule (or drop) each."""
        while not self._stop.is_set():
            ready, _, _ = select.select([d.src], [], [], 0.2)
            if not ready:
                continue
            try:
                pkt = os.read(d.src, 65536)
            except OSError:
                return
            now = time.monotonic()
            d.stats.packets += 1
            d.stats.bytes += len(pkt)
            if self._cut.is_set():
                d.stats.dropped_cut += 1
                continue
            if self._rng.random() < d.imp.drop:
                d.stats.dropped_random += 1
                continue
            with d.cond:
                if d.queued_bytes + len(pkt) > d.imp.buffer_bytes:
                    d.stats.dropped_full += 1
                    continue
                start = max(now, d.busy_until)
                d.busy_until = start + len(pkt) * 8 / d.imp.rate_bps
                d.queued_bytes += len(pkt)
                heapq.heappush(d.queue, (d.busy_until + d.imp.delay_s, d.stats.packets, pkt))
                d.cond.notify()

    def _writer(self, d: _Direction) -> None:
        """Deliver scheduled packets to the destination TUN when their time comes."""
        while not self._stop.is_set():
            with d.cond:
                if not d.queue:
                    d.cond.wait(0.2)
                    continue
                due = d.queue[0][0] - time.monotonic()
                if due > 0:
                    d.cond.wait(due)
                    continue
                _, _, pkt = heapq.heappop(d.queue)
                d.queued_bytes -= len(pkt)
            if self._cut.is_set():  # packets in flight when the link went are lost too
                d.stats.dropped_cut += 1
                continue
            with contextlib.suppress(OSError):
                os.write(d.dst, pkt)
                d.stats.delivered += 1

    def close(self) -> None:
        """Stop forwarding, delete the namespaces (and with them the TUN devices)."""
        self._stop.set()
        for d in self.directions.values():
            with d.cond:
                d.cond.notify_all()
        for t in self._threads:
            t.join(timeout=2)
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        for ns in (self.vehicle_ns, self.shore_ns):
            with contextlib.suppress(Exception):
                _ip("netns", "del", ns)

    def exec_in(self, ns: str, argv: list[str]) -> list[str]:
        """`argv` run inside namespace `ns`."""
        return ["ip", "netns", "exec", ns, *argv]
