"""Bad input on the wire, against a RUNNING service: ≥ 100,000 random and mutated MAVLink frames
on both of its links, and hypothesis on the message mappings with absurd values.

The service (`fathom run`) holds 4 m on a real `fathom sitl`. Its autopilot link goes through
a TCP proxy that forwards the SITL's frames intact and injects the fuzz between them (what a
noisy serial line or a misbehaving router does); its ground-station link gets the fuzz as
UDP datagrams from the ground station's own socket. The fuzz: random bytes, truncated frames,
frames from the autopilot's identity with absurd field values (NaN, ±inf, huge pressures and
distances, impossible enums), unknown message ids, bit-flipped frames, and floods of valid
frames; on the GCS side also commands, parameters, missions and setpoints with absurd values.
Plausible-but-wrong readings are not fuzz but spoofing (signing is the defence), so none are
sent. The service must keep its heartbeat, its tick rate and its engagement, and the SITL's
true depth must stay where it was.
"""

from __future__ import annotations

import csv
import itertools
import math
import random
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import RealTime, wait_for
from fault_rig import Rig, Row, running
from hypothesis import given, settings
from hypothesis import strategies as st
from tcp_proxy import TcpProxy as FuzzProxy

from config.settings import MavlinkSettings, Settings
from config.types import Measurement, Setpoint
from protocol.mavlink import messages as mm
from protocol.mavlink.defaults import STANDARD_SURFACE_HPA
from protocol.mavlink.dialect import MAV_FRAME_LOCAL_NED, MAV_STATE_ACTIVE
from protocol.mavlink.frames import new_mavlink
from service.core.tick import ControlCore, TickInputs

FRAMES_PER_LINK = 50_000
FUZZ_S = 15.0  # wall seconds the fuzz is spread over (both links at once)
SETTLE_S = 8.0  # SITL seconds before the fuzz starts
TARGET_M = 4.0
ABSURD = [math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38, -3.4e38]  # no valid value
BIG_INTS = [0, 1, 2**15 - 1, 2**16 - 1, 2**31 - 1, -(2**31)]


# -- the fuzz ---------------------------------------------------------------------------------

def absurd(rnd: random.Random) -> float:
    """A float no sensor could report."""
    return rnd.choice(ABSURD)


def sensor_frame(rnd: random.Random, mav: object) -> bytes:
    """A valid frame from the autopilot's identity whose values are absurd."""
    m: object = mav
    boot = rnd.choice([0, rnd.randrange(2**32)])
    kind = rnd.randrange(5)
    if kind == 0:  # absurd pressure: NaN, inf, ≤ 0, or beyond any ocean
        msg = m.scaled_pressure2_encode(boot, rnd.choice([*ABSURD, -5.0, 0.0]),  # type: ignore[attr-defined]
                                        absurd(rnd), rnd.choice(BIG_INTS[:3]))
    elif kind == 1:
        msg = m.vfr_hud_encode(absurd(rnd), absurd(rnd), rnd.randrange(-32768, 32767),  # type: ignore[attr-defined]
                               rnd.randrange(65536), absurd(rnd), absurd(rnd))
    elif kind == 2:
        msg = m.global_position_int_encode(boot, rnd.choice(BIG_INTS[3:]), rnd.choice(  # type: ignore[attr-defined]
            BIG_INTS[3:]), rnd.choice(BIG_INTS[3:]), rnd.choice([2**31 - 1, -(2**31)]),
            rnd.randrange(-32768, 32767), 0, 0, rnd.randrange(65536))
    elif kind == 3:  # no valid downward reading: wrong beam, out of its range, or invalid
        lo, hi = rnd.randrange(65536), rnd.randrange(65536)
        orientation, quality = rnd.choice([(25, 1), (rnd.randrange(256), 100), (25, 100)])
        d = min(rnd.choice([hi + 1, max(lo - 1, 0), rnd.randrange(65536)]), 65535)
        if orientation == 25 and quality != 1 and lo <= d <= hi:
            quality = 1  # a reading in range would be plausible, not absurd
        msg = m.distance_sensor_encode(boot, lo, hi, d, rnd.randrange(256),  # type: ignore[attr-defined]
                                       rnd.randrange(256), orientation, rnd.randrange(256),
                                       signal_quality=quality)
    else:  # attitude no vehicle holds: NaN, inf, or beyond ±90°
        msg = m.attitude_encode(boot, rnd.choice([*ABSURD, 2.0, -3.0]),  # type: ignore[attr-defined]
                                rnd.choice([*ABSURD, 1.7, -2.5]), absurd(rnd),
                                absurd(rnd), absurd(rnd), absurd(rnd))
    return bytes(msg.pack(m))


