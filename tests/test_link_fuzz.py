"""Fuzzing the real parser path and the SITL/mapping handlers with hypothesis.

Random bytes, truncated frames, mutated frames and unknown message ids go through
`FrameSplitter` (what every Link transport feeds); absurd field values go to the SITL's
`handle` and the message mappings. Nothing may raise, and every intact frame must come out.
"""

from __future__ import annotations

import asyncio
import math
import os
import random
import struct
from typing import Any

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from config.settings import MavlinkSettings, Settings
from protocol.mavlink import messages as mm
from protocol.mavlink.dialect import mavlink2
from protocol.mavlink.frames import FrameSplitter, LinkStats, new_mavlink
from protocol.mavlink.link import open_link
from sim.autopilot import SitlAutopilot, SitlOptions, _default_world
from sim.faults import FaultSet

ENC = new_mavlink(1, 1)
FUZZ = settings(max_examples=200, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def frames(n: int, seed: int) -> list[bytes]:
    """n distinct valid frames of assorted types."""
    rnd = random.Random(seed)
    out = []
    for i in range(n):
        kind = i % 4
        if kind == 0:
            m = ENC.heartbeat_encode(12, 3, 81, 19, 3)
        elif kind == 1:
            m = ENC.attitude_encode(i, rnd.uniform(-1, 1), rnd.uniform(-1, 1), 0, 0, 0, 0)
        elif kind == 2:
            m = ENC.scaled_pressure2_encode(i, rnd.uniform(900, 3000), 0.0, 1500)
        else:
            m = ENC.statustext_encode(6, f"status {i}".encode())
        out.append(bytes(m.pack(ENC)))
    return out


def split(data: bytes, cuts: list[int]) -> list[bytes]:
    """Cut a stream into chunks at the given positions (how TCP may deliver it)."""
    points = sorted({c % (len(data) + 1) for c in cuts})
    pieces, last = [], 0
    for p in points:
        pieces.append(data[last:p])
        last = p
    pieces.append(data[last:])
    return pieces


def feed_all(chunks: list[bytes]) -> tuple[list[Any], LinkStats]:
    stats = LinkStats()
    splitter = FrameSplitter(new_mavlink(), stats)
    out: list[Any] = []
    for c in chunks:
        out.extend(splitter.feed(c))
    out.extend(splitter.feed(b"", final=True))  # end of stream: flush stray markers
    return out, stats


def unknown_frame(msg_id: int, payload: bytes) -> bytes:
    """A well-formed v2 frame with a message id outside the dialect (any CRC)."""
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 1, 1,
                         msg_id & 0xFFFF, msg_id >> 16)
    return header + payload + b"\x12\x34"


def assert_all_arrive(msgs: list[Any], expected: list[bytes], real: list[bytes]) -> None:
    """Every expected frame came out, in order.

    Garbage forms a frame that passes length and CRC checks once in about 65,536 false
    starts; such a false frame may cover real ones, a limit of any MAVLink parser, so an
    example where one appeared is discarded rather than counted as a failure.
    """
    got = [bytes(m.get_msgbuf()) for m in msgs]
    assume(all(g in real for g in got))
    it = iter(got)
    assert all(any(f == g for g in it) for f in expected)


@FUZZ
@given(st.binary(max_size=4096), st.lists(st.integers(0, 5000), max_size=20))
def test_random_bytes_never_raise_and_are_accounted(data: bytes, cuts: list[int]) -> None:
    msgs, stats = feed_all(split(data, cuts))
    assert stats.rx_bad_bytes <= len(data)
    assert all(m.get_type() != "BAD_DATA" for m in msgs)


@FUZZ
@given(st.integers(1, 30), st.integers(0, 2**31), st.lists(st.binary(max_size=300),
                                                           max_size=31),
       st.lists(st.integers(0, 20000), max_size=30))
def test_every_frame_survives_garbage_between_frames(n: int, seed: int, junk: list[bytes],
                                                     cuts: list[int]) -> None:
    good = frames(n, seed)
    stream = b"".join(f + (junk[i] if i < len(junk) else b"") for i, f in enumerate(good))
    msgs, _ = feed_all(split(stream, cuts))
    assert_all_arrive(msgs, good, good)


@FUZZ
@given(st.integers(2, 20), st.integers(0, 2**31), st.data())
def test_truncated_frames_lose_only_themselves(n: int, seed: int, data: st.DataObject) -> None:
    good = frames(n, seed)
    cut = data.draw(st.sets(st.integers(0, n - 1), max_size=n))
    stream = b""
    kept = []
    for i, f in enumerate(good):
        if i in cut:
            stream += f[:data.draw(st.integers(1, len(f) - 1))]
        else:
            stream += f
            kept.append(f)
    msgs, _ = feed_all([stream])
    assert_all_arrive(msgs, kept, good)


@FUZZ
@given(st.integers(2, 20), st.integers(0, 2**31), st.data())
def test_mutated_frames_never_raise_and_intact_ones_arrive(n: int, seed: int,
                                                           data: st.DataObject) -> None:
    good = frames(n, seed)
    victim = data.draw(st.integers(0, n - 1))
    bad = bytearray(good[victim])
    for _ in range(data.draw(st.integers(1, 8))):
        bad[data.draw(st.integers(0, len(bad) - 1))] = data.draw(st.integers(0, 255))
    stream = b"".join(bytes(bad) if i == victim else f for i, f in enumerate(good))
    msgs, _ = feed_all([stream])
    assert_all_arrive(msgs, [f for i, f in enumerate(good) if i != victim], good)


