"""MAVLink link URLs: which transport, where (`parse_url`).

`udpin:HOST:PORT` listens and replies to every peer it has heard from; `udpout:HOST:PORT`
sends to a fixed peer; `tcp:HOST:PORT` connects and reconnects by itself; `tcpin:HOST:PORT`
accepts any number of clients; `/dev/ttyX:BAUD` or `serial:/dev/ttyX:BAUD` opens a serial port.
"""

from __future__ import annotations

from dataclasses import dataclass

URL_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, " \
            "/dev/ttyX:BAUD or serial:/dev/ttyX:BAUD"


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
