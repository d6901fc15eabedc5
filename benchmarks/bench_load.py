"""Tick period and jitter of a running `fathom run` while 10,000 msg/s flood each of its links.

A real `fathom sitl` (UDP endpoint) and a real `fathom run` holding 4 m; the service's flight
recorder logs every tick (`time_s`, `late_s`). Phase 1: no flood. Phase 2: 10,000 valid
MAVLink messages per second on the autopilot link (the autopilot's SYSTEM_TIME and the
HEARTBEATs of other systems, as a chatty router forwards them) and 10,000 on the
ground-station link (HEARTBEAT, NAMED_VALUE_FLOAT, and in every hundred a PARAM_REQUEST_READ
the service must answer). Phase 3: 5,000 RELEVANT depth messages per second on the autopilot
link — SCALED_PRESSURE2 from the autopilot's identity saying 4 m, the depth source of the
shipped profile (issue #12: before the per-tick decimation in `Inputs` each of them waited for
the next tick and went to the observer, ~500 a tick). Reported: ticks, period median and p99,
jitter p99 (|period − 1/tick_hz|), worst lateness, missed ticks (a tick that started more than
one period late), the service's CPU share, and whether it stayed engaged. A bare asyncio loop
sleeping to 10 Hz slots in the benchmark's own process is the control: what it shows is the
machine.
Target: no missed tick at 10 Hz.
"""

from __future__ import annotations

import asyncio
import csv
import itertools
import math
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from protocol.mavlink.dialect import mavutil

ROOT = Path(__file__).resolve().parent.parent
RATE_PER_LINK = 10_000  # messages per second on each link
DEPTH_RATE = 5_000  # phase 3: depth messages per second on the autopilot link
DEPTH_M = 4.0
PHASE_S = 20.0
BATCH = 20  # messages per datagram


def free_udp_port() -> int:
    """A UDP port free on loopback now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def flood_frames(side: str) -> list[bytes]:
    """A pool of valid frames for one link, batched into datagrams."""
    ap = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    other = mavutil.mavlink.MAVLink(None, srcSystem=42, srcComponent=7)
    gcs = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frames: list[bytes] = []
    for i in range(1000):
        if side == "autopilot":
            msg, enc = ((ap.system_time_encode(i, i), ap) if i % 2 else
                        (other.heartbeat_encode(6, 8, 0, 0, 4), other))
        elif i % 100 == 0:
            msg, enc = gcs.param_request_read_encode(1, 191, b"FTH_MODE", -1), gcs
        else:
            msg, enc = ((gcs.heartbeat_encode(6, 8, 0, 0, 4), gcs) if i % 2 else
                        (gcs.named_value_float_encode(i, b"LOAD", float(i)), gcs))
        frames.append(bytes(msg.pack(enc)))
    return [b"".join(frames[i:i + BATCH]) for i in range(0, len(frames), BATCH)]


def depth_frames() -> list[bytes]:
    """Valid SCALED_PRESSURE2 frames from the autopilot (1, 1) at DEPTH_M, batched."""
    from config.load import load
    from protocol.mavlink.defaults import STANDARD_SURFACE_HPA
    from protocol.mavlink.messages import depth_to_pressure

    m = load(None).mavlink
    ap = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    press = depth_to_pressure(DEPTH_M, STANDARD_SURFACE_HPA, m.water_density, m.gravity)
    frames = [bytes(ap.scaled_pressure2_encode(i, press, 0.0, 1500).pack(ap))
              for i in range(1000)]
    return [b"".join(frames[i:i + BATCH]) for i in range(0, len(frames), BATCH)]


def flood(port: int, datagrams: list[bytes], stop: threading.Event,
          sent: dict[str, int], side: str, sock: socket.socket | None = None,
          peer: tuple[str, int] | None = None, rate: int = RATE_PER_LINK) -> None:
    """Send `rate` messages/s in BATCH-sized datagrams until stopped."""
    s = sock or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    to = peer or ("127.0.0.1", port)
    period = BATCH / rate
    nxt = time.monotonic()
    i = 0
    while not stop.is_set():
        s.sendto(datagrams[i % len(datagrams)], to)
        sent[side] += BATCH
        i += 1
        nxt += period
        delay = nxt - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def control_loop(stop: threading.Event, late: list[tuple[float, float]]) -> None:
    """A bare asyncio loop sleeping to 10 Hz slots: its lateness is the machine's, not ours."""
    async def run() -> None:
        loop = asyncio.get_running_loop()
        slot = loop.time()
        while not stop.is_set():
            slot += 0.1
            await asyncio.sleep(max(slot - loop.time(), 0.0))
            now = loop.time()
            late.append((time.time(), max(now - slot, 0.0)))
            if now - slot > 0.1:
                slot += math.floor((now - slot) / 0.1) * 0.1

    asyncio.run(run())


