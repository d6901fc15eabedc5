"""`fathom sitl` as a real process, driven over TCP with the project's own Link."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import subprocess
import sys
import time
import tty
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import stop_process

from config.settings import MavlinkSettings
from protocol.mavlink import messages as mm
from protocol.mavlink.frames import FrameSplitter, LinkStats, new_mavlink
from protocol.mavlink.link import Link, open_link
from protocol.mavlink.sinks import RcOverrideSink

ROOT = Path(__file__).resolve().parent.parent
DEADLINE_S = 30.0


@contextlib.contextmanager
def start_sitl(tmp_path: Path, *extra: str) -> Iterator[tuple[int, Path]]:
    """A SITL process (by default on a free TCP port); yields (the port or baud it reports,
    truth CSV path) once it is ready; always killed."""
    log = tmp_path / "sitl.log"
    truth = tmp_path / "truth.csv"
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service", "sitl", "--endpoint", "tcpin:127.0.0.1:0",
             "--depth", "2", "--truth-hz", "10", "--truth-file", str(truth), *extra],
            cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + DEADLINE_S
        port = None
        while port is None:
            m = re.search(r"ready on \S+:(\d+) \(", log.read_text())
            if m:
                port = int(m.group(1))
            elif proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"sitl did not start: {log.read_text()}")
            else:
                time.sleep(0.05)
        yield port, truth
    finally:
        stop_process(proc)


@pytest.fixture
def sitl(tmp_path: Path) -> Iterator[tuple[int, Path]]:
    """The default SITL process."""
    with start_sitl(tmp_path) as running:
        yield running


class Watch:
    """Everything received, with arrival times."""

    def __init__(self) -> None:
        self.msgs: list[tuple[float, Any]] = []

    def __call__(self, msg: Any) -> None:
        self.msgs.append((time.monotonic(), msg))

    def of(self, kind: str, since: float = 0.0) -> list[Any]:
        return [m for t, m in self.msgs if t >= since and m.get_type() == kind]

    def truth(self, name: str) -> float | None:
        vals = [m.value for m in self.of("NAMED_VALUE_FLOAT") if m.name == name]
        return vals[-1] if vals else None


async def until(cond: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


async def ack(link: Link, watch: Watch, cmd: int, *params: float) -> int:
    """Send a COMMAND_LONG to the autopilot and wait for its ACK's result."""
    since = time.monotonic()
    p = [*params, *([0.0] * (7 - len(params)))]
    link.send(link.mav.command_long_encode(1, 1, cmd, 0, *p))
    await until(lambda: any(a.command == cmd for a in watch.of("COMMAND_ACK", since)),
                f"ACK of {cmd}")
    return int(next(a.result for a in watch.of("COMMAND_ACK", since) if a.command == cmd))


@pytest.mark.e2e
def test_sitl_arms_streams_obeys_override_and_fails_safe(sitl: tuple[int, Path]) -> None:
    port, truth = sitl

    async def body() -> None:
        watch = Watch()
        link = await open_link(f"tcp:127.0.0.1:{port}", source_system=255,
                               source_component=190, on_message=watch)
        try:
            assert await link.wait_connected(DEADLINE_S)
            await until(lambda: bool(watch.of("HEARTBEAT")), "heartbeat")
            hb = watch.of("HEARTBEAT")[-1]
            assert (hb.type, hb.autopilot, hb.custom_mode) == (12, 3, 19)

            # rates: ask 20 Hz of SCALED_PRESSURE2 (default 2 Hz), compare counts per heartbeat
            assert await ack(link, watch, 511, 137, 50_000) == 0
            t0 = time.monotonic()
            await until(lambda: len(watch.of("HEARTBEAT", t0)) >= 3, "3 heartbeats")
            hb_times = [t for t, m in watch.msgs if t >= t0 and m.get_type() == "HEARTBEAT"]
            window = [m for t, m in watch.msgs if hb_times[0] <= t < hb_times[2]
                      and m.get_type() == "SCALED_PRESSURE2"]
            assert len(window) >= 20  # ≈ 40 in two heartbeat periods; the default gives 4

            # arm, then override downwards: the true depth increases
            assert await ack(link, watch, 400, 1) == 0
            sink = RcOverrideSink(MavlinkSettings())
            z0 = watch.truth("SIM_Z")
            assert z0 is not None
            start = time.monotonic()
            while time.monotonic() - start < 4.0:
                sink.send(link, 60.0)
                await asyncio.sleep(0.1)
            z1 = watch.truth("SIM_Z")
            assert z1 is not None and z1 > z0 + 0.3
            sp2 = watch.of("SCALED_PRESSURE2")[-1]
            depth = mm.depth_from_scaled_pressure(sp2, 1013.25, MavlinkSettings())
            assert depth is not None and depth > z0 + 0.3

            # silence: neutral, then the failsafe disarms with ArduSub's text
            quiet = time.monotonic()
            await until(lambda: any(s.text == "Lost manual control"
                                    for s in watch.of("STATUSTEXT", quiet)), "failsafe")
            await until(lambda: not mm.is_armed(watch.of("HEARTBEAT")[-1]), "disarmed")
            assert watch.truth("SIM_U") == 0.0

            # a commanded reboot: heartbeats pause, then return with default rates
            assert await ack(link, watch, 246, 1) == 0
            down = time.monotonic()
            await until(lambda: any("ArduSub" in s.text for s in watch.of("STATUSTEXT", down)),
                        "boot banner")
            t1 = time.monotonic()
            await until(lambda: len(watch.of("HEARTBEAT", t1)) >= 3, "heartbeats after boot")
            hb_times = [t for t, m in watch.msgs if t >= t1 and m.get_type() == "HEARTBEAT"]
            window = [m for t, m in watch.msgs if hb_times[0] <= t < hb_times[2]
                      and m.get_type() == "SCALED_PRESSURE2"]
            assert len(window) <= 8  # back to 2 Hz until the rates are asked again
        finally:
            await link.close()

    asyncio.run(body())
    header = truth.read_text().splitlines()[0]
    assert header.startswith("t_s,depth_m,velocity_mps,thrust_n,rpm_pct")