@FUZZ
@given(st.integers(0, 2**24 - 1), st.binary(max_size=255), st.integers(0, 2**31))
def test_unknown_message_ids_are_counted_and_skipped(msg_id: int, payload: bytes,
                                                     seed: int) -> None:
    good = frames(3, seed)
    known = msg_id in mavlink2.mavlink_map
    stream = good[0] + unknown_frame(msg_id, payload) + good[1] + good[2]
    msgs, stats = feed_all([stream])
    assert_all_arrive(msgs, good, good)
    if not known:
        assert stats.rx_unknown >= 1


def _fields(msg_cls: Any, draw: Any) -> list[Any]:
    """Absurd but type-correct values for every field of a message class."""
    values: list[Any] = []
    for name, ftype, length in zip(msg_cls.fieldnames, msg_cls.fieldtypes,
                                   msg_cls.array_lengths, strict=True):
        del name
        if ftype == "char":
            values.append(draw(st.binary(max_size=max(length, 1))))
            continue
        if ftype in ("float", "double"):
            elem = st.floats(allow_nan=True, allow_infinity=True, width=32)
        else:
            bits = int("".join(c for c in ftype if c.isdigit()) or 8)
            signed = not ftype.startswith("uint")
            lo, hi = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2**bits - 1)
            elem = st.integers(lo, hi)
        values.append([draw(elem) for _ in range(length)] if length else draw(elem))
    return values


HANDLED = [mavlink2.MAVLink_command_long_message, mavlink2.MAVLink_command_int_message,
           mavlink2.MAVLink_rc_channels_override_message,
           mavlink2.MAVLink_manual_control_message, mavlink2.MAVLink_set_mode_message]
MAPPED = [mavlink2.MAVLink_scaled_pressure2_message, mavlink2.MAVLink_vfr_hud_message,
          mavlink2.MAVLink_global_position_int_message,
          mavlink2.MAVLink_distance_sensor_message, mavlink2.MAVLink_attitude_message,
          mavlink2.MAVLink_heartbeat_message]


@FUZZ
@given(st.data())
def test_sitl_handles_absurd_field_values(data: st.DataObject) -> None:
    ap = SitlAutopilot(Settings(), _default_world(), FaultSet(), SitlOptions(armed=True))
    gcs = new_mavlink(255, 190)
    for cls in HANDLED:
        msg = cls(*_fields(cls, data.draw))
        if hasattr(msg, "target_system"):
            msg.target_system = data.draw(st.sampled_from([0, 1, msg.target_system]))
        if hasattr(msg, "target"):
            msg.target = data.draw(st.sampled_from([1, msg.target]))
        try:
            wire = bytes(msg.pack(gcs))
        except (struct.error, OverflowError):
            continue
        for decoded in FrameSplitter(new_mavlink(), LinkStats()).feed(wire):
            ap.handle(decoded)
        ap.advance(0.01)
        ap.outgoing()
    assert math.isfinite(ap.u) and abs(ap.u) <= 100.0  # the thrusters get a sane command
    assert math.isfinite(ap.plant.z)


@FUZZ
@given(st.data())
def test_message_mappings_handle_absurd_field_values(data: st.DataObject) -> None:
    s = MavlinkSettings()
    for cls in MAPPED:
        msg = cls(*_fields(cls, data.draw))
        try:
            wire = bytes(msg.pack(ENC))
        except (struct.error, OverflowError):
            continue
        for m in FrameSplitter(new_mavlink(), LinkStats()).feed(wire):
            for value in (mm.depth_from_scaled_pressure(m, 1013.25, s), mm.depth_from_vfr_hud(m),
                          mm.depth_from_global_position(m),
                          mm.altitude_from_distance_sensor(m, 0.1, 0.1)):
                assert value is None or value == value  # never NaN: invalid is None
            mm.attitude_from(m)
            if m.get_type() == "HEARTBEAT":
                mm.is_armed(m)
                mm.is_autopilot_heartbeat(m, s)


def test_udp_link_keeps_working_through_a_garbage_flood() -> None:
    async def body() -> None:
        got: list[Any] = []
        server = await open_link("udpin:127.0.0.1:0", source_system=1, source_component=1,
                                 on_message=got.append)
        assert server.local_address is not None
        client = await open_link(f"udpout:127.0.0.1:{server.local_address[1]}",
                                 source_system=1, source_component=191, on_message=got.append)
        try:
            assert client._udp is not None
            good = frames(50, 1)
            rnd = random.Random(7)
            for i in range(2000):
                junk = os.urandom(rnd.randint(1, 300))
                if i % 3 == 0:
                    junk = good[i % 50][: rnd.randint(1, 20)] + junk  # truncated frame start
                client._udp.sendto(junk)
                if i % 40 == 0:
                    client._udp.sendto(good[(i // 40) % 50])
                    await asyncio.sleep(0)
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 20.0
            while not any(m.get_type() == "HEARTBEAT" and m.type == 18 for m in got):
                assert loop.time() < deadline, "no heartbeat after the flood"
                client.send(client.mav.heartbeat_encode(18, 8, 0, 0, 4))  # UDP may drop one
                await asyncio.sleep(0.05)
            assert server.stats.rx_bad_bytes > 0 and server.stats.rx_msgs > 1
        finally:
            await client.close()
            await server.close()
    asyncio.run(body())
