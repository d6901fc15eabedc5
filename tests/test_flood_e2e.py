"""A flood of VALID depth messages on the autopilot link must not starve the control tick.

Issue #12, item 12: 5,000 relevant depth messages/s (the autopilot's own SCALED_PRESSURE2,
the depth source of the shipped profile) slowed the tick to ~8 Hz with no failsafe, because
every sample was buffered for the next tick and fed to the observer (~500 per tick). The
service now keeps a bounded number of samples per kind per tick, counts the rest as dropped
and says so ("depth flood: N/s dropped").

A real `fathom sitl` and `fathom run` holding 4 m; the autopilot link goes through
`tcp_proxy.TcpProxy`, which repeats the SITL's newest SCALED_PRESSURE2 frame 5,000 times a
second between the SITL's own frames (so every flooded sample says the true depth). The tick
is judged on the flight recorder's tick log (the service's own tick timestamps), not on the
test's clock.
"""

from __future__ import annotations

import csv
import itertools
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import RealTime, wait_for
from fault_rig import MAV_STATE_ACTIVE, Rig
from tcp_proxy import TcpProxy, proxied_rig

from protocol.mavlink.dialect import mavlink2

FLOOD_HZ = 5_000
FLOOD_S = 12.0  # wall seconds of flood
SETTLE_S = 8.0  # SITL seconds before the flood
TARGET_M = 4.0
BATCH = 50  # frames per write to the service


@pytest.fixture
def flooded(tmp_path: Path) -> Iterator[tuple[Rig, TcpProxy, Path]]:
    """A service holding 4 m on a SITL, its autopilot link through the proxy."""
    recordings = tmp_path / "recordings"
    with proxied_rig(tmp_path, "flood", SETTLE_S, service={
            "recorder.enabled": True, "recorder.directory": str(recordings)}) as (rig, proxy):
        yield rig, proxy, recordings


def tick_times(recordings: Path, wall0: float, wall1: float) -> list[float]:
    """The service's own tick timestamps (`time_s`) of ticks with wall time in [wall0, wall1)."""
    out: list[float] = []
    for path in sorted(recordings.glob("*.ticks.csv")):
        with path.open(newline="") as f:
            out += [float(r["time_s"]) for r in csv.DictReader(f)
                    if wall0 <= float(r["wall_time_s"]) < wall1]
    return out


def pour(proxy: TcpProxy, stop: threading.Event, sent: list[int]) -> None:
    """Repeat the SITL's newest depth frame FLOOD_HZ times a second until stopped."""
    start = time.monotonic()
    while not stop.is_set():
        frame = proxy.last_down.get(mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE2)
        if frame is not None:
            proxy.inject(frame * BATCH)
            sent[0] += BATCH
        ahead = start + sent[0] / FLOOD_HZ - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
        elif frame is None:
            time.sleep(0.01)


@pytest.mark.e2e
def test_5000_valid_depth_messages_per_second_do_not_starve_the_tick(
        flooded: tuple[Rig, TcpProxy, Path], realtime: RealTime) -> None:
    rig, proxy, recordings = flooded
    assert rig.engaged_at is not None, rig.log("service")[-2000:]
    stop, sent = threading.Event(), [0]
    th = threading.Thread(target=pour, args=(proxy, stop, sent), daemon=True)
    t_flood, wall0 = rig.t(), time.time()
    th.start()
    time.sleep(FLOOD_S)
    stop.set()
    th.join()
    wall1, t_end = time.time(), rig.t()
    # the recorder flushes every 0.5 s: a row after the flood on disk means all before it are
    wait_for(lambda: tick_times(recordings, wall1, math.inf), 30, "ticks after the flood on disk")
    rate = sent[0] / (wall1 - wall0)
    assert rate > 0.8 * FLOOD_HZ, f"the flood reached only {rate:.0f} msg/s"

    assert rig.service is not None and rig.service.poll() is None, "service died"
    times = tick_times(recordings, wall0 + 1.0, wall1)  # the first second fills the pipes
    span = times[-1] - times[0]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    # 10 Hz: ~10 ticks per second of the service's own clock. Before the fix ~8 Hz with
    # 318 ms gaps; the bound is generous for a loaded 2-core machine.
    assert times and span > 0.5 * FLOOD_S, f"{len(times)} ticks recorded during the flood"
    realtime.check(len(times) - 1 >= 9.0 * span, f"{len(times)} ticks in {span:.1f} s")
    realtime.check(max(gaps) < 0.3, f"tick gap {max(gaps) * 1e3:.0f} ms")

    flood_said = rig.said("depth flood", after=t_flood)
    assert flood_said, [x[2] for x in rig.texts]
    assert flood_said[0][1] <= 4  # WARNING or worse
    assert len(flood_said) <= 2 + (t_end - t_flood) / 10.0, "the warning is not rate-limited"
    with rig.lock:
        beats = [s for (t, s, _) in rig.status if t_flood <= t <= t_end]
    assert beats and all(s == MAV_STATE_ACTIVE for s in beats), "stopped controlling"
    assert not rig.said("failsafe", after=t_flood), [x[2] for x in rig.texts]
    z = [v for _, v in rig.series("SIM_Z", t_flood, t_end)]
    assert z and max(abs(v - TARGET_M) for v in z) < 0.3, f"depth {min(z):.2f}..{max(z):.2f}"
