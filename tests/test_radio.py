"""The fleet demo's radio relay (service/demo/radio.py): every byte arrives, in order, through
delays and resends; a resent chunk arrives a timeout later and holds back those behind it."""

from __future__ import annotations

import asyncio

from service.demo.radio import RadioModel, RadioRelay


def test_arrivals_are_late_by_the_delay_plus_a_timeout_per_loss_and_in_order() -> None:
    relay = RadioRelay(("127.0.0.1", 1), RadioModel(delay_s=0.2, loss=0.0, rto_s=0.4))
    assert relay._arrival(10.0, 0.0) == 10.2
    assert relay._arrival(10.0, 11.0) == 11.0  # never before the chunk ahead of it
    lossy = RadioRelay(("127.0.0.1", 1), RadioModel(delay_s=0.2, loss=0.5, rto_s=0.4), seed=3)
    dues = [lossy._arrival(10.0, 0.0) for _ in range(200)]
    assert {round((d - 10.2) / 0.4, 9) % 1 for d in dues} == {0.0}  # whole timeouts only
    assert 0.35 < lossy.stats.resent / 200 / 2 < 0.65  # geometric: mean loss/(1-loss) = 1


def test_every_byte_crosses_in_order_through_a_lossy_relay() -> None:
    async def scenario() -> bytes:
        got = bytearray()

        async def echo(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
            while data := await r.read(4096):
                w.write(data)
                await w.drain()
            w.close()

        server = await asyncio.start_server(echo, "127.0.0.1", 0)
        port = int(server.sockets[0].getsockname()[1])
        relay = RadioRelay(("127.0.0.1", port), RadioModel(delay_s=0.01, loss=0.3,
                                                           rto_s=0.02), seed=1)
        await relay.start()
        r, w = await asyncio.open_connection("127.0.0.1", relay.port)
        payload = bytes(range(256)) * 64
        for k in range(0, len(payload), 500):
            w.write(payload[k:k + 500])
            await w.drain()
        while len(got) < len(payload):
            got += await asyncio.wait_for(r.read(4096), 30)
        w.close()
        await relay.close()
        server.close()
        return bytes(got)

    assert asyncio.run(scenario()) == bytes(range(256)) * 64
