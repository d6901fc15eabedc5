"""One transport class per MAVLink link kind: UDP in/out, TCP client/server, serial.

A transport owns its sockets (or file descriptor) and nothing else: bytes it reads go to the
link's parser (`LinkSide.deliver`, one `FrameSplitter` per peer or connection), frames the
link encodes go out through `emit`, which never blocks and says whether any peer got them.
Nothing here runs a thread: UDP is a `DatagramProtocol`, TCP uses asyncio protocols, serial a
`loop.add_reader` on the file descriptor. Client kinds (tcp, serial) reconnect by themselves
with backoff and tell the link when a peer (re)connected (`LinkSide.peer_connected`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
from typing import Any, Protocol

from protocol.mavlink.frames import FrameSplitter, LinkStats
from protocol.mavlink.url import URL_FORMS, Endpoint

log = logging.getLogger("fathom.link")

MAX_PEERS = 8  # udpin: replies go to this many most recently heard peers
SLICE_BYTES = 4096  # parsed per event-loop turn from a stream (~100 frames, ~1 ms)
WRITE_BUFFER_LIMIT = 256_000  # bytes queued in a transport before we drop instead
BACKOFF_MIN_S = 0.1
BACKOFF_MAX_S = 2.0


class LinkSide(Protocol):
    """What a transport needs of its link (`protocol.mavlink.link.Link`)."""

    url: str
    stats: LinkStats
    local_address: tuple[str, int] | None

    @property
    def closed(self) -> bool:
        """Whether the link was closed (a late connection is refused)."""

    def new_splitter(self) -> FrameSplitter:
        """A parser for one peer or connection."""

    def deliver(self, splitter: FrameSplitter, data: bytes, final: bool = False) -> None:
        """Parse bytes and hand the messages to the link's consumer."""

    def peer_connected(self) -> None:
        """A peer (re)connected: tell the link's `on_connect`."""

    def mark_connected(self) -> None:
        """Wake `wait_connected`."""


class Transport:
    """The base of every link kind: start, send, close, and whether a send reaches a peer."""

    def __init__(self, link: LinkSide, endpoint: Endpoint) -> None:
        self.link = link
        self.endpoint = endpoint
        self._loop = asyncio.get_running_loop()
        self._tasks: list[asyncio.Task[None]] = []

    @property
    def connected(self) -> bool:
        """Whether a send now reaches at least one peer."""
        raise NotImplementedError

    async def start(self) -> None:
        """Open the socket (or start connecting in the background)."""
        raise NotImplementedError

    def emit(self, buf: bytes) -> bool:
        """Send one packed frame to the peers; True when at least one got it."""
        raise NotImplementedError

    async def close(self) -> None:
        """Stop reconnecting and close everything; the link is closed already."""
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self.link.stats.peers = 0

    def _spawn(self, coro: Any) -> None:
        self._tasks.append(asyncio.create_task(coro, name=f"link {self.link.url}"))


# --- UDP ------------------------------------------------------------------------------------
class _UdpProtocol(asyncio.DatagramProtocol):
    """Datagrams → the transport's per-peer parser."""

    def __init__(self, transport: _Udp) -> None:
        self._owner = transport

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        """Parse one datagram."""
        self._owner.received(data, addr)

    def error_received(self, exc: Exception) -> None:
        """ICMP errors (peer not listening yet) are normal on UDP: ignore them."""
        log.debug("%s: %s", self._owner.link.url, exc)


