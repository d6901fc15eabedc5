"""An asyncio-native MAVLink 2 endpoint on pymavlink: UDP, TCP client/server and serial.

One link is one transport (`protocol.mavlink.transports`: one class per link kind, chosen by
the URL, `protocol.mavlink.url.parse_url`) with one encoder (`link.mav`, pymavlink's MAVLink
object, ardupilotmega dialect) and a resynchronising frame parser per connection
(`protocol.mavlink.frames.FrameSplitter`). Nothing here runs a thread. Sending never blocks:
a message that cannot go out now (no peer, a full socket buffer) is dropped and counted.

URLs: `udpin:HOST:PORT` listens and replies to every peer it has heard from;
`udpout:HOST:PORT` sends to a fixed peer; `tcp:HOST:PORT` connects and reconnects by itself
with backoff; `tcpin:HOST:PORT` accepts any number of clients and sends to all;
`/dev/ttyX:BAUD` or `serial:/dev/ttyX:BAUD` opens a serial port (reopened if it goes away).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import struct
import time
from collections.abc import Callable
from typing import Any

from protocol.mavlink.frames import FrameSplitter, LinkStats, new_mavlink
from protocol.mavlink.transports import Transport, transport_for
from protocol.mavlink.url import Endpoint, parse_url

log = logging.getLogger("fathom.link")

SIGNING_EPOCH = 1420070400    # MAVLink signing timestamps count 10 µs since 2015-01-01


class _Encoder:
    """The file object pymavlink's encoder writes packed frames into."""

    def __init__(self, link: Link) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        """Hand a packed frame to the link's transports."""
        self._link._emit(bytes(buf))