def gcs_frame(rnd: random.Random, mav: object, target: int = 191) -> bytes:
    """A valid ground-station frame to component 191 whose values are absurd."""
    m: object = mav
    kind = rnd.randrange(6)
    if kind == 0:  # known commands with impossible parameters (DENIED), unknown ones
        cmd = rnd.choice([186, 176, 400, 300, 193, 241, 511, rnd.randrange(65536)])
        params = [absurd(rnd) for _ in range(7)]
        if cmd == 400:
            params[0] = rnd.choice([math.nan, math.inf, 2.0, -1.0, 0.5])
        msg = m.command_long_encode(1, target, cmd, rnd.randrange(256), *params)  # type: ignore[attr-defined]
    elif kind == 1:
        msg = m.command_int_encode(1, target, rnd.randrange(256), rnd.choice([186, 176, 9999]),  # type: ignore[attr-defined]
                                   0, 0, absurd(rnd), absurd(rnd), absurd(rnd), absurd(rnd),
                                   rnd.choice(BIG_INTS[3:]), rnd.choice(BIG_INTS[3:]),
                                   absurd(rnd))
    elif kind == 2:
        name = rnd.choice([b"FTH_MAX_DEPTH", b"FTH_KP", b"FTH_MODE", b"\xff\x00junk",
                           bytes(rnd.randrange(256) for _ in range(16))])
        msg = m.param_set_encode(1, target, name, absurd(rnd), rnd.randrange(256))  # type: ignore[attr-defined]
    elif kind == 3:
        msg = m.param_request_read_encode(1, target, b"FTH_X", rnd.choice([*BIG_INTS[:3], -1]))  # type: ignore[attr-defined]
    elif kind == 4:
        msg = m.mission_count_encode(1, target, rnd.choice(BIG_INTS[:4]), rnd.randrange(256))  # type: ignore[attr-defined]
    else:  # streaming setpoint with impossible z
        msg = m.set_position_target_local_ned_encode(  # type: ignore[attr-defined]
            rnd.randrange(2**32), 1, target, MAV_FRAME_LOCAL_NED, 0, absurd(rnd), absurd(rnd),
            absurd(rnd), absurd(rnd), absurd(rnd), absurd(rnd), absurd(rnd), absurd(rnd),
            absurd(rnd), absurd(rnd), absurd(rnd))
    return bytes(msg.pack(m))


def flood_frame(rnd: random.Random, mav: object) -> bytes:
    """A valid, harmless frame from some other system (a flood)."""
    m: object = mav
    kind = rnd.randrange(3)
    if kind == 0:
        msg = m.heartbeat_encode(rnd.randrange(256), 8, rnd.randrange(256),  # type: ignore[attr-defined]
                                 rnd.randrange(2**32), rnd.randrange(256))
    elif kind == 1:
        msg = m.statustext_encode(rnd.randrange(8), bytes(rnd.randrange(1, 256)  # type: ignore[attr-defined]
                                                          for _ in range(50)))
    else:
        msg = m.named_value_float_encode(rnd.randrange(2**32), b"FUZZ", absurd(rnd))  # type: ignore[attr-defined]
    return bytes(msg.pack(m))


def unknown_id_frame(rnd: random.Random) -> bytes:
    """A MAVLink 2 frame with a message id no dialect defines (the CRC cannot check)."""
    payload = bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 60)))
    msg_id = rnd.choice([4242, 60000, 2**24 - 1, rnd.randrange(12000, 2**24)])
    head = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, rnd.randrange(256), 1, 1,
                       msg_id & 0xFFFF, msg_id >> 16)
    return head + payload + struct.pack("<H", rnd.randrange(65536))