class _Udp(Transport):
    """What both UDP kinds share: one datagram socket, one parser per heard peer."""

    def __init__(self, link: LinkSide, endpoint: Endpoint) -> None:
        super().__init__(link, endpoint)
        self.udp: asyncio.DatagramTransport | None = None
        self.peers: dict[tuple[Any, ...], FrameSplitter] = {}

    async def _open(self, **where: Any) -> None:
        self.udp, _ = await self._loop.create_datagram_endpoint(
            lambda: _UdpProtocol(self), **where)
        sock = self.udp.get_extra_info("sockname")
        self.link.local_address = (sock[0], sock[1])

    def received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        """One datagram from `addr`: parse it with that peer's splitter (a new peer is
        told to the link; the least recently heard is forgotten beyond `MAX_PEERS`)."""
        peers = self.peers
        splitter = peers.pop(addr, None)
        new = splitter is None
        if splitter is None:
            splitter = self.link.new_splitter()
            if len(peers) >= MAX_PEERS:
                peers.pop(next(iter(peers)))  # forget the least recently heard peer
            log.info("%s: new peer %s", self.link.url, addr)
        peers[addr] = splitter  # most recently heard last
        self._heard()
        self.link.mark_connected()
        if new:
            self.link.peer_connected()
        self.link.deliver(splitter, data, final=True)

    def _heard(self) -> None:
        """The peer count after a datagram (udpin counts heard peers)."""

    async def close(self) -> None:
        """Close the socket."""
        await super().close()
        if self.udp is not None:
            self.udp.close()
            self.udp = None


class UdpIn(_Udp):
    """`udpin:HOST:PORT`: listen, reply to every peer heard from (the newest `MAX_PEERS`)."""

    @property
    def connected(self) -> bool:
        """Whether a peer has been heard."""
        return self.udp is not None and bool(self.peers)

    async def start(self) -> None:
        """Bind the listening socket."""
        await self._open(local_addr=(self.endpoint.host, self.endpoint.port))

    def _heard(self) -> None:
        self.link.stats.peers = len(self.peers)

    def emit(self, buf: bytes) -> bool:
        """Send to every remembered peer."""
        sent = False
        if self.udp is not None:
            for addr in self.peers:
                self.udp.sendto(buf, addr)
                sent = True
        return sent


class UdpOut(_Udp):
    """`udpout:HOST:PORT`: send to one fixed peer (and hear what it sends back)."""

    @property
    def connected(self) -> bool:
        """Whether the socket is open (UDP cannot know more)."""
        return self.udp is not None

    async def start(self) -> None:
        """Open the socket towards the peer."""
        await self._open(remote_addr=(self.endpoint.host, self.endpoint.port))
        self.link.stats.peers = 1
        self.link.mark_connected()

    def emit(self, buf: bytes) -> bool:
        """Send to the peer."""
        if self.udp is None:
            return False
        self.udp.sendto(buf)
        return True


# --- TCP ------------------------------------------------------------------------------------
class _StreamProtocol(asyncio.Protocol):
    """One TCP connection → its transport's parser for that connection."""

    def __init__(self, owner: _Streams) -> None:
        self._owner = owner
        self._transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        """Register the connection with the transport."""
        assert isinstance(transport, asyncio.Transport)
        self._transport = transport
        if self._owner.link.closed:
            transport.close()
            return
        self._owner.made(transport)

    def data_received(self, data: bytes) -> None:
        """Parse bytes as they come."""
        if self._transport is not None:
            self._owner.data(self._transport, data)

    def connection_lost(self, exc: Exception | None) -> None:
        """Forget the connection (a client then reconnects)."""
        if self._transport is not None:
            self._owner.lost(self._transport)


