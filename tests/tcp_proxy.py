"""A TCP proxy between a service and a SITL, for tests that need the autopilot link itself to
misbehave: inject bytes between whole frames (fuzz, floods), cut the link and restore it.

`TcpProxy(sitl_port, port)` listens on `port` (default 0: a port the OS picks, read back into
`port`) and connects each client to the SITL on `sitl_port` (settable later: the proxy's port
goes into the service's config before the rig, and so the SITL's port, exists). SITL →
service is forwarded frame by frame (so injected bytes never split a frame); service → SITL
unchanged, and the frames going up are decoded and kept (`sent_up`) so a test can see what
actually reached the autopilot. `cut()` closes both connections and stops listening (the
service's reconnects are refused), `restore()` listens again on the same port (the one it
got: a restart on a known port, as a real autopilot's). Threads only: the tests using it
are synchronous. `proxied_rig` is a `fault_rig.Rig` with its autopilot link through one.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from fault_rig import Rig, Row, running

from protocol.mavlink.dialect import MAV_FRAME_LOCAL_NED
from protocol.mavlink.frames import new_mavlink


class TcpProxy:
    """TCP proxy to the SITL: frame-aligned injection downwards, cut and restore."""

    def __init__(self, sitl_port: int = 0, port: int = 0) -> None:
        self.sitl_port = sitl_port
        self.port = port
        self.lock = threading.Lock()
        self.to_service: socket.socket | None = None
        self.to_sitl: socket.socket | None = None
        self.stop = threading.Event()
        self.forwarded = 0
        self.connections = 0
        self.last_down: dict[int, bytes] = {}  # msgid → the newest SITL frame of that id
        self.sent_up: list[tuple[float, Any]] = []  # (monotonic s, decoded msg) service → SITL
        self._listening = threading.Event()
        self.listener = self._listen()

    # -- control ---------------------------------------------------------------------------
    def cut(self) -> None:
        """Drop both connections and refuse new ones until `restore()`."""
        self._listening.clear()
        with contextlib.suppress(OSError):
            self.listener.close()
        for s in (self.to_service, self.to_sitl):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
                with contextlib.suppress(OSError):
                    s.close()

    def restore(self) -> None:
        """Accept connections again (same port)."""
        self.listener = self._listen()

    def inject(self, chunk: bytes) -> None:
        """Send bytes to the service between two whole frames."""
        s = self.to_service
        if s is not None:
            with self.lock, contextlib.suppress(OSError):  # a reconnecting service
                s.sendall(chunk)

    def up(self, kind: str, since: float = 0.0) -> list[tuple[float, Any]]:
        """Messages of type `kind` the service sent to the SITL at or after `since`."""
        with self.lock:
            return [(t, m) for t, m in self.sent_up if t >= since and m.get_type() == kind]

    def close(self) -> None:
        """Stop pumping and close the sockets."""
        self.stop.set()
        self.cut()

    # -- pumps -----------------------------------------------------------------------------
    def _listen(self) -> socket.socket:
        listener = socket.create_server(("127.0.0.1", self.port))
        self.port = int(listener.getsockname()[1])  # port 0: the one the OS picked
        self._listening.set()
        threading.Thread(target=self._serve, args=(listener,), daemon=True).start()
        return listener

    def _serve(self, listener: socket.socket) -> None:
        listener.settimeout(0.2)
        while not self.stop.is_set() and self._listening.is_set():
            try:
                service, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:  # closed by cut()/close()
                return
            try:
                sitl = socket.create_connection(("127.0.0.1", self.sitl_port), timeout=2)
            except OSError:
                service.close()  # the SITL is not up yet: the service retries
                continue
            self.to_service, self.to_sitl = service, sitl
            self.connections += 1
            threading.Thread(target=self._pump_up, args=(service, sitl), daemon=True).start()
            threading.Thread(target=self._pump_down, args=(sitl, service), daemon=True).start()

    def _pump_up(self, service: socket.socket, sitl: socket.socket) -> None:
        """Service → SITL, unchanged; decoded on the side for `up()`."""
        parser = new_mavlink()
        try:
            while not self.stop.is_set():
                data = service.recv(65536)
                if not data:
                    break
                sitl.sendall(data)
                now = time.monotonic()
                msgs = parser.parse_buffer(data) or []
                with self.lock:
                    self.sent_up += [(now, m) for m in msgs]
        except OSError:
            pass
        finally:
            with contextlib.suppress(OSError):
                sitl.close()

    def _pump_down(self, sitl: socket.socket, service: socket.socket) -> None:
        """SITL → service, whole frames only, so injected bytes never split one."""
        buf = b""
        sitl.settimeout(0.2)
        while not self.stop.is_set():
            try:
                data = sitl.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                break
            if not data:
                break
            buf += data
            while len(buf) >= 12 and buf[0] == 0xFD:
                size = buf[1] + 12 + (13 if buf[2] & 1 else 0)
                if len(buf) < size:
                    break
                frame = buf[:size]
                try:
                    with self.lock:
                        service.sendall(frame)
                except OSError:  # the service went away (or cut())
                    return
                self.forwarded += 1
                self.last_down[frame[7] | frame[8] << 8 | frame[9] << 16] = frame
                buf = buf[size:]
            if buf and buf[0] != 0xFD:  # not a v2 start: resynchronise (never happens)
                i = buf.find(b"\xfd")
                buf = b"" if i < 0 else buf[i:]
        with contextlib.suppress(OSError):
            service.close()


@contextlib.contextmanager
def proxied_rig(tmp: Path, name: str, settle_s: float, sitl: list[str] | None = None,
                service: dict[str, object] | None = None) -> Iterator[tuple[Rig, TcpProxy]]:
    """A `fault_rig.Rig` (SITL + service holding 4 m, engaged) whose autopilot link runs
    through a `TcpProxy`; yields once the SITL has run `settle_s` s."""
    proxy = TcpProxy()
    row = Row(name, sitl=list(sitl or []),
              service={"mavlink.autopilot_url": f"tcp:127.0.0.1:{proxy.port}",
                       **(service or {})},
              target=(MAV_FRAME_LOCAL_NED, 4.0))
    rig = Rig(row, tmp)
    proxy.sitl_port = rig.port
    try:
        with running({name: rig}, settle_s):
            yield rig, proxy
    finally:
        proxy.close()