def fuzz_stream(rnd: random.Random, n: int, valid: object, others: object,
                side: str) -> list[bytes]:
    """n fuzz frames (as byte chunks) for one link."""
    out: list[bytes] = []
    for _ in range(n):
        r = rnd.random()
        if r < 0.15:
            out.append(bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 120))))
        elif r < 0.30:
            f = sensor_frame(rnd, valid) if side == "autopilot" else gcs_frame(rnd, valid)
            out.append(f[:rnd.randrange(1, len(f))])
        elif r < 0.65:
            out.append(sensor_frame(rnd, valid) if side == "autopilot"
                       else gcs_frame(rnd, valid))
        elif r < 0.75:
            out.append(unknown_id_frame(rnd))
        elif r < 0.90:
            f = bytearray(sensor_frame(rnd, valid) if side == "autopilot"
                          else gcs_frame(rnd, valid))
            for _ in range(rnd.randrange(1, 4)):
                f[rnd.randrange(len(f))] ^= 1 << rnd.randrange(8)
            out.append(bytes(f))
        else:
            out.append(flood_frame(rnd, others))
    return out


# -- the autopilot link's proxy: tests/tcp_proxy.py -----------------------------------------

@pytest.fixture
def fuzzed(tmp_path: Path) -> Iterator[tuple[Rig, FuzzProxy, Path]]:
    """A service holding 4 m on a SITL, its autopilot link through the fuzzing proxy."""
    recordings = tmp_path / "recordings"
    proxy = FuzzProxy()  # on a port the OS picks; the SITL's port once the rig has one
    row = Row("fuzz", service={"mavlink.autopilot_url": f"tcp:127.0.0.1:{proxy.port}",
                               "recorder.enabled": True,
                               "recorder.directory": str(recordings)},
              target=(MAV_FRAME_LOCAL_NED, TARGET_M))
    rig = Rig(row, tmp_path)
    proxy.sitl_port = rig.port
    try:
        with running({row.name: rig}, SETTLE_S):
            yield rig, proxy, recordings
    finally:
        proxy.close()


def ticks_between(recordings: Path, t0: float, t1: float) -> list[dict[str, str]]:
    """Tick-log rows with wall time in [t0, t1)."""
    rows: list[dict[str, str]] = []
    for path in sorted(recordings.glob("*.ticks.csv")):
        with path.open(newline="") as f:
            rows += [r for r in csv.DictReader(f) if t0 <= float(r["wall_time_s"]) < t1]
    return rows


@pytest.mark.e2e
def test_running_service_survives_100k_fuzz_frames(fuzzed: tuple[Rig, FuzzProxy, Path],
                                                   realtime: RealTime) -> None:
    rig, proxy, recordings = fuzzed
    assert rig.engaged_at is not None, rig.log("service")[-2000:]
    rnd = random.Random(7)
    valid = new_mavlink(1, 1)  # the autopilot's identity: these reach the handlers
    others = new_mavlink(77, 42)
    gcs = new_mavlink(255, 190)
    streams = {"autopilot": fuzz_stream(rnd, FRAMES_PER_LINK, valid, others, "autopilot"),
               "gcs": fuzz_stream(rnd, FRAMES_PER_LINK, gcs, others, "gcs")}
    gcs_sock = rig.gcs.port
    assert rig.gcs.clients, "the service never reached the ground station"
    gcs_peer = next(iter(rig.gcs.clients))  # the service's GCS-link address (udpin learns it)
    sent = {"autopilot": 0, "gcs": 0}

    def pour(side: str) -> None:
        chunks = streams[side]
        start = time.monotonic()
        for i in range(0, len(chunks), 50):
            batch = chunks[i:i + 50]
            if side == "autopilot":
                proxy.inject(b"".join(batch))
            else:
                for j in range(0, len(batch), 5):
                    gcs_sock.sendto(b"".join(batch[j:j + 5]), gcs_peer)
            sent[side] += len(batch)
            ahead = start + FUZZ_S * (i + 50) / len(chunks) - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)

    wall0, t0 = time.time(), rig.t()
    threads = [threading.Thread(target=pour, args=(side,)) for side in streams]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    wall1, t1 = time.time(), rig.t()
    # the recorder flushes every 0.5 s: a row after the fuzz on disk means all before it are
    wait_for(lambda: ticks_between(recordings, wall1, math.inf), 30, "ticks after the fuzz on disk")
    assert sent["autopilot"] + sent["gcs"] >= 100_000

    assert rig.service is not None and rig.service.poll() is None, "service died"
    with rig.lock:
        beats = [(t, s) for (t, s, _) in rig.status if t0 <= t <= t1]
    assert beats, "no heartbeat during the fuzz"
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(beats)]
    realtime.check(max(gaps, default=0.0) < 3.0, f"heartbeat gap {max(gaps, default=0.0):.1f} s")
    assert all(s == MAV_STATE_ACTIVE for _, s in beats), "the service stopped controlling"
    assert not rig.said("failsafe", after=t0), [x[2] for x in rig.texts]

    ticks = ticks_between(recordings, wall0, wall1)
    expected = (wall1 - wall0) * 10.0
    assert len(ticks) >= 0.3 * expected, f"{len(ticks)} ticks, expected ~{expected:.0f}"
    realtime.check(len(ticks) >= 0.8 * expected, f"{len(ticks)} ticks, expected ~{expected:.0f}")
    assert all(r["engaged"] in ("True", "1") for r in ticks)

    z = [v for _, v in rig.series("SIM_Z", t0, t1 + 2.0)]
    assert z and max(abs(v - TARGET_M) for v in z) < 0.3, f"depth {min(z):.2f}..{max(z):.2f}"
    assert proxy.forwarded > 0