@pytest.mark.e2e
def test_sitl_applies_faults_from_the_command_line_and_a_scenario_file(tmp_path: Path) -> None:
    scenario = tmp_path / "faulty.toml"
    scenario.write_text('base = "step"\n\n[[faults]]\nkind = "depth-nan"\nstart_s = 0.0\n'
                        'duration_s = 1000.0\n')
    with start_sitl(tmp_path, "--scenario-file", str(scenario),
                    "--fault", "thruster-stuck:60@0") as (port, _):
        async def body() -> None:
            watch = Watch()
            link = await open_link(f"tcp:127.0.0.1:{port}", source_system=255,
                                   source_component=190, on_message=watch)
            try:
                await until(lambda: len(watch.of("SCALED_PRESSURE2")) >= 2, "pressure")
                assert all(math.isnan(m.press_abs) for m in watch.of("SCALED_PRESSURE2"))
                z0 = watch.truth("SIM_Z")
                await until(lambda: (watch.truth("SIM_Z") or 0.0) > (z0 or 0.0) + 0.2,
                            "the stuck thruster to push the disarmed vehicle down")
                assert not mm.is_armed(watch.of("HEARTBEAT")[-1])
            finally:
                await link.close()
        asyncio.run(body())


@pytest.mark.e2e
def test_sitl_bad_options_exit_2_with_one_line(tmp_path: Path) -> None:
    for args in (["--fault", "depth-spike@3"], ["--endpoint", "tcp:nowhere"],
                 ["--scenario", "no-such-world"]):
        done = subprocess.run([sys.executable, "-m", "service", "sitl", *args], cwd=ROOT,
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2, done
        assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr


@pytest.mark.e2e
def test_sitl_over_udp_and_serial_endpoints(tmp_path: Path) -> None:
    """The same autopilot behind `udpout:` (to our udpin) and a serial pty."""
    async def over_udp() -> None:
        watch = Watch()
        link = await open_link("udpin:127.0.0.1:0", source_system=255, source_component=190,
                               on_message=watch)
        assert link.local_address is not None
        with start_sitl(tmp_path, "--endpoint", f"udpout:127.0.0.1:{link.local_address[1]}"):
            try:
                await until(lambda: bool(watch.of("HEARTBEAT")), "heartbeat over UDP")
                assert await ack(link, watch, 400, 1) == 0
            finally:
                await link.close()

    async def over_serial() -> None:
        master, slave = os.openpty()
        tty.setraw(master)
        watch = Watch()
        splitter = FrameSplitter(new_mavlink(), LinkStats())
        loop = asyncio.get_running_loop()
        loop.add_reader(master, lambda: [watch(m) for m in splitter.feed(os.read(master, 4096))])
        gcs = new_mavlink(255, 190)
        try:
            with start_sitl(tmp_path, "--endpoint", f"serial:{os.ttyname(slave)}:57600"):
                await until(lambda: bool(watch.of("HEARTBEAT")), "heartbeat over serial")
                since = time.monotonic()
                os.write(master, gcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0,
                                                         0).pack(gcs))
                await until(lambda: any(a.command == 400 and a.result == 0
                                        for a in watch.of("COMMAND_ACK", since)), "arm ACK")
        finally:
            loop.remove_reader(master)
            os.close(master)
            os.close(slave)

    asyncio.run(over_udp())
    asyncio.run(over_serial())