def tick_stats(rows: list[dict[str, str]], period: float) -> dict[str, float]:
    """Period, jitter, lateness and missed ticks of tick-log rows."""
    t = [float(r["time_s"]) for r in rows]
    late = [float(r["late_s"]) for r in rows]
    periods = [b - a for a, b in itertools.pairwise(t)]
    jitter = sorted(abs(p - period) for p in periods)
    ps = sorted(periods)
    return {"ticks": len(rows), "median_ms": statistics.median(ps) * 1e3,
            "p99_ms": ps[int(0.99 * (len(ps) - 1))] * 1e3,
            "jitter_p99_ms": jitter[int(0.99 * (len(jitter) - 1))] * 1e3,
            "late_max_ms": max(late) * 1e3,
            "missed": float(sum(1 for x in late if x > period)),
            "engaged": float(all(r["engaged"] in ("True", "1") for r in rows))}


def measure() -> dict[str, dict[str, float]]:
    """Run both phases and return their figures."""
    tmp = Path(tempfile.mkdtemp(prefix="bench_load_"))
    ap_port = free_udp_port()
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                     source_component=190)
    gcs_port = int(gcs.port.getsockname()[1])
    rec = tmp / "rec"
    sets = {"mavlink.autopilot_url": f'"udpin:127.0.0.1:{ap_port}"',
            "mavlink.gcs_url": f'"udpout:127.0.0.1:{gcs_port}"',
            "service.state_dir": f'"{tmp / "state"}"', "telemetry.enabled": "false",
            "recorder.enabled": "true", "recorder.directory": f'"{rec}"'}
    args = [sys.executable, "-m", "service", "run"]
    for k, v in sets.items():
        args += ["--set", f"{k}={v}"]
    service = subprocess.Popen(args, cwd=ROOT, stdout=(tmp / "service.log").open("wb"),
                               stderr=subprocess.STDOUT)
    sitl = subprocess.Popen([sys.executable, "-m", "service", "sitl", "--endpoint",
                             f"udpout:127.0.0.1:{ap_port}", "--depth", "4", "--arm",
                             "--failsafe-timeout", "0", "--truth-hz", "0"],
                            cwd=ROOT, stdout=(tmp / "sitl.log").open("wb"),
                            stderr=subprocess.STDOUT)
    stop, sent = threading.Event(), {"autopilot": 0, "gcs": 0}
    try:
        engaged = False
        deadline = time.monotonic() + 90.0
        while not engaged:
            if time.monotonic() > deadline:
                raise RuntimeError("service did not engage: " +
                                   (tmp / "service.log").read_text()[-2000:])
            m = gcs.recv_match(blocking=True, timeout=0.5)
            if m is None or m.get_srcComponent() != 191:
                continue
            if m.get_type() == "HEARTBEAT":
                gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
                gcs.mav.command_long_send(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            elif m.get_type() == "COMMAND_ACK" and m.command == 400 and m.result == 0:
                engaged = True
                gcs.mav.command_long_send(1, 191, 186, 0, 4.0, 1, 0, 0, 0, 0, 0)
        time.sleep(3.0)
        control: list[tuple[float, float]] = []
        ctl = threading.Thread(target=control_loop, args=(stop, control))
        ctl.start()
        phases: dict[str, tuple[float, float, float]] = {}
        w0, c0 = time.time(), cpu_s(service.pid)
        time.sleep(PHASE_S)
        phases["no flood"] = (w0, time.time(), cpu_s(service.pid) - c0)
        peer = next(iter(gcs.clients))
        threads = [threading.Thread(target=flood, args=(ap_port, flood_frames("autopilot"),
                                                        stop, sent, "autopilot")),
                   threading.Thread(target=flood, args=(0, flood_frames("gcs"), stop, sent,
                                                        "gcs", gcs.port, peer))]
        for th in threads:
            th.start()
        time.sleep(1.0)
        w0, c0, s0 = time.time(), cpu_s(service.pid), dict(sent)
        time.sleep(PHASE_S)
        w1 = time.time()
        phases["10,000 msg/s on each link"] = (w0, w1, cpu_s(service.pid) - c0)
        rates = {k: (sent[k] - s0[k]) / (w1 - w0) for k in sent}
        stop.set()
        for th in threads:
            th.join()
        stop.clear()  # phase 3: relevant depth messages
        sent["depth"] = 0
        th = threading.Thread(target=flood, args=(ap_port, depth_frames(), stop, sent, "depth"),
                              kwargs={"rate": DEPTH_RATE})
        th.start()
        time.sleep(1.0)
        w0, c0, s0 = time.time(), cpu_s(service.pid), dict(sent)
        time.sleep(PHASE_S)
        w1 = time.time()
        phases[f"{DEPTH_RATE:,} depth msg/s on the autopilot link"] = (
            w0, w1, cpu_s(service.pid) - c0)
        rates["depth"] = (sent["depth"] - s0["depth"]) / (w1 - w0)
        stop.set()
        th.join()
        time.sleep(1.5)  # the recorder flushes every 0.5 s
        rows: list[dict[str, str]] = []
        for path in sorted(rec.glob("*.ticks.csv")):
            with path.open(newline="") as f:
                rows += list(csv.DictReader(f))
        ctl.join()
        out: dict[str, dict[str, float]] = {}
        for name, (a, b, cpu) in phases.items():
            sel = [r for r in rows if a <= float(r["wall_time_s"]) < b]
            ctl_late = sorted(x for t, x in control if a <= t < b)
            out[name] = dict(tick_stats(sel, 0.1), cpu_pct=100.0 * cpu / (b - a),
                             control_late_p99_ms=ctl_late[int(0.99 * (len(ctl_late) - 1))] * 1e3,
                             control_missed=float(sum(1 for x in ctl_late if x > 0.1)))
        out["10,000 msg/s on each link"].update(
            sent_autopilot=rates["autopilot"], sent_gcs=rates["gcs"], sent_depth=rates["depth"])
        out["dropped"] = {"depth_dropped": float(_dropped(tmp / "service.log"))}
        return out
    finally:
        stop.set()
        for proc in (service, sitl):
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        gcs.close()
        shutil.rmtree(tmp, ignore_errors=True)


def _dropped(log: Path) -> int:
    """How often the service said "depth flood: N/s dropped" (rate-limited, ≤ 1 per 10 s)."""
    return log.read_text(errors="replace").count("depth flood:")


def main() -> str:
    """The Markdown section of docs/benchmarks.md ("Load")."""
    res = measure()
    lines = ["## Load", "",
             "`benchmarks/bench_load.py`: a real `fathom run` holding 4 m on a real `fathom "
             "sitl` (UDP), 10 Hz tick, figures from its flight recorder's tick log over "
             f"{PHASE_S:g} s per phase. Target: no missed tick at 10 Hz.", "",
             "| phase | ticks | period median ms | period p99 ms | jitter p99 ms | "
             "worst lateness ms | missed ticks | service CPU % | stayed engaged | "
             "control loop: lateness p99 ms, missed |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    dropped = res.pop("dropped")["depth_dropped"]
    for name, r in res.items():
        lines.append(f"| {name} | {r['ticks']:.0f} | {r['median_ms']:.1f} | {r['p99_ms']:.1f} "
                     f"| {r['jitter_p99_ms']:.2f} | {r['late_max_ms']:.2f} | "
                     f"{r['missed']:.0f} | {r['cpu_pct']:.0f} | "
                     f"{'yes' if r['engaged'] else 'NO'} | "
                     f"{r['control_late_p99_ms']:.2f}, {r['control_missed']:.0f} |")
    flood_row = res["10,000 msg/s on each link"]
    lines += ["", f"Flood actually sent: {flood_row['sent_autopilot']:.0f} msg/s on the "
              f"autopilot link, {flood_row['sent_gcs']:.0f} msg/s on the ground-station link, "
              f"{flood_row['sent_depth']:.0f} depth msg/s in phase 3; the service said "
              f"'depth flood' {dropped:.0f} times."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(main())