class Link:
    """One MAVLink endpoint. Create with `open_link`; send with `send`, receive via callback."""

    def __init__(self, endpoint: Endpoint, source_system: int, source_component: int,
                 on_message: Callable[[Any], None], signing_key: bytes | None,
                 allow_unsigned: Callable[[Any], bool] | None) -> None:
        self.endpoint = endpoint
        self.url = f"{endpoint.kind}:{endpoint.host}:{endpoint.port}"
        self.stats = LinkStats()
        self.on_message = on_message
        self.on_sent: Callable[[bytes], None] | None = None  # e.g. the flight recorder
        # a peer (re)connected: a TCP connection made, a serial port reopened, a new udpin
        # peer — what was sent while it was away is lost (the runtime re-asserts its release)
        self.on_connect: Callable[[], None] | None = None
        self.mav: Any = new_mavlink(source_system, source_component, _Encoder(self))
        self._decoder: Any = new_mavlink(source_system, source_component)
        if signing_key is not None:
            self._setup_signing(signing_key, allow_unsigned)
        self._loop = asyncio.get_running_loop()
        self._closed = False
        self._connected_event = asyncio.Event()
        self.local_address: tuple[str, int] | None = None
        self.transport: Transport = transport_for(self, endpoint)

    # --- public -------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """Whether a send now reaches at least one peer."""
        return self.transport.connected

    @property
    def closed(self) -> bool:
        """Whether `close` was called."""
        return self._closed

    @property
    def decoder(self) -> Any:
        """The pymavlink object that decodes (and checks signatures of) incoming frames."""
        return self._decoder

    @property
    def _udp(self) -> asyncio.DatagramTransport | None:
        """The datagram socket of a UDP link (tests write raw datagrams through it)."""
        return getattr(self.transport, "udp", None)

    def send(self, msg: Any) -> None:
        """Pack (and sign) a pymavlink message with the link's ids and send it; never blocks."""
        if self._closed:
            self.stats.tx_dropped += 1
            return
        try:
            self.mav.send(msg)
        except (struct.error, OverflowError, TypeError, ValueError):
            # a field out of its wire type's range (e.g. NaN in an integer): a bug upstream,
            # reported loudly but never allowed to kill the caller's loop
            self.stats.tx_errors += 1
            log.exception("%s: cannot encode %s", self.url, msg.get_type())

    def send_as(self, msg: Any, source_system: int, source_component: int) -> None:
        """Send a message under another source id (e.g. thruster sinks as the GCS, 255)."""
        mav = self.mav
        saved = mav.srcSystem, mav.srcComponent
        mav.srcSystem, mav.srcComponent = source_system, source_component
        try:
            self.send(msg)
        finally:
            mav.srcSystem, mav.srcComponent = saved

    async def wait_connected(self, timeout: float) -> bool:
        """Wait until the link has a peer (or `timeout` s pass); True when connected."""
        deadline = self._loop.time() + timeout
        while not self.connected:
            remaining = deadline - self._loop.time()
            if remaining <= 0:
                return False
            self._connected_event.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._connected_event.wait(), min(remaining, 0.5))
        return True

    async def close(self) -> None:
        """Stop reconnecting, close every socket/port; idempotent."""
        if self._closed:
            return
        self._closed = True
        await self.transport.close()
        self.stats.peers = 0

    # --- signing ------------------------------------------------------------------------
    def _setup_signing(self, key: bytes, allow_unsigned: Callable[[Any], bool] | None) -> None:
        if len(key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
        signing = self.mav.signing
        signing.secret_key = bytes(key)
        signing.sign_outgoing = True
        signing.link_id = 0
        signing.timestamp = int((time.time() - SIGNING_EPOCH) * 100_000)
        if allow_unsigned is not None:
            signing.allow_unsigned_callback = lambda _mav, msg_id: bool(allow_unsigned(msg_id))
        # one signing state for encoder and decoder: shared replay protection and timestamps
        self._decoder.signing = signing

    # --- the transport's side (transports.LinkSide) ---------------------------------------
    def deliver(self, splitter: FrameSplitter, data: bytes, final: bool = False) -> None:
        """Parse bytes from a peer and hand each message to `on_message`."""
        self.stats.rx_bytes += len(data)
        for msg in splitter.feed(data, final):
            self.stats.rx_msgs += 1
            try:
                self.on_message(msg)
            except Exception:  # one bad handler must not kill the link
                self.stats.handler_errors += 1
                log.exception("on_message raised for %s", msg.get_type())

    def new_splitter(self) -> FrameSplitter:
        """A parser for one peer or connection, with the link's (signing) decoder."""
        return FrameSplitter(self._decoder, self.stats)

    def peer_connected(self) -> None:
        """Tell `on_connect` (a raising hook is logged, never fatal to the link)."""
        if self.on_connect is not None:
            try:
                self.on_connect()
            except Exception:
                log.exception("%s: on_connect raised", self.url)

    def mark_connected(self) -> None:
        """Wake `wait_connected`."""
        self._connected_event.set()

    # --- transmit -----------------------------------------------------------------------
    def _emit(self, buf: bytes) -> None:
        sent = not self._closed and self.transport.emit(buf)
        if sent:
            self.stats.tx_msgs += 1
            if self.on_sent is not None:
                try:
                    self.on_sent(buf)
                except Exception:
                    log.exception("on_sent raised")
        else:
            self.stats.tx_dropped += 1


async def open_link(url: str, *, source_system: int, source_component: int,
                    on_message: Callable[[Any], None], signing_key: bytes | None = None,
                    allow_unsigned: Callable[[Any], bool] | None = None) -> Link:
    """Open a MAVLink endpoint by URL; returns at once (a `tcp:` client connects in the
    background — see `Link.wait_connected`).

    `on_message(msg)` is called on the event loop for each valid message (pymavlink object,
    `msg.get_srcSystem()` etc.). With `signing_key` (32 bytes) outgoing frames are signed and
    incoming unsigned or badly signed ones are dropped and counted, unless
    `allow_unsigned(msg_id)` returns True for that message id.
    """
    endpoint = parse_url(url)
    link = Link(endpoint, source_system, source_component, on_message, signing_key,
                allow_unsigned)
    await link.transport.start()
    return link