class _Streams(Transport):
    """What both TCP kinds share: connections, each with its parser; sends go to all."""

    def __init__(self, link: LinkSide, endpoint: Endpoint) -> None:
        super().__init__(link, endpoint)
        self.streams: dict[asyncio.Transport, FrameSplitter] = {}

    @property
    def connected(self) -> bool:
        """Whether a connection is up."""
        return bool(self.streams)

    def emit(self, buf: bytes) -> bool:
        """Write to every connection whose buffer is not full."""
        sent = False
        for transport in self.streams:
            if transport.get_write_buffer_size() < WRITE_BUFFER_LIMIT:
                transport.write(buf)
                sent = True
        return sent

    def made(self, transport: asyncio.Transport) -> None:
        """A connection is up: give it a parser and tell the link."""
        self.streams[transport] = self.link.new_splitter()
        self.link.stats.peers = len(self.streams)
        self.link.mark_connected()
        self.link.peer_connected()
        with contextlib.suppress(OSError, AttributeError):
            sock = transport.get_extra_info("socket")
            if sock is not None:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def data(self, transport: asyncio.Transport, data: bytes) -> None:
        """Bytes of one connection; a big read is parsed in slices between loop turns."""
        splitter = self.streams.get(transport)
        if splitter is None:
            return
        if len(data) <= SLICE_BYTES:
            self.link.deliver(splitter, data)
            return
        # a flood arrives as one big read (asyncio reads up to 256 KiB): parsing it in one
        # callback would hold the loop, and the control tick, for tens of ms. Parse a slice,
        # let the loop run, parse the next; reading stays paused so the order is kept.
        transport.pause_reading()
        self._slices(transport, splitter, memoryview(data), 0)

    def _slices(self, transport: asyncio.Transport, splitter: FrameSplitter,
                data: memoryview, pos: int) -> None:
        if self.streams.get(transport) is not splitter:  # the connection went away
            return
        end = min(pos + SLICE_BYTES, len(data))
        self.link.deliver(splitter, bytes(data[pos:end]))
        if end < len(data):
            self._loop.call_soon(self._slices, transport, splitter, data, end)
        elif not transport.is_closing():
            transport.resume_reading()

    def lost(self, transport: asyncio.Transport) -> None:
        """A connection closed."""
        if self.streams.pop(transport, None) is not None:
            log.info("%s: connection closed", self.link.url)
        self.link.stats.peers = len(self.streams)

    async def close(self) -> None:
        """Close every connection."""
        await super().close()
        for transport in list(self.streams):
            transport.close()
        self.streams.clear()


class TcpServer(_Streams):
    """`tcpin:HOST:PORT`: accept any number of clients and send to all."""

    def __init__(self, link: LinkSide, endpoint: Endpoint) -> None:
        super().__init__(link, endpoint)
        self.server: asyncio.Server | None = None

    async def start(self) -> None:
        """Listen."""
        ep = self.endpoint
        self.server = await self._loop.create_server(
            lambda: _StreamProtocol(self), ep.host, ep.port, reuse_address=True)
        sock = self.server.sockets[0].getsockname()
        self.link.local_address = (sock[0], sock[1])

    async def close(self) -> None:
        """Close the clients, then stop listening."""
        await super().close()
        if self.server is not None:
            self.server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self.server.wait_closed(), 2.0)
        self.link.stats.peers = 0


class TcpClient(_Streams):
    """`tcp:HOST:PORT`: connect, and reconnect with backoff whenever the connection drops."""

    def __init__(self, link: LinkSide, endpoint: Endpoint) -> None:
        super().__init__(link, endpoint)
        self._lost = asyncio.Event()
        self._ever_connected = False

    async def start(self) -> None:
        """Start connecting in the background."""
        self._spawn(self._run())

    def made(self, transport: asyncio.Transport) -> None:
        """Connected (a reconnect is counted)."""
        if self._ever_connected:
            self.link.stats.reconnects += 1
            log.info("%s: reconnected", self.link.url)
        self._ever_connected = True
        super().made(transport)

    def lost(self, transport: asyncio.Transport) -> None:
        """Disconnected: the connecting task tries again."""
        super().lost(transport)
        self._lost.set()

    async def _run(self) -> None:
        """Connect, wait for the connection to drop, back off, repeat — until closed."""
        ep = self.endpoint
        backoff = BACKOFF_MIN_S
        while not self.link.closed:
            try:
                self._lost.clear()
                transport, _ = await asyncio.wait_for(self._loop.create_connection(
                    lambda: _StreamProtocol(self), ep.host, ep.port), 5.0)
            except (OSError, TimeoutError) as exc:
                log.debug("%s: connect failed: %s", self.link.url, exc)
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2.0, BACKOFF_MAX_S)
                continue
            backoff = BACKOFF_MIN_S
            sock = transport.get_extra_info("sockname")
            if sock:
                self.link.local_address = (sock[0], sock[1])
            await self._lost.wait()
            await asyncio.sleep(BACKOFF_MIN_S)


