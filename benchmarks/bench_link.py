"""MAVLink link costs: parse and encode rates, send cost, loopback one-way latency, SITL CPU."""

from __future__ import annotations

import asyncio
import os
import random
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from protocol.mavlink.frames import FrameSplitter, LinkStats, new_mavlink
from protocol.mavlink.link import open_link

ROOT = Path(__file__).resolve().parent.parent


def _mixed_frames(n: int, signed: bool = False) -> list[bytes]:
    """n frames of the mix the service receives (attitude, pressure, HUD, range, heartbeat)."""
    mav = new_mavlink(1, 1)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    rnd = random.Random(1)
    out = []
    for i in range(n):
        k = i % 5
        if k == 0:
            m = mav.attitude_encode(i, rnd.random(), rnd.random(), 0, 0, 0, 0)
        elif k == 1:
            m = mav.scaled_pressure2_encode(i, 1013.0 + rnd.random() * 100, 0.0, 1500)
        elif k == 2:
            m = mav.vfr_hud_encode(0, 0, 0, 0, -rnd.random() * 10, 0)
        elif k == 3:
            m = mav.distance_sensor_encode(i, 30, 3000, rnd.randint(30, 3000), 1, 0, 25, 0)
        else:
            m = mav.heartbeat_encode(12, 3, 81, 19, 3)
        out.append(bytes(m.pack(mav)))
    return out


def parse_rates(n: int = 50_000) -> dict[str, float]:
    """Messages per CPU second through FrameSplitter and pymavlink's own parse_buffer (CPU
    time, so that other load on the shared machine matters less)."""
    plain = b"".join(_mixed_frames(n))
    signed = b"".join(_mixed_frames(n, signed=True))
    rnd = random.Random(2)
    dirty = b"".join(f + bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 8)))
                     for f in _mixed_frames(n))
    rates: dict[str, float] = {}

    def timed(name: str, data: bytes, key: bytes | None = None, chunk: int = 4096) -> None:
        stats = LinkStats()
        dec = new_mavlink()
        if key is not None:
            dec.signing.secret_key = key
        splitter = FrameSplitter(dec, stats)
        start = time.process_time()
        count = 0
        for i in range(0, len(data), chunk):
            count += len(splitter.feed(data[i:i + chunk]))
        rates[name] = count / (time.process_time() - start)

    timed("FrameSplitter, clean stream", plain)
    timed("FrameSplitter, signed frames checked", signed, key=bytes(range(32)))
    timed("FrameSplitter, 0–8 garbage bytes after each frame", dirty)
    mav = new_mavlink()
    start = time.process_time()
    count = 0
    for i in range(0, len(plain), 4096):
        count += len(mav.parse_buffer(plain[i:i + 4096]) or [])
    rates["pymavlink parse_buffer, clean stream (reference)"] = count / (
        time.process_time() - start)
    return rates


def encode_rate(n: int = 50_000) -> float:
    """RC_CHANNELS_OVERRIDE encodes + packs per CPU second (the sink's message)."""
    mav = new_mavlink(255, 190)
    chans = [65535, 65535, 1400, *([65535] * 5), *([0] * 10)]
    start = time.process_time()
    for _ in range(n):
        mav.rc_channels_override_encode(1, 1, *chans).pack(mav)
    return n / (time.process_time() - start)


async def _send_cost(n: int = 20_000) -> float:
    """µs per Link.send (encode + sendto) on a udpout link."""
    sink = await open_link("udpin:127.0.0.1:0", source_system=1, source_component=1,
                           on_message=lambda m: None)
    assert sink.local_address is not None
    link = await open_link(f"udpout:127.0.0.1:{sink.local_address[1]}", source_system=1,
                           source_component=191, on_message=lambda m: None)
    msg = link.mav.rc_channels_override_encode(1, 1, 65535, 65535, 1400, *([65535] * 5),
                                               *([0] * 10))
    start = time.perf_counter()
    for i in range(n):
        link.send(msg)
        if i % 100 == 0:
            await asyncio.sleep(0)  # let the receiver drain
    cost = (time.perf_counter() - start) / n * 1e6
    await link.close()
    await sink.close()
    return cost


