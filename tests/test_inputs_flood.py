"""A flood of valid sensor messages is decimated per kind before the tick (issue #12, item 12):
the observer gets a bounded batch, the dropped ones are counted and the operator is told at a
limited rate; a normal stream loses nothing."""

from __future__ import annotations

import math
from pathlib import Path

from test_inputs import AP, Rig, _m

from config.load import load
from config.settings import MavlinkSettings
from protocol.mavlink.autopilot import FLOOD_NOTICE_S, KEEP_MIN, keep_per_tick
from service.core.tick import ControlCore, TickInputs


def test_a_flood_of_depth_messages_gives_the_tick_a_bounded_batch(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    keep = rig.inputs.buffer.keep_per_tick
    assert keep == KEEP_MIN  # shipped 10 Hz sensors, 10 Hz tick
    for i in range(500):  # 5,000 msg/s for one 100 ms tick
        rig.pressure(1.0 + i * 0.0002, 4.0 + i * 1e-4)
    batch = rig.inputs.buffer.take()
    assert len(batch) == keep
    assert [m.t for m in batch] == [1.0 + i * 0.0002 for i in range(500 - keep, 500)]  # newest
    assert rig.inputs.stats.depth == 500 and rig.inputs.stats.depth_dropped == 500 - keep
    assert rig.inputs.buffer.take() == ()


def test_a_normal_stream_loses_nothing(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    for tick in range(20):
        t = tick * 0.1
        rig.pressure(t + 0.01, 4.0)
        rig.inputs.handle(_m(AP.distance_sensor_encode(int(t * 1000), 20, 5000, 300, 0, 0, 25,
                                                       0)), t + 0.02)
        kinds = sorted(m.kind for m in rig.inputs.buffer.take())
        assert kinds == ["altitude", "depth"]
    assert rig.inputs.stats.depth_dropped == rig.inputs.stats.altitude_dropped == 0
    assert rig.notices == []


def test_the_flood_is_said_with_its_rate_at_most_every_10_s(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    t = 0.0
    while t < 25.0:  # 5,000 msg/s for 25 s, ticks at 10 Hz
        for _ in range(500):
            t += 0.0002
            rig.pressure(t, 4.0)
        rig.inputs.buffer.take()
    said = [n for n in rig.notices if "flood" in n]
    assert 2 <= len(said) <= 1 + 25.0 / FLOOD_NOTICE_S, said
    rate = float(said[0].split(":")[1].split("/s")[0])
    assert said[0].startswith("depth flood: ") and 4500 < rate < 5000, said[0]


def test_keep_scales_with_the_sensor_rate_per_tick() -> None:
    assert keep_per_tick(MavlinkSettings(sensor_rate_hz=50.0, tick_hz=10.0)) == 10
    assert keep_per_tick(MavlinkSettings(sensor_rate_hz=10.0, tick_hz=20.0)) == KEEP_MIN


def test_the_observer_is_fed_the_bounded_batch(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    core = ControlCore(load(None))
    fed: list[int] = []  # depth samples the observer took in per tick (its own counters)
    stats = core.state.observer.depth.primary
    t = 0.0
    for _ in range(30):
        for _ in range(500):
            t += 0.0002
            rig.pressure(t, 4.0)
        batch = rig.inputs.buffer.take()
        before = stats.accepted + stats.rejected + stats.late_dropped
        out = core.tick(TickInputs(t, batch))
        fed.append(stats.accepted + stats.rejected + stats.late_dropped - before)
        assert fed[-1] == sum(1 for m in batch if m.kind == "depth")
    assert 0 < max(fed) <= rig.inputs.buffer.keep_per_tick
    est = out.record.estimate
    assert est is not None and math.isclose(est.z, 4.0, abs_tol=0.05)


def test_a_flood_of_garbage_does_not_crowd_out_the_good_sample(tmp_path: Path) -> None:
    rig = Rig(tmp_path)  # what the wire fuzz does: absurd pressures beside the real stream
    for tick in range(10):
        t = tick * 0.1
        rig.pressure(t + 0.001, 4.0)
        for i in range(50):
            rig.inputs.handle(_m(AP.scaled_pressure2_encode(0, [math.nan, 1e30, -5.0][i % 3],
                                                            0.0, 0)), t + 0.002 + i * 1e-4)
        batch = rig.inputs.buffer.take()
        good = [m for m in batch if m.valid and -2.0 <= m.value <= 11000.0]
        assert [round(m.value, 3) for m in good] == [4.0]
        assert len(batch) == 1 + rig.inputs.buffer.keep_per_tick  # and enough garbage to flag it
    assert rig.inputs.stats.depth_dropped == 10 * (50 - rig.inputs.buffer.keep_per_tick)
