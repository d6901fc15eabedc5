"""Real-process harness for the runtime's end-to-end tests and benchmarks: `fathom sitl` and
`fathom run` on loopback with ports chosen at runtime, a pymavlink ground station, and readers
for the SITL truth file and the service's recordings."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from conftest import printed_port, wait_for
from mavlink_peer import command_acked

from protocol.mavlink.dialect import (
    MAV_AUTOPILOT_INVALID,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    mavutil,
)
from protocol.mavlink.dialect import (  # re-exported to the e2e tests
    MAV_FRAME_GLOBAL_TERRAIN_ALT as MAV_FRAME_GLOBAL_TERRAIN_ALT,
)
from protocol.mavlink.dialect import MAV_FRAME_LOCAL_NED as MAV_FRAME_LOCAL_NED

ROOT = Path(__file__).resolve().parents[1]


class Proc:
    """A `python -m service ...` subprocess with its output in a file."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.log = log
        self._fh = log.open("w")
        env = dict(os.environ, PYTHONUNBUFFERED="1", MAVLINK20="1")
        env.pop("NOTIFY_SOCKET", None)
        self.popen = subprocess.Popen([sys.executable, "-m", "service", *args], cwd=ROOT,
                                      stdout=self._fh, stderr=subprocess.STDOUT, env=env)

    def text(self) -> str:
        """Everything it printed so far."""
        return self.log.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int | None:
        """Signal it and wait; SIGKILL if it does not stop in time."""
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout)
        self._fh.close()
        return self.popen.returncode


def start_sitl(tmp: Path, *extra: str, name: str = "sitl", port: int = 0
               ) -> tuple[Proc, int, Path]:
    """`fathom sitl` on tcpin:127.0.0.1:<port, or a free one>; (process, port, truth CSV)."""
    truth = tmp / f"{name}-truth.csv"
    proc = Proc(["sitl", "--endpoint", f"tcpin:127.0.0.1:{port}", "--truth-file", str(truth),
                 *extra], tmp / f"{name}.log")
    try:
        bound = printed_port(proc.text, "ready on tcpin:", what="the SITL to listen")
    except AssertionError:
        proc.stop()
        raise
    return proc, bound, truth


def start_service(tmp: Path, ap_port: int, gcs_port: int, state: Path, *sets: str,
                  name: str = "run") -> Proc:
    """`fathom run` against the SITL and a ground station on `gcs_port`."""
    args = ["run", "--set", f"mavlink.autopilot_url=tcp:127.0.0.1:{ap_port}",
            "--set", f"mavlink.gcs_url=udpout:127.0.0.1:{gcs_port}",
            "--set", f"service.state_dir={state}", "--set", "telemetry.enabled=false"]
    for s in sets:
        args += ["--set", s]
    return Proc(args, tmp / f"{name}.log")


class Gcs:
    """A ground station on udpin:127.0.0.1:<port> (pymavlink), collecting what it hears; by
    default on a port the OS picks (bound at 0, `port` read back from the socket)."""

    def __init__(self, port: int | None = None, url: str | None = None) -> None:
        self.conn = mavutil.mavlink_connection(url or f"udpin:127.0.0.1:{port or 0}",
                                               source_system=255, source_component=190)
        self.port = port or int(self.conn.port.getsockname()[1])
        self.msgs: dict[str, list[tuple[float, Any]]] = defaultdict(list)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb and getattr(self.conn, "clients", None):
                next_hb = time.monotonic() + 1.0
                self.conn.mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0,
                                             MAV_STATE_ACTIVE)
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ValueError):
                continue
            if msg is None:
                continue
            with self._lock:
                self.msgs[msg.get_type()].append((time.monotonic(), msg))

    def got(self, kind: str, since: float = 0.0) -> list[Any]:
        """Messages of a type received after monotonic time `since`."""
        with self._lock:
            return [m for t, m in self.msgs.get(kind, []) if t >= since]

    def texts(self, since: float = 0.0) -> list[str]:
        """STATUSTEXT strings received."""
        return [m.text for m in self.got("STATUSTEXT", since)]

    def heartbeat_191(self, since: float = 0.0) -> Any:
        """The latest HEARTBEAT from component 191, if any."""
        hbs = [m for m in self.got("HEARTBEAT", since) if m.get_srcComponent() == 191]
        return hbs[-1] if hbs else None

    def command(self, cmd: int, *params: float, target: tuple[int, int] = (1, 191),
                timeout: float = 15.0) -> int:
        """COMMAND_LONG and its ACK result (retried once a second)."""
        return command_acked(
            lambda c, p: self.conn.mav.command_long_send(target[0], target[1], c, 0, *p),
            lambda t0: self.got("COMMAND_ACK", t0), cmd, params, timeout, "ground station",
            poll=0.02)

    def engage(self, timeout: float = 10.0) -> None:
        """Engage, retrying while it is temporarily rejected (the service may not have seen
        the autopilot's armed heartbeat yet)."""
        deadline = time.monotonic() + timeout
        while True:
            result = self.command(400, 1)
            if result == 0:
                return
            if result != 1 or time.monotonic() > deadline:
                raise AssertionError(f"engage refused ({result}): {self.texts()[-3:]}")
            time.sleep(0.3)

    def close(self) -> None:
        """Stop listening."""
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


