"""`fathom run` as a real process on loopback: sensor-in → thruster-out latency at 50 Hz input,
tick jitter under a 5,000 msg/s flood on the autopilot link, CPU share at 10 Hz.

The benchmark plays the autopilot itself (a `tcpin:` endpoint the service connects to, so it
timestamps both the depth message it sends and the RC_CHANNELS_OVERRIDE it gets back on one
clock) and the ground station (engages the service over a UDP link). Latency of a thruster
message = its arrival − the send time of the newest depth message before it (loopback both
ways included). Jitter = the service's own per-tick lateness (`late_s` in its tick log) and the
spread of the intervals between thruster messages as received.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from protocol.mavlink.link import open_link  # noqa: E402
from protocol.mavlink.messages import depth_to_pressure  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(int(len(v) * q), len(v) - 1)]


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


class FakeAutopilot:
    """An armed ArduSub-like autopilot at a fixed depth that records what comes back."""

    def __init__(self) -> None:
        self.sent_depth: list[float] = []  # monotonic send times of depth messages
        self.rc: list[tuple[float, int]] = []  # (arrival, chan3)
        self.link: Any = None
        self.gcs: Any = None
        self.acks: dict[int, int] = {}
        self.boot = time.monotonic()

    def on_message(self, msg: Any) -> None:
        if msg.get_type() == "RC_CHANNELS_OVERRIDE":
            self.rc.append((time.monotonic(), int(msg.chan3_raw)))

    def on_gcs(self, msg: Any) -> None:
        if msg.get_type() == "COMMAND_ACK":
            self.acks[int(msg.command)] = int(msg.result)

    def _ms(self) -> int:
        return int((time.monotonic() - self.boot) * 1000)

    async def stream(self, depth_hz: float, flood_hz: float, stop: asyncio.Event) -> None:
        """Heartbeat 1 Hz, attitude 10 Hz, depth at `depth_hz`, plus a flood of ATTITUDE."""
        mav = self.link.mav
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        n_depth = n_hb = n_att = n_flood = 0
        flood_batch = 25
        while not stop.is_set():
            now = loop.time() - t0
            if now >= n_hb:
                n_hb += 1
                self.link.send(mav.heartbeat_encode(12, 3, 81 | 128, 19, 4))
            if now >= n_att / 10.0:
                n_att += 1
                self.link.send(mav.attitude_encode(self._ms(), 0.0, 0.0, 0.0, 0, 0, 0))
            if now >= n_depth / depth_hz:
                n_depth += 1
                p = depth_to_pressure(2.0, 1013.25, 1025.0, 9.80665)
                self.link.send(mav.scaled_pressure2_encode(self._ms(), p, 0.0, 1500))
                self.sent_depth.append(time.monotonic())
            if flood_hz > 0:
                while now >= n_flood * flood_batch / flood_hz:
                    n_flood += 1
                    for _ in range(flood_batch):
                        self.link.send(mav.attitude_encode(self._ms(), 0.01, 0.0, 0.0, 0, 0, 0))
            next_t = min(n_hb, n_att / 10.0, n_depth / depth_hz,
                         n_flood * flood_batch / flood_hz if flood_hz > 0 else 1e9)
            await asyncio.sleep(max(next_t - (loop.time() - t0), 0.0))


async def _command(fa: FakeAutopilot, cmd: int, *params: float) -> int:
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    for _ in range(20):
        fa.acks.pop(cmd, None)
        fa.gcs.send(fa.gcs.mav.command_long_encode(1, 191, cmd, 0, *p))
        for _ in range(20):
            await asyncio.sleep(0.05)
            if cmd in fa.acks:
                if fa.acks[cmd] == 0:
                    return 0
                break
        await asyncio.sleep(0.3)
    return fa.acks.get(cmd, -1)


async def scenario(depth_hz: float, flood_hz: float, seconds: float, sets: list[str],
                   nice: int = 0) -> dict[str, Any]:
    """Run one service against the fake autopilot; the raw measurements."""
    fa = FakeAutopilot()
    fa.link = await open_link("tcpin:127.0.0.1:0", source_system=1, source_component=1,
                              on_message=fa.on_message)
    gcs_port = _free_udp_port()
    fa.gcs = await open_link(f"udpin:127.0.0.1:{gcs_port}", source_system=255,
                             source_component=190, on_message=fa.on_gcs)
    assert fa.link.local_address is not None
    port = fa.link.local_address[1]
    tmp = Path(tempfile.mkdtemp(prefix="bench-runtime-"))
    args = [*(["nice", "-n", str(nice)] if nice else []), sys.executable, "-m", "service", "run",
            "--set", f"mavlink.autopilot_url=tcp:127.0.0.1:{port}",
            "--set", f"mavlink.gcs_url=udpout:127.0.0.1:{gcs_port}",
            "--set", f"service.state_dir={tmp}", "--set", "telemetry.enabled=false",
            "--set", "service.log_level=warning"]
    for s in sets:
        args += ["--set", s]
    log = (tmp / "service.log").open("w")
    proc = subprocess.Popen(args, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    stop = asyncio.Event()
    streamer = asyncio.create_task(fa.stream(depth_hz, 0.0, stop))
    try:
        await fa.link.wait_connected(60)
        await asyncio.sleep(2.0)
        if await _command(fa, 400, 1) != 0:
            raise RuntimeError(f"engage refused: {(tmp / 'service.log').read_text()[-500:]}")
        await asyncio.sleep(2.0)
        if flood_hz:
            stop.set()
            await streamer
            stop = asyncio.Event()
            streamer = asyncio.create_task(fa.stream(depth_hz, flood_hz, stop))
        fa.rc.clear()
        fa.sent_depth.clear()
        cpu0, wall0 = _cpu_s(proc.pid), time.monotonic()
        tx0 = fa.link.stats.tx_msgs
        t_from = time.time()
        await asyncio.sleep(seconds)
        cpu1, wall1 = _cpu_s(proc.pid), time.monotonic()
        tx = fa.link.stats.tx_msgs - tx0
    finally:
        stop.set()
        with contextlib.suppress(Exception):
            await streamer
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
        await fa.link.close()
        await fa.gcs.close()
    late = []
    for p in sorted((tmp / "recordings").glob("*.ticks.csv")):
        with p.open() as fh:
            for r in csv.DictReader(fh):
                if r["wall_time_s"] and float(r["wall_time_s"]) >= t_from and r["late_s"]:
                    late.append(float(r["late_s"]))
    lat = []
    j = 0
    depth = fa.sent_depth
    for t_rc, chan in fa.rc:
        if chan == 0:
            continue
        while j + 1 < len(depth) and depth[j + 1] <= t_rc:
            j += 1
        if depth and depth[j] <= t_rc:
            lat.append(t_rc - depth[j])
    gaps = [b[0] - a[0] for a, b in zip(fa.rc, fa.rc[1:], strict=False)]
    return {"latency": lat, "late": late, "gaps": gaps, "rc": len(fa.rc), "tx": tx,
            "cpu": (cpu1 - cpu0) / (wall1 - wall0), "seconds": wall1 - wall0}


def _ms(x: float) -> str:
    return f"{x * 1e3:.2f}"


BARE_LOOP = """
import asyncio, sys
async def main():
    loop = asyncio.get_running_loop(); slot = loop.time(); late = []
    for _ in range(int(float(sys.argv[1]) * 10)):
        slot += 0.1
        await asyncio.sleep(max(slot - loop.time(), 0.0))
        late.append(loop.time() - slot)
    print(" ".join(f"{x:.6f}" for x in late))
