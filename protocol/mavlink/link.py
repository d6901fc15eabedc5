"""An asyncio-native MAVLink 2 endpoint on pymavlink: UDP, TCP client/server and serial.

One link is one socket (or serial port) with one encoder (`link.mav`, pymavlink's MAVLink
object, ardupilotmega dialect) and a resynchronising frame parser per connection. Nothing here
runs a thread: UDP is a `DatagramProtocol`, TCP uses asyncio protocols, serial a
`loop.add_reader` on the file descriptor. Sending never blocks: a message that cannot go out
now (no peer, a full socket buffer) is dropped and counted.

URLs (`parse_url`): `udpin:HOST:PORT` listens and replies to every peer it has heard from;
`udpout:HOST:PORT` sends to a fixed peer; `tcp:HOST:PORT` connects and reconnects by itself
with backoff; `tcpin:HOST:PORT` accepts any number of clients and sends to all;
`/dev/ttyX:BAUD` or `serial:/dev/ttyX:BAUD` opens a serial port (reopened if it goes away).

Parsing: pymavlink's own stream parser drops a whole frame's worth of bytes when a stray
start marker precedes a real frame. `FrameSplitter` instead verifies each candidate frame
(length, CRC via pymavlink's `decode`) and on failure skips one byte and rescans, so garbage
between frames costs only the garbage. Frames with unknown message ids cannot be verified (no
CRC extra) and are treated as garbage too (counted in `rx_unknown`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import re
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from protocol.mavlink.dialect import mavlink2

log = logging.getLogger("fathom.link")

URL_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, " \
            "/dev/ttyX:BAUD or serial:/dev/ttyX:BAUD"
MAX_PEERS = 8                 # udpin: replies go to this many most recently heard peers
SLICE_BYTES = 4096  # parsed per event-loop turn from a stream (~100 frames, ~1 ms)
WRITE_BUFFER_LIMIT = 256_000  # bytes queued in a transport before we drop instead
BACKOFF_MIN_S = 0.1
BACKOFF_MAX_S = 2.0
SIGNING_EPOCH = 1420070400    # MAVLink signing timestamps count 10 µs since 2015-01-01

_V1, _V2 = mavlink2.PROTOCOL_MARKER_V1, mavlink2.PROTOCOL_MARKER_V2
_MARKERS = re.compile(rb"[\xfd\xfe]")


@dataclass(frozen=True)
class Endpoint:
    """A parsed link URL."""

    kind: str      # "udpin", "udpout", "tcp", "tcpin", "serial"
    host: str      # host, or the device path for serial
    port: int      # port, or the baud rate for serial


def parse_url(url: str) -> Endpoint:
    """Parse a link URL; a malformed one raises ValueError naming it and the allowed forms."""
    def bad(why: str) -> ValueError:
        return ValueError(f"bad MAVLink URL {url!r}: {why}; expected {URL_FORMS}")

    text = url.strip()
    if text.startswith("serial:"):
        text = text[len("serial:"):]
        if not text.startswith("/"):
            raise bad("serial device must be an absolute path")
    if text.startswith("/"):
        device, sep, baud = text.rpartition(":")
        if not sep or not device or not baud.isdigit() or int(baud) <= 0:
            raise bad("serial needs DEVICE:BAUD")
        return Endpoint("serial", device, int(baud))
    kind, sep, rest = text.partition(":")
    if not sep or kind not in ("udpin", "udpout", "tcp", "tcpin"):
        raise bad(f"unknown scheme {kind!r}" if sep else "no scheme")
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise bad("missing HOST:PORT")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise bad(f"port {port!r} is not 0..65535")
    if kind in ("udpout", "tcp") and int(port) == 0:
        raise bad("port 0 is only allowed for listening links")
    return Endpoint(kind, host.strip("[]"), int(port))


@dataclass
class LinkStats:
    """Counters of one link (shown in status and telemetry)."""

    rx_msgs: int = 0              # good messages delivered to on_message
    rx_bytes: int = 0
    rx_bad_bytes: int = 0         # bytes skipped while resynchronising
    rx_bad_crc: int = 0           # candidate frames that failed length/CRC checks
    rx_unknown: int = 0           # frames with a message id outside the dialect
    rx_unsigned_dropped: int = 0  # unsigned / badly signed frames refused by signing
    tx_msgs: int = 0              # frames handed to at least one peer
    tx_dropped: int = 0           # frames dropped: not connected or socket buffer full
    tx_errors: int = 0            # messages that could not be encoded (logged)
    reconnects: int = 0           # re-established client connections (tcp, serial)
    handler_errors: int = 0       # exceptions raised by on_message (logged, not fatal)
    peers: int = 0                # current peers/clients

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (status queries, JSON)."""
        return dict(self.__dict__)