# --- serial ---------------------------------------------------------------------------------
class Serial(Transport):
    """`/dev/ttyX:BAUD`: a raw 8N1 serial port, reopened with backoff if it goes away."""

    def __init__(self, link: LinkSide, endpoint: Endpoint) -> None:
        super().__init__(link, endpoint)
        self.fd: int | None = None
        self._splitter: FrameSplitter | None = None
        self._pending = bytearray()
        self._lost = asyncio.Event()

    @property
    def connected(self) -> bool:
        """Whether the port is open."""
        return self.fd is not None

    async def start(self) -> None:
        """Open the port (an error raises) and keep it open."""
        self._open()
        self._spawn(self._keeper())

    def _open(self) -> None:
        import termios  # POSIX only; imported here so the module loads anywhere

        ep = self.endpoint
        fd = os.open(ep.host, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{ep.port}", None)
            if speed is None:
                raise ValueError(f"bad MAVLink URL {self.link.url!r}: unsupported baud "
                                 f"{ep.port}; expected {URL_FORMS}")
            # raw 8N1, no flow control
            attrs[0] = 0                                              # iflag
            attrs[1] = 0                                              # oflag
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL   # cflag
            attrs[3] = 0                                              # lflag
            attrs[4] = attrs[5] = speed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except termios.error as exc:
            log.warning("%s: cannot set serial attributes: %s", self.link.url, exc)
        except BaseException:
            os.close(fd)
            raise
        self.fd = fd
        self._splitter = self.link.new_splitter()
        self._pending.clear()
        self._loop.add_reader(fd, self._readable)
        self.link.stats.peers = 1
        self.link.mark_connected()

    def _readable(self) -> None:
        fd = self.fd
        if fd is None or self._splitter is None:
            return
        try:
            data = os.read(fd, 65536)
        except BlockingIOError:
            return
        except OSError as exc:
            self._failed("read", exc)
            return
        if data:
            self.link.deliver(self._splitter, data)

    def emit(self, buf: bytes) -> bool:
        """Write now, or queue behind what the port has not taken yet (bounded)."""
        fd = self.fd
        if fd is None:
            return False
        if self._pending:
            if len(self._pending) + len(buf) > WRITE_BUFFER_LIMIT:
                return False
            self._pending.extend(buf)
            return True
        try:
            n = os.write(fd, buf)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            self._failed("write", exc)
            return False
        if n < len(buf):
            self._pending.extend(buf[n:])
            self._loop.add_writer(fd, self._writable)
        return True

    def _writable(self) -> None:
        fd = self.fd
        if fd is None:
            return
        try:
            n = os.write(fd, self._pending)
        except BlockingIOError:
            return
        except OSError as exc:
            self._failed("write", exc)
            return
        del self._pending[:n]
        if not self._pending:
            self._loop.remove_writer(fd)

    def _failed(self, what: str, exc: OSError) -> None:
        """The port failed (unplugged, hung up): close it and wake the reopen loop."""
        log.warning("%s: serial %s failed: %s", self.link.url, what, exc)
        self._close_port()
        self._lost.set()

    def _close_port(self) -> None:
        fd = self.fd
        if fd is None:
            return
        self.fd = None
        self.link.stats.peers = 0
        with contextlib.suppress(Exception):
            self._loop.remove_reader(fd)
            self._loop.remove_writer(fd)
        with contextlib.suppress(OSError):
            os.close(fd)

    async def _keeper(self) -> None:
        """Reopen the serial port after it went away (USB unplug), with backoff."""
        backoff = BACKOFF_MIN_S
        while not self.link.closed:
            await self._lost.wait()
            self._lost.clear()
            while not self.link.closed and self.fd is None:
                await asyncio.sleep(backoff)
                try:
                    self._open()
                except OSError as exc:
                    log.debug("%s: reopen failed: %s", self.link.url, exc)
                    backoff = min(backoff * 2.0, BACKOFF_MAX_S)
                    continue
                self.link.stats.reconnects += 1
                backoff = BACKOFF_MIN_S
                self.link.peer_connected()

    async def close(self) -> None:
        """Close the port."""
        await super().close()
        self._close_port()


TRANSPORTS: dict[str, type[Transport]] = {
    "udpin": UdpIn, "udpout": UdpOut, "tcp": TcpClient, "tcpin": TcpServer, "serial": Serial}


def transport_for(link: LinkSide, endpoint: Endpoint) -> Transport:
    """The transport of `endpoint.kind`, not yet started."""
    return TRANSPORTS[endpoint.kind](link, endpoint)