asyncio.run(main())
"""


def _bare_loop(seconds: float, nice: int) -> subprocess.Popen[str]:
    """A control: an asyncio loop that only sleeps to 10 Hz slots, at the same time and
    priority as the service, so the machine's own scheduling delay is visible."""
    return subprocess.Popen([*(["nice", "-n", str(nice)] if nice else []), sys.executable,
                             "-c", BARE_LOOP, str(seconds)], stdout=subprocess.PIPE, text=True)


def _section(nice: int) -> list[str]:
    lat_fixed = asyncio.run(scenario(50.0, 0.0, 20.0, [], nice))
    lat_sync = asyncio.run(scenario(50.0, 0.0, 20.0, ["mavlink.tick_on_depth=true"], nice))
    bare = _bare_loop(35.0, nice)
    flood = asyncio.run(scenario(10.0, 5000.0, 20.0, [], nice))
    bare_out, _ = bare.communicate(timeout=120)
    bare_late = [float(x) for x in bare_out.split()]
    quiet = asyncio.run(scenario(10.0, 0.0, 30.0, [], nice))
    lines = ["Sensor message in → thruster message out (50 Hz SCALED_PRESSURE2, 10 Hz tick, "
             "engaged; newest depth sent before each RC_CHANNELS_OVERRIDE):", "",
             "| tick | thruster msgs | median ms | p99 ms | max ms | share ≤ 2 ms |",
             "|---|---|---|---|---|---|"]
    for name, r in (("fixed-rate (default)", lat_fixed),
                    ("`tick_on_depth = true`", lat_sync)):
        v = r["latency"]
        share = sum(1 for x in v if x <= 0.002) / len(v)
        lines.append(f"| {name} | {len(v)} | {_ms(statistics.median(v))} | "
                     f"{_ms(_pct(v, 0.99))} | {_ms(max(v))} | {share:.0%} |")
    late = flood["late"]
    dev = [abs(g - 0.1) for g in flood["gaps"]]
    over5 = sum(1 for x in late if x > 0.005) / len(late)
    lines += ["", "Tick jitter with a 5,000 msg/s ATTITUDE flood on the autopilot link "
              f"({flood['tx'] / flood['seconds']:.0f} msg/s sent to the service in all, "
              "10 Hz depth, engaged, 20 s):", "",
              "| measure | median ms | p99 ms | max ms | share > 5 ms |", "|---|---|---|---|---|",
              f"| tick start lateness (service's `late_s`) | {_ms(statistics.median(late))} | "
              f"{_ms(_pct(late, 0.99))} | {_ms(max(late))} | {over5:.1%} |",
              f"| thruster-message interval − 100 ms (as received) | "
              f"{_ms(statistics.median(dev))} | {_ms(_pct(dev, 0.99))} | {_ms(max(dev))} | "
              f"{sum(1 for x in dev if x > 0.005) / len(dev):.1%} |",
              f"| control: a bare asyncio loop sleeping to 10 Hz slots, same time | "
              f"{_ms(statistics.median(bare_late))} | {_ms(_pct(bare_late, 0.99))} | "
              f"{_ms(max(bare_late))} | "
              f"{sum(1 for x in bare_late if x > 0.005) / len(bare_late):.1%} |",
              "", "CPU share of the service process at 10 Hz (ArduSub-like input: 10 Hz "
              "depth and attitude, engaged, recorder on, Zenoh off, 30 s): "
              f"**{quiet['cpu'] * 100:.1f} % of one core**; under the 5,000 msg/s flood: "
              f"{flood['cpu'] * 100:.1f} %.", ""]
    return lines


def main() -> str:
    """Measure and return the Markdown section (default priority, then nice −10 if allowed)."""
    load = os.getloadavg()
    lines = ["## Runtime (`fathom run` on loopback)", "",
             f"Load average at the start: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} "
             f"on {os.cpu_count()} cores.", "", "### Default priority", ""]
    lines += _section(0)
    try:
        os.nice(-10)  # the fake autopilot's clock too, so both ends are served promptly
    except OSError:
        return "\n".join(lines)
    lines += ["### Service and benchmark at `nice -n -10`", ""]
    lines += _section(-10)
    return "\n".join(lines)


if __name__ == "__main__":
    print(main())