def new_mavlink(source_system: int = 0, source_component: int = 0, file: Any = None) -> Any:
    """A pymavlink MAVLink 2 object of the ardupilotmega dialect with robust parsing."""
    mav = mavlink2.MAVLink(file, srcSystem=source_system, srcComponent=source_component)
    mav.robust_parsing = True
    return mav


class FrameSplitter:
    """Cuts a byte stream into verified MAVLink frames, resynchronising byte by byte.

    `feed(data)` returns the decoded messages; bad bytes are counted in `stats`. With
    `final=True` (a UDP datagram: frames never continue in the next one) an incomplete frame
    at the end is rescanned instead of waited for.
    """

    def __init__(self, decoder: Any, stats: LinkStats) -> None:
        self._decoder = decoder
        self._stats = stats
        self._buf = bytearray()

    def feed(self, data: bytes, final: bool = False) -> list[Any]:
        """Add bytes; return every complete, valid message they finish."""
        buf = self._buf
        buf.extend(data)
        out: list[Any] = []
        pos = 0
        n = len(buf)
        stats = self._stats
        while pos < n:
            m = _MARKERS.search(buf, pos)
            if m is None:
                stats.rx_bad_bytes += n - pos
                pos = n
                break
            start = m.start()
            if start > pos:
                stats.rx_bad_bytes += start - pos
                pos = start
            if buf[pos] == _V2:
                if n - pos < 3:
                    if final:
                        stats.rx_bad_bytes += n - pos
                        pos = n
                    break
                flags = buf[pos + 2]
                size = mavlink2.HEADER_LEN_V2 + 2 + buf[pos + 1]
                if flags & mavlink2.MAVLINK_IFLAG_SIGNED:
                    size += mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN
                if flags & ~mavlink2.MAVLINK_IFLAG_SIGNED:
                    stats.rx_bad_crc += 1
                    stats.rx_bad_bytes += 1
                    pos += 1
                    continue
            else:
                if n - pos < 2:
                    if final:
                        stats.rx_bad_bytes += n - pos
                        pos = n
                    break
                size = mavlink2.HEADER_LEN_V1 + 2 + buf[pos + 1]
            if n - pos < size:
                if final:  # a datagram ends here: this was no frame
                    stats.rx_bad_bytes += 1
                    pos += 1
                    continue
                break
            frame = buf[pos:pos + size]
            try:
                msg = self._decoder.decode(frame)
            except mavlink2.MAVError as exc:
                if exc.message == "Invalid signature":  # CRC was good: a whole, refused frame
                    stats.rx_unsigned_dropped += 1
                    pos += size
                else:
                    stats.rx_bad_crc += 1
                    stats.rx_bad_bytes += 1
                    pos += 1
                continue
            except Exception:  # a decoder bug must not kill the link
                stats.rx_bad_crc += 1
                stats.rx_bad_bytes += 1
                pos += 1
                continue
            if isinstance(msg, mavlink2.MAVLink_unknown):
                stats.rx_unknown += 1
                stats.rx_bad_bytes += 1
                pos += 1
                continue
            pos += size
            out.append(msg)
        del buf[:pos]
        return out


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
        self._udp: asyncio.DatagramTransport | None = None
        self._udp_peers: dict[tuple[Any, ...], FrameSplitter] = {}
        self._streams: dict[asyncio.Transport, FrameSplitter] = {}
        self._server: asyncio.Server | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._serial_fd: int | None = None
        self._serial_splitter: FrameSplitter | None = None
        self._serial_pending = bytearray()
        self._closed = False
        self._ever_connected = False
        self._lost: asyncio.Event = asyncio.Event()
        self._connected_event = asyncio.Event()
        self.local_address: tuple[str, int] | None = None

    # --- public -------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """Whether a send now reaches at least one peer."""
        kind = self.endpoint.kind
        if kind == "udpout":
            return self._udp is not None
        if kind == "udpin":
            return self._udp is not None and bool(self._udp_peers)
        if kind == "serial":
            return self._serial_fd is not None
        return bool(self._streams)

    @property
    def decoder(self) -> Any:
        """The pymavlink object that decodes (and checks signatures of) incoming frames."""
        return self._decoder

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
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        for transport in list(self._streams):
            transport.close()
        self._streams.clear()
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 2.0)
        if self._udp is not None:
            self._udp.close()
            self._udp = None
        self._close_serial()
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

    # --- receive ------------------------------------------------------------------------
    def _deliver(self, splitter: FrameSplitter, data: bytes, final: bool = False) -> None:
        self.stats.rx_bytes += len(data)
        for msg in splitter.feed(data, final):
            self.stats.rx_msgs += 1
            try:
                self.on_message(msg)
            except Exception:  # one bad handler must not kill the link
                self.stats.handler_errors += 1
                log.exception("on_message raised for %s", msg.get_type())

    def _new_splitter(self) -> FrameSplitter:
        return FrameSplitter(self._decoder, self.stats)

    def _peer_connected(self) -> None:
        """Tell `on_connect` (a raising hook is logged, never fatal to the link)."""
        if self.on_connect is not None:
            try:
                self.on_connect()
            except Exception:
                log.exception("%s: on_connect raised", self.url)

    # --- transmit -----------------------------------------------------------------------
    def _emit(self, buf: bytes) -> None:
        sent = False
        kind = self.endpoint.kind
        if self._closed:
            pass
        elif kind in ("udpin", "udpout"):
            udp = self._udp
            if udp is not None:
                if kind == "udpout":
                    udp.sendto(buf)
                    sent = True
                else:
                    for addr in self._udp_peers:
                        udp.sendto(buf, addr)
                        sent = True
        elif kind == "serial":
            sent = self._serial_write(buf)
        else:
            for transport in self._streams:
                if transport.get_write_buffer_size() < WRITE_BUFFER_LIMIT:
                    transport.write(buf)
                    sent = True
        if sent:
            self.stats.tx_msgs += 1
            if self.on_sent is not None:
                try:
                    self.on_sent(buf)
                except Exception:
                    log.exception("on_sent raised")
        else:
            self.stats.tx_dropped += 1

    # --- UDP ----------------------------------------------------------------------------
    async def _open_udp(self) -> None:
        ep = self.endpoint
        proto = _UdpProtocol(self)
        if ep.kind == "udpin":
            transport, _ = await self._loop.create_datagram_endpoint(
                lambda: proto, local_addr=(ep.host, ep.port))
        else:
            transport, _ = await self._loop.create_datagram_endpoint(
                lambda: proto, remote_addr=(ep.host, ep.port))
        self._udp = transport
        sock = transport.get_extra_info("sockname")
        self.local_address = (sock[0], sock[1])
        if ep.kind == "udpout":
            self.stats.peers = 1
            self._connected_event.set()

    def _udp_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        peers = self._udp_peers
        splitter = peers.pop(addr, None)
        new = splitter is None
        if splitter is None:
            splitter = self._new_splitter()
            if len(peers) >= MAX_PEERS:
                peers.pop(next(iter(peers)))  # forget the least recently heard peer
            log.info("%s: new peer %s", self.url, addr)
        peers[addr] = splitter  # most recently heard last
        if self.endpoint.kind == "udpin":
            self.stats.peers = len(peers)
        self._connected_event.set()
        if new:
            self._peer_connected()
        self._deliver(splitter, data, final=True)

    # --- TCP ----------------------------------------------------------------------------
    def _stream_made(self, transport: asyncio.Transport) -> None:
        if self.endpoint.kind == "tcp":
            if self._ever_connected:
                self.stats.reconnects += 1
                log.info("%s: reconnected", self.url)
            self._ever_connected = True
        self._streams[transport] = self._new_splitter()
        self.stats.peers = len(self._streams)
        self._connected_event.set()
        self._peer_connected()
        with contextlib.suppress(OSError, AttributeError):
            sock = transport.get_extra_info("socket")
            if sock is not None:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _stream_data(self, transport: asyncio.Transport, data: bytes) -> None:
        splitter = self._streams.get(transport)
        if splitter is None:
            return
        if len(data) <= SLICE_BYTES:
            self._deliver(splitter, data)
            return
        # a flood arrives as one big read (asyncio reads up to 256 KiB): parsing it in one
        # callback would hold the loop, and the control tick, for tens of ms. Parse a slice,
        # let the loop run, parse the next; reading stays paused so the order is kept.
        transport.pause_reading()
        self._deliver_slices(transport, splitter, memoryview(data), 0)

    def _deliver_slices(self, transport: asyncio.Transport, splitter: FrameSplitter,
                        data: memoryview, pos: int) -> None:
        if self._streams.get(transport) is not splitter:  # the connection went away
            return
        end = min(pos + SLICE_BYTES, len(data))
        self._deliver(splitter, bytes(data[pos:end]))
        if end < len(data):
            self._loop.call_soon(self._deliver_slices, transport, splitter, data, end)
        elif not transport.is_closing():
            transport.resume_reading()

    def _stream_lost(self, transport: asyncio.Transport) -> None:
        if self._streams.pop(transport, None) is not None:
            log.info("%s: connection closed", self.url)
        self.stats.peers = len(self._streams)
        if self.endpoint.kind == "tcp":
            self._lost.set()

    async def _open_tcpin(self) -> None:
        ep = self.endpoint
        self._server = await self._loop.create_server(
            lambda: _StreamProtocol(self), ep.host, ep.port, reuse_address=True)
        sock = self._server.sockets[0].getsockname()
        self.local_address = (sock[0], sock[1])

    async def _tcp_client(self) -> None:
        """Connect, wait for the connection to drop, back off, repeat — until closed."""
        ep = self.endpoint
        backoff = BACKOFF_MIN_S
        while not self._closed:
            try:
                self._lost.clear()
                transport, _ = await asyncio.wait_for(self._loop.create_connection(
                    lambda: _StreamProtocol(self), ep.host, ep.port), 5.0)
            except (OSError, TimeoutError) as exc:
                log.debug("%s: connect failed: %s", self.url, exc)
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2.0, BACKOFF_MAX_S)
                continue
            backoff = BACKOFF_MIN_S
            sock = transport.get_extra_info("sockname")
            if sock:
                self.local_address = (sock[0], sock[1])
            await self._lost.wait()
            await asyncio.sleep(BACKOFF_MIN_S)

    # --- serial -------------------------------------------------------------------------
    def _open_serial(self) -> None:
        import termios  # POSIX only; imported here so the module loads anywhere

        ep = self.endpoint
        fd = os.open(ep.host, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{ep.port}", None)
            if speed is None:
                raise ValueError(f"bad MAVLink URL {self.url!r}: unsupported baud {ep.port}; "
                                 f"expected {URL_FORMS}")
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
            log.warning("%s: cannot set serial attributes: %s", self.url, exc)
        except BaseException:
            os.close(fd)
            raise
        self._serial_fd = fd
        self._serial_splitter = self._new_splitter()
        self._serial_pending.clear()
        self._loop.add_reader(fd, self._serial_readable)
        self.stats.peers = 1
        self._connected_event.set()

    def _serial_readable(self) -> None:
        fd = self._serial_fd
        if fd is None or self._serial_splitter is None:
            return
        try:
            data = os.read(fd, 65536)
        except BlockingIOError:
            return
        except OSError as exc:
            log.warning("%s: serial read failed: %s", self.url, exc)
            self._close_serial()
            self._lost.set()
            return
        if data:
            self._deliver(self._serial_splitter, data)

    def _serial_write(self, buf: bytes) -> bool:
        fd = self._serial_fd
        if fd is None:
            return False
        if self._serial_pending:
            if len(self._serial_pending) + len(buf) > WRITE_BUFFER_LIMIT:
                return False
            self._serial_pending.extend(buf)
            return True
        try:
            n = os.write(fd, buf)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            log.warning("%s: serial write failed: %s", self.url, exc)
            self._close_serial()
            self._lost.set()
            return False
        if n < len(buf):
            self._serial_pending.extend(buf[n:])
            self._loop.add_writer(fd, self._serial_writable)
        return True

    def _serial_writable(self) -> None:
        fd = self._serial_fd
        if fd is None:
            return
        try:
            n = os.write(fd, self._serial_pending)
        except BlockingIOError:
            return
        except OSError as exc:
            log.warning("%s: serial write failed: %s", self.url, exc)
            self._close_serial()
            self._lost.set()
            return
        del self._serial_pending[:n]
        if not self._serial_pending:
            self._loop.remove_writer(fd)

    def _close_serial(self) -> None:
        fd = self._serial_fd
        if fd is None:
            return
        self._serial_fd = None
        self.stats.peers = 0
        with contextlib.suppress(Exception):
            self._loop.remove_reader(fd)
            self._loop.remove_writer(fd)
        with contextlib.suppress(OSError):
            os.close(fd)

    async def _serial_keeper(self) -> None:
        """Reopen the serial port after it went away (USB unplug), with backoff."""
        backoff = BACKOFF_MIN_S
        while not self._closed:
            await self._lost.wait()
            self._lost.clear()
            while not self._closed and self._serial_fd is None:
                await asyncio.sleep(backoff)
                try:
                    self._open_serial()
                except OSError as exc:
                    log.debug("%s: reopen failed: %s", self.url, exc)
                    backoff = min(backoff * 2.0, BACKOFF_MAX_S)
                    continue
                self.stats.reconnects += 1
                backoff = BACKOFF_MIN_S
                self._peer_connected()

    async def _start(self) -> None:
        kind = self.endpoint.kind
        if kind in ("udpin", "udpout"):
            await self._open_udp()
        elif kind == "tcpin":
            await self._open_tcpin()
        elif kind == "tcp":
            self._tasks.append(asyncio.create_task(self._tcp_client(), name=f"link {self.url}"))
        else:
            self._open_serial()
            self._tasks.append(asyncio.create_task(self._serial_keeper(),
                                                   name=f"link {self.url}"))


class _UdpProtocol(asyncio.DatagramProtocol):
    """Datagrams → the link's per-peer parser."""

    def __init__(self, link: Link) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        """Parse one datagram."""
        self._link._udp_received(data, addr)

    def error_received(self, exc: Exception) -> None:
        """ICMP errors (peer not listening yet) are normal on UDP: ignore them."""
        log.debug("%s: %s", self._link.url, exc)


class _StreamProtocol(asyncio.Protocol):
    """One TCP connection → the link's parser for that connection."""

    def __init__(self, link: Link) -> None:
        self._link = link
        self._transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        """Register the connection with the link."""
        assert isinstance(transport, asyncio.Transport)
        self._transport = transport
        if self._link._closed:
            transport.close()
            return
        self._link._stream_made(transport)

    def data_received(self, data: bytes) -> None:
        """Parse bytes as they come."""
        if self._transport is not None:
            self._link._stream_data(self._transport, data)

    def connection_lost(self, exc: Exception | None) -> None:
        """Forget the connection (a client link then reconnects)."""
        if self._transport is not None:
            self._link._stream_lost(self._transport)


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
    await link._start()
    return link
