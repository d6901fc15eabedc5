"""MAVLink frames out of a byte stream: a resynchronising splitter and the link counters.

pymavlink's own stream parser drops a whole frame's worth of bytes when a stray start marker
precedes a real frame. `FrameSplitter` instead verifies each candidate frame (length, CRC via
pymavlink's `decode`) and on failure skips one byte and rescans, so garbage between frames
costs only the garbage. Frames with unknown message ids cannot be verified (no CRC extra) and
are treated as garbage too (counted in `rx_unknown`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from protocol.mavlink.dialect import mavlink2

_V1, _V2 = mavlink2.PROTOCOL_MARKER_V1, mavlink2.PROTOCOL_MARKER_V2
_MARKERS = re.compile(rb"[\xfd\xfe]")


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