async def _latency(kind: str, n: int = 2000, rate_hz: float = 200.0) -> list[float]:
    """One-way latency (ms) sender→receiver over loopback, both links in this process."""
    lat: list[float] = []

    def on(msg: Any) -> None:
        if msg.get_type() == "TIMESYNC":
            lat.append((time.perf_counter_ns() - msg.ts1) / 1e6)

    server_url = "udpin:127.0.0.1:0" if kind == "udp" else "tcpin:127.0.0.1:0"
    server = await open_link(server_url, source_system=1, source_component=1, on_message=on)
    assert server.local_address is not None
    port = server.local_address[1]
    client = await open_link(f"{'udpout' if kind == 'udp' else 'tcp'}:127.0.0.1:{port}",
                             source_system=1, source_component=191, on_message=lambda m: None)
    await client.wait_connected(10.0)
    for _ in range(n):
        client.send(client.mav.timesync_encode(0, time.perf_counter_ns()))
        await asyncio.sleep(1.0 / rate_hz)
    await asyncio.sleep(0.2)
    await client.close()
    await server.close()
    return lat


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def sitl_cpu(seconds: float = 20.0) -> tuple[float, int]:
    """CPU share (% of one core) of `fathom sitl` in real time with a client at 10 Hz rates."""
    proc = subprocess.Popen([sys.executable, "-m", "service", "sitl", "--endpoint",
                             "tcpin:127.0.0.1:0", "--depth", "2"], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        port = int(line.split("tcpin:127.0.0.1:")[1].split()[0])
        received = 0

        async def client() -> None:
            nonlocal received

            def on(msg: Any) -> None:
                nonlocal received
                received += 1
            link = await open_link(f"tcp:127.0.0.1:{port}", source_system=255,
                                   source_component=190, on_message=on)
            await link.wait_connected(10.0)
            for msg_id in (137, 30, 132):
                link.send(link.mav.command_long_encode(1, 1, 511, 0, msg_id, 100_000, 0, 0, 0,
                                                       0, 0))
            await asyncio.sleep(seconds)
            await link.close()
        t0 = _proc_cpu(proc.pid)
        w0 = time.monotonic()
        asyncio.run(client())
        share = (_proc_cpu(proc.pid) - t0) / (time.monotonic() - w0) * 100.0
        return share, received
    finally:
        proc.terminate()
        proc.wait(10)


def _proc_cpu(pid: int) -> float:
    """utime + stime of a process (s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> str:
    """Measure and return the Markdown section."""
    rates = parse_rates()
    enc = encode_rate()
    send_us = asyncio.run(_send_cost())
    udp = asyncio.run(_latency("udp"))
    tcp = asyncio.run(_latency("tcp"))
    cpu, received = sitl_cpu()
    lines = ["## MAVLink link", "",
             "`benchmarks/bench_link.py`: the link's parser and encoder (per CPU second), "
             "one-way loopback latency (both ends in one process, 200 msg/s, 2000 messages) "
             "and the SITL autopilot's CPU share.", "",
             "| measurement | value |", "|---|---|"]
    for name, r in rates.items():
        lines.append(f"| parse: {name} | {r / 1000:.0f} k msg/s |")
    lines.append(f"| encode RC_CHANNELS_OVERRIDE (pack) | {enc / 1000:.0f} k msg/s |")
    lines.append(f"| `Link.send` on udpout (pack + sendto) | {send_us:.1f} µs |")
    for name, lat in (("UDP", udp), ("TCP", tcp)):
        lines.append(f"| one-way latency {name} loopback, median / p99 | "
                     f"{statistics.median(lat):.3f} / {_pct(lat, 0.99):.3f} ms |")
    lines.append(f"| `fathom sitl` CPU, 100 Hz physics, 3 streams at 10 Hz + defaults "
                 f"({received} msgs in 20 s) | {cpu:.1f} % of one core |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    print(main())
