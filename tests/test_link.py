"""The asyncio MAVLink link over real loopback sockets and a pty: UDP, TCP, serial, signing."""

from __future__ import annotations

import asyncio
import os
import socket
import tty
from collections.abc import Awaitable, Callable
from typing import Any

import pytest

from protocol.mavlink.frames import FrameSplitter, LinkStats, new_mavlink
from protocol.mavlink.link import open_link
from protocol.mavlink.url import parse_url

WAIT_S = 20.0  # generous: the machine is shared


def run(coro: Awaitable[None]) -> None:
    """Run one async test body on a fresh loop."""
    asyncio.run(asyncio.wait_for(coro, 60.0))  # type: ignore[arg-type]


async def until(cond: Callable[[], bool], timeout: float = WAIT_S) -> None:
    """Poll `cond` until true or fail after `timeout`."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while not cond():
        if loop.time() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


def heartbeat(mav: Any) -> Any:
    """A SUBMARINE/ARDUPILOTMEGA heartbeat message."""
    return mav.heartbeat_encode(12, 3, 0, 19, 4)


class Inbox:
    """Collects messages a link delivers."""

    def __init__(self) -> None:
        self.msgs: list[Any] = []

    def __call__(self, msg: Any) -> None:
        self.msgs.append(msg)

    def types(self) -> list[str]:
        return [m.get_type() for m in self.msgs]


@pytest.mark.parametrize("url, kind, host, port", [
    ("udpin:0.0.0.0:14550", "udpin", "0.0.0.0", 14550),
    ("udpout:127.0.0.1:14550", "udpout", "127.0.0.1", 14550),
    ("tcp:127.0.0.1:5760", "tcp", "127.0.0.1", 5760),
    ("tcpin:localhost:0", "tcpin", "localhost", 0),
    ("/dev/ttyACM0:115200", "serial", "/dev/ttyACM0", 115200),
    ("serial:/dev/ttyUSB1:57600", "serial", "/dev/ttyUSB1", 57600),
])
def test_parse_url_accepts_the_documented_forms(url: str, kind: str, host: str,
                                                port: int) -> None:
    ep = parse_url(url)
    assert (ep.kind, ep.host, ep.port) == (kind, host, port)


@pytest.mark.parametrize("url", ["", "udp:1.2.3.4:5", "tcp:127.0.0.1", "tcp:host:port",
                                 "tcp:127.0.0.1:70000", "tcp::5760", "/dev/ttyS0",
                                 "serial:ttyS0:115200", "udpout:1.2.3.4:0"])
def test_parse_url_rejects_bad_urls_naming_the_url_and_forms(url: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_url(url)
    text = str(info.value)
    assert repr(url) in text and "udpin:HOST:PORT" in text and "\n" not in text


def test_udp_both_ways_and_udpin_replies_to_the_peer_it_heard() -> None:
    async def body() -> None:
        a_in, b_in = Inbox(), Inbox()
        server = await open_link("udpin:127.0.0.1:0", source_system=1, source_component=1,
                                 on_message=a_in)
        assert server.local_address is not None
        assert not server.connected  # no peer heard yet
        server.send(heartbeat(server.mav))
        assert server.stats.tx_dropped == 1
        client = await open_link(f"udpout:127.0.0.1:{server.local_address[1]}",
                                 source_system=1, source_component=191, on_message=b_in)
        try:
            client.send(heartbeat(client.mav))
            await until(lambda: a_in.types() == ["HEARTBEAT"])
            assert a_in.msgs[0].get_srcComponent() == 191
            assert server.connected
            server.mav.vfr_hud_send(0, 0, 0, 0, -2.5, 0)
            await until(lambda: b_in.types() == ["VFR_HUD"])
            assert b_in.msgs[0].alt == pytest.approx(-2.5)
            assert server.stats.tx_msgs == 1 and client.stats.rx_msgs == 1
        finally:
            await client.close()
            await server.close()
    run(body())


def test_tcp_both_ways_with_several_clients_and_send_as() -> None:
    async def body() -> None:
        s_in, c1_in, c2_in = Inbox(), Inbox(), Inbox()
        server = await open_link("tcpin:127.0.0.1:0", source_system=1, source_component=1,
                                 on_message=s_in)
        assert server.local_address is not None
        url = f"tcp:127.0.0.1:{server.local_address[1]}"
        c1 = await open_link(url, source_system=1, source_component=191, on_message=c1_in)
        c2 = await open_link(url, source_system=7, source_component=190, on_message=c2_in)
        try:
            assert await c1.wait_connected(WAIT_S) and await c2.wait_connected(WAIT_S)
            await until(lambda: server.stats.peers == 2)
            server.send(heartbeat(server.mav))
            await until(lambda: c1_in.types() == ["HEARTBEAT"] == c2_in.types())
            msg = c1.mav.rc_channels_override_encode(1, 1, *([65535] * 2), 1400,
                                                     *([65535] * 15))
            c1.send_as(msg, 255, 190)
            c2.send(heartbeat(c2.mav))
            await until(lambda: len(s_in.msgs) == 2)
            by_type = {m.get_type(): m for m in s_in.msgs}
            rc = by_type["RC_CHANNELS_OVERRIDE"]
            assert (rc.get_srcSystem(), rc.get_srcComponent(), rc.chan3_raw) == (255, 190, 1400)
            assert by_type["HEARTBEAT"].get_srcSystem() == 7
            assert c1.mav.srcSystem == 1  # send_as restored the link's own id
            c1.send(c1.mav.heartbeat_encode(12, 3, 0, -5, 4))  # custom_mode is uint32
            assert c1.stats.tx_errors == 1
        finally:
            for link in (c1, c2, server):
                await link.close()
    run(body())


def test_tcp_client_drops_while_disconnected_and_reconnects_after_server_restart() -> None:
    async def body() -> None:
        s_in, c_in = Inbox(), Inbox()
        server = await open_link("tcpin:127.0.0.1:0", source_system=1, source_component=1,
                                 on_message=s_in)
        assert server.local_address is not None
        port = server.local_address[1]
        client = await open_link(f"tcp:127.0.0.1:{port}", source_system=1,
                                 source_component=191, on_message=c_in)
        try:
            assert await client.wait_connected(WAIT_S)
            client.send(heartbeat(client.mav))
            await until(lambda: len(s_in.msgs) == 1)
            await server.close()
            await until(lambda: not client.connected)
            dropped = client.stats.tx_dropped
            client.send(heartbeat(client.mav))
            assert client.stats.tx_dropped == dropped + 1
            s2_in = Inbox()
            server = await open_link(f"tcpin:127.0.0.1:{port}", source_system=1,
                                     source_component=1, on_message=s2_in)
            assert await client.wait_connected(WAIT_S)
            assert client.stats.reconnects == 1
            client.send(heartbeat(client.mav))
            await until(lambda: len(s2_in.msgs) == 1)
        finally:
            await client.close()
            await server.close()
    run(body())


def test_garbage_between_frames_over_tcp_loses_no_frame() -> None:
    async def body() -> None:
        s_in = Inbox()
        server = await open_link("tcpin:127.0.0.1:0", source_system=1, source_component=1,
                                 on_message=s_in)
        assert server.local_address is not None
        mav = new_mavlink(1, 1)
        frames = [mav.heartbeat_encode(12, 3, 0, 19, 4).pack(mav) for _ in range(20)]
        # junk with stray start markers that claim long frames
        junk = [b"\xfd\xff\x00" + os.urandom(7), b"\xfe\x50junk", b"\x00\x01\xfd",
                os.urandom(64)]
        stream = b"".join(f + junk[i % len(junk)] for i, f in enumerate(frames))
        _, writer = await asyncio.open_connection("127.0.0.1", server.local_address[1])
        try:
            for i in range(0, len(stream), 13):  # dribble it in small pieces
                writer.write(stream[i:i + 13])
                await writer.drain()
            writer.write(b"\x00" * 300)  # flush any stray marker still waiting for bytes
            await writer.drain()
            await until(lambda: len(s_in.msgs) >= 20)
            assert s_in.types() == ["HEARTBEAT"] * 20
            assert server.stats.rx_bad_bytes > 0
        finally:
            writer.close()
            await server.close()
    run(body())


def test_frame_splitter_resyncs_inside_a_false_frame() -> None:
    mav = new_mavlink(1, 1)
    good = mav.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)
    stats = LinkStats()
    splitter = FrameSplitter(new_mavlink(), stats)
    # a stray 0xFD claiming a 40-byte payload swallows the real frame behind it
    msgs = splitter.feed(b"\xfd\x28\x00\x00" + good + good + b"\x00" * 40)
    assert [m.get_type() for m in msgs] == ["ATTITUDE", "ATTITUDE"]
    assert stats.rx_bad_crc + stats.rx_unknown >= 1 and stats.rx_bad_bytes >= 4
    corrupted = bytearray(good)
    corrupted[12] ^= 0xFF
    assert splitter.feed(bytes(corrupted), final=True) == []
    assert [m.get_type() for m in splitter.feed(good[:9])] == []
    assert [m.get_type() for m in splitter.feed(good[9:])] == ["ATTITUDE"]


def test_handler_exception_is_counted_and_the_link_keeps_delivering() -> None:
    async def body() -> None:
        got: list[Any] = []

        def handler(msg: Any) -> None:
            got.append(msg)
            if len(got) == 1:
                raise RuntimeError("boom")

        server = await open_link("udpin:127.0.0.1:0", source_system=1, source_component=1,
                                 on_message=handler)
        assert server.local_address is not None
        client = await open_link(f"udpout:127.0.0.1:{server.local_address[1]}",
                                 source_system=1, source_component=191, on_message=Inbox())
        try:
            client.send(heartbeat(client.mav))
            client.send(heartbeat(client.mav))
            await until(lambda: len(got) == 2)
            assert server.stats.handler_errors == 1
        finally:
            await client.close()
            await server.close()
    run(body())


def test_signing_drops_unsigned_unless_allowed_and_accepts_signed() -> None:
    async def body() -> None:
        key = bytes(range(32))
        s_in = Inbox()
        server = await open_link("udpin:127.0.0.1:0", source_system=1, source_component=191,
                                 on_message=s_in, signing_key=key,
                                 allow_unsigned=lambda msg_id: msg_id == 0)  # HEARTBEAT
        assert server.local_address is not None
        url = f"udpout:127.0.0.1:{server.local_address[1]}"
        plain = await open_link(url, source_system=255, source_component=190,
                                on_message=Inbox())
        signed = await open_link(url, source_system=254, source_component=190,
                                 on_message=Inbox(), signing_key=key)
        wrong = await open_link(url, source_system=253, source_component=190,
                                on_message=Inbox(), signing_key=bytes(32))
        try:
            cmd = plain.mav.command_long_encode(1, 191, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            plain.send(cmd)
            wrong.send(cmd)
            plain.send(heartbeat(plain.mav))  # allowed unsigned
            signed.send(cmd)
            await until(lambda: len(s_in.msgs) == 2 and server.stats.rx_unsigned_dropped == 2)
            assert sorted((m.get_type(), m.get_srcSystem()) for m in s_in.msgs) == [
                ("COMMAND_LONG", 254), ("HEARTBEAT", 255)]
        finally:
            for link in (plain, signed, wrong, server):
                await link.close()
    run(body())


def test_serial_link_over_a_pty_both_ways() -> None:
    async def body() -> None:
        master, slave = os.openpty()
        tty.setraw(master)
        inbox = Inbox()
        link = await open_link(f"{os.ttyname(slave)}:115200", source_system=1,
                               source_component=191, on_message=inbox)
        loop = asyncio.get_running_loop()
        received = bytearray()
        loop.add_reader(master, lambda: received.extend(os.read(master, 4096)))
        try:
            mav = new_mavlink(1, 1)
            os.write(master, b"\x00garbage" + heartbeat(mav).pack(mav))
            await until(lambda: inbox.types() == ["HEARTBEAT"])
            link.send(heartbeat(link.mav))
            await until(lambda: bool(FrameSplitter(new_mavlink(), LinkStats()).feed(
                bytes(received))))
            assert link.stats.tx_msgs == 1
        finally:
            loop.remove_reader(master)
            await link.close()
            os.close(master)
            os.close(slave)
    run(body())


def test_a_client_that_never_reads_makes_sends_drop_not_block() -> None:
    async def body() -> None:
        server = await open_link("tcpin:127.0.0.1:0", source_system=1, source_component=1,
                                 on_message=Inbox())
        assert server.local_address is not None
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", server.local_address[1]))
        try:
            await until(lambda: server.connected)
            text = server.mav.statustext_encode(6, b"x" * 50)
            sent = 0
            while server.stats.tx_dropped == 0 and sent < 200_000:  # ≤ 12 MB
                server.send(text)  # returns at once even when nothing can go out
                sent += 1
            assert server.stats.tx_dropped > 0 and server.stats.tx_msgs > 0
            assert server.connected  # the slow client is still served once it reads
        finally:
            sock.close()
            await server.close()
    run(body())


def test_a_flood_in_one_read_is_parsed_in_slices_that_let_the_loop_run() -> None:
    """A burst of thousands of frames must not hold the event loop (the control tick) for
    the whole parse: the loop gets turns between slices, and no frame is lost or reordered."""
    async def body() -> None:
        turns: list[int] = []  # messages delivered when each loop turn of the ticker ran
        got: list[int] = []
        server = await open_link("tcpin:127.0.0.1:0", source_system=1, source_component=1,
                                 on_message=lambda m: got.append(int(m.time_boot_ms)))
        assert server.local_address is not None
        mav = new_mavlink(1, 1)
        count = 4000
        burst = b"".join(mav.attitude_encode(i, 0, 0, 0, 0, 0, 0).pack(mav)
                         for i in range(count))
        _, writer = await asyncio.open_connection("127.0.0.1", server.local_address[1])

        async def ticker() -> None:
            while len(got) < count:
                turns.append(len(got))
                await asyncio.sleep(0)

        try:
            task = asyncio.ensure_future(ticker())
            writer.write(burst)
            await writer.drain()
            await until(lambda: len(got) >= count)
            await task
            assert got == list(range(count))
            during = {n for n in turns if 0 < n < count}
            assert len(during) >= 10, "the loop never ran while the burst was parsed"
        finally:
            writer.close()
            await server.close()
    run(body())