# -- hypothesis on the message mappings ---------------------------------------------------------

MAV = new_mavlink(1, 1)
FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                   st.sampled_from(ABSURD))


@settings(max_examples=400, deadline=None)
@given(press=FLOATS, surface=st.floats(800.0, 1100.0), alt=FLOATS,
       rel=st.integers(-(2**31), 2**31 - 1))
def test_depth_mappings_return_a_finite_depth_or_none(press: float, surface: float, alt: float,
                                                      rel: int) -> None:
    s = MavlinkSettings()
    msgs = [MAV.scaled_pressure2_encode(0, press, 0.0, 0), MAV.vfr_hud_encode(0, 0, 0, 0, alt, 0),
            MAV.global_position_int_encode(0, 0, 0, 0, rel, 0, 0, 0, 0)]
    for msg in msgs:
        for source in ("pressure", "vfr_hud", "global_position"):
            d = mm.depth_from(msg, MavlinkSettings(depth_source=source), surface)
            assert d is None or math.isfinite(d)
    d = mm.depth_from_scaled_pressure(msgs[0], surface, s)
    if d is not None:
        assert press > 0.0


@settings(max_examples=400, deadline=None)
@given(lo=st.integers(0, 65535), hi=st.integers(0, 65535), d=st.integers(0, 65535),
       orientation=st.integers(0, 255), quality=st.integers(0, 255), roll=FLOATS, pitch=FLOATS)
def test_altitude_mapping_never_returns_what_the_sensor_did_not_vouch_for(
        lo: int, hi: int, d: int, orientation: int, quality: int, roll: float,
        pitch: float) -> None:
    msg = MAV.distance_sensor_encode(0, lo, hi, d, 0, 0, orientation, 0, signal_quality=quality)
    h = mm.altitude_from_distance_sensor(msg, roll, pitch)
    if h is None:
        return
    assert orientation == 25 and quality != 1 and lo <= d <= hi
    assert math.isfinite(h) and 0.0 <= h <= d / 100.0 + 1e-9  # tilt only shortens the range


@settings(max_examples=150, deadline=None)
@given(values=st.lists(FLOATS, min_size=1, max_size=30))
def test_absurd_depths_through_the_mapping_never_reach_the_thrusters(values: list[float]) -> None:
    core = ControlCore(Settings())
    s = MavlinkSettings()
    surface = STANDARD_SURFACE_HPA
    good = mm.depth_to_pressure(TARGET_M, surface, s.water_density, s.gravity)
    t = 0.0
    for _ in range(30):
        t += 0.1
        core.tick(TickInputs(t, (Measurement(t, "depth", TARGET_M),)))
    assert core.engage(t) is None and core.set_setpoint(t, Setpoint("depth", TARGET_M)) is None
    steady = core.tick(TickInputs(t + 0.1, (Measurement(t + 0.1, "depth", TARGET_M),)))
    t += 0.1
    for press in values:  # one absurd pressure between good ones, at the sensor's rate
        t += 0.1
        msg = MAV.scaled_pressure2_encode(0, press if press != good else math.nan, 0.0, 0)
        d = mm.depth_from(msg, s, surface)
        meas = Measurement(t, "depth", math.nan if d is None else d, valid=d is not None)
        out = core.tick(TickInputs(t, (Measurement(t - 0.05, meas.kind, meas.value, meas.valid),
                                       Measurement(t, "depth", TARGET_M))))
        assert out.command.active
        assert abs(out.command.thrust_n - steady.command.thrust_n) < 1.0