def stop_rig(sitl: Proc, service: Proc | None, gcs: Gcs,
             watcher: subprocess.Popen[bytes] | None = None) -> None:
    """The end of a rig, whatever failed: the watching console, the service, the SITL, the
    ground station's socket."""
    if watcher is not None:
        watcher.kill()
        watcher.wait(timeout=10)
    if service is not None:
        service.stop()
    sitl.stop()
    gcs.close()


@dataclass
class Watched:
    """A watched rig: the SITL, `fathom run` publishing over Zenoh on `port` (the OS's pick),
    the ground station, and a headless console recording everything to `rec`."""

    sitl: Proc
    ap_port: int
    gcs: Gcs
    service: Proc
    port: int
    rec: Path

    def console_once(self) -> dict[str, Any]:
        """`fathom console --once --json`'s view of the vehicles it heard (may be none)."""
        once = subprocess.run(
            [sys.executable, "-m", "service", "console", "--connect",
             f"tcp/127.0.0.1:{self.port}", "--once", "--json", "--wait", "3"],
            cwd=ROOT, capture_output=True, timeout=60)
        assert once.returncode == 0 or b"no vehicle seen" in once.stderr, once.stderr
        vehicles: dict[str, Any] = json.loads(once.stdout)["vehicles"]
        return vehicles


@contextlib.contextmanager
def watched_service(tmp: Path, *sets: str) -> Iterator[Watched]:
    """SITL + `fathom run` with Zenoh telemetry listening on port 0 (the port read from its
    log) + a console watching it, engaged on the armed vehicle; all torn down afterwards."""
    sitl, ap_port, _ = start_sitl(tmp)
    gcs = Gcs()
    service: Proc | None = None
    watcher: subprocess.Popen[bytes] | None = None
    rec = tmp / "watch.jsonl"
    try:
        service = start_service(tmp, ap_port, gcs.port, tmp / "state", "telemetry.enabled=true",
                                'telemetry.listen=["tcp/127.0.0.1:0"]', *sets)
        port = printed_port(service.text, "listen ['", what="the service's Zenoh port")
        watcher = subprocess.Popen(
            [sys.executable, "-m", "service", "console", "--connect", f"tcp/127.0.0.1:{port}",
             "--headless", "--record", str(rec)], cwd=ROOT)
        wait_for(lambda: gcs.heartbeat_191(), 60, what="the service's heartbeat")
        assert sitl_command(ap_port, 400, 1) == 0  # arm the autopilot
        gcs.engage(timeout=30)
        yield Watched(sitl, ap_port, gcs, service, port, rec)
    finally:
        stop_rig(sitl, service, gcs, watcher)


def truth(path: Path) -> list[dict[str, float]]:
    """The SITL truth rows so far (t_s, depth_m, rpm_pct, armed, …) as floats."""
    if not path.exists():
        return []
    rows = []
    with path.open() as fh:
        for r in csv.DictReader(fh):
            try:
                rows.append({k: float(v) for k, v in r.items() if v not in ("", None)})
            except (TypeError, ValueError):
                break  # the last line may be half written
    return rows


def ticks(state: Path) -> list[dict[str, str]]:
    """Every tick row the service recorded under `state` (all sessions, in order)."""
    out: list[dict[str, str]] = []
    for p in sorted((state / "recordings").glob("*.ticks.csv")):
        with p.open() as fh:
            out += [r for r in csv.DictReader(fh) if r.get("events") is not None]
    return out


def ask_sitl(port: int, ask: Callable[[Any], None], kind: str,
             answers: Callable[[Any], bool], what: str, timeout: float = 15.0,
             source: tuple[int, int] = (255, 190)) -> Any:
    """Ask the SITL autopilot over a TCP connection of our own (`ask(mav)`, again every
    second) until a `kind` message that `answers` comes back; that message."""
    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=source[0],
                                      source_component=source[1])
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            ask(conn.mav)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:
                m = conn.recv_match(type=kind, blocking=True, timeout=0.5)
                if m is not None and answers(m):
                    return m
        raise AssertionError(f"the SITL never answered {what}")
    finally:
        conn.close()


def sitl_command(port: int, cmd: int, *params: float, timeout: float = 15.0) -> int:
    """A command to the SITL autopilot (component 1) as a second TCP ground station."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    ack = ask_sitl(port, lambda mav: mav.command_long_send(1, 1, cmd, 0, *p), "COMMAND_ACK",
                   lambda m: bool(m.command == cmd), f"COMMAND_LONG {cmd}", timeout)
    return int(ack.result)
