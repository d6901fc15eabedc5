"""ArduPilot's real ArduSub SITL for the real-ArduSub test tier (issue #16).

`FATHOM_ARDUSUB` names the launcher (`../shared/ardusub/run-ardusub`; `.ci/run` sets it);
without it the tier is skipped with that reason, so a user's clone still passes. `ArduSub`
starts one instance on loopback (SERIAL0 = tcp 5760 + 10·I: the autopilot link Fathom uses;
SERIAL1 = 5762 + 10·I, open once SERIAL0 has a client), and `Watch` sits on SERIAL1 as a
second ground station (system 255, the only one ArduSub takes pilot input from): it reads the
truth (SIM_STATE, asked at 10 Hz), the heartbeat, SERVO_OUTPUT_RAW, RC_CHANNELS and the
autopilot's STATUSTEXT, and it can arm, disarm, change the mode and send MANUAL_CONTROL.
ArduSub paces itself in real time here (`--speedup 1`): Fathom's tick is the wall clock.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from conftest import wait_for
from mavlink_peer import PeerLink

from protocol.mavlink.dialect import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    mavutil,
)

ENV = "FATHOM_ARDUSUB"
BASE_PORT = 5760
SIM_STATE_ID = 108  # SIM_STATE: the SITL's truth (alt −depth, vd)
MANUAL = 19  # ArduSub custom modes
ALT_HOLD = 2
NEUTRAL_PWM = 1500
DEAD_BAND_PWM = 25  # ArduSub's SITL ESC: no thrust within ±25 µs of neutral
RELATIVE_ALT = 6  # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: the depth target ALT_HOLD takes
Z_ONLY = 3579  # POSITION_TARGET_TYPEMASK: everything ignored but z
EKF_ORIGIN_S = 60.0  # wall s for ArduSub's EKF origin on a loaded machine (~17 s idle)


def launcher() -> Path:
    """The run-ardusub launcher from `FATHOM_ARDUSUB`, or skip the test saying why."""
    value = os.environ.get(ENV, "")
    if not value:
        pytest.skip(f"real ArduSub tier: {ENV} is not set (.ci/run sets it)")
    path = Path(value)
    if not (path.is_file() and os.access(path, os.X_OK)):
        pytest.skip(f"real ArduSub tier: {ENV}={value} is not an executable")
    return path


def _free(port: int) -> bool:
    """Nobody listens on the port (SO_REUSEADDR, as ArduSub binds: a closed connection's
    TIME_WAIT after a restart does not hold it)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_instance() -> int:
    """An instance number whose four ports are free now (5760 + 10·I … + 3)."""
    for inst in range(1, 60):
        if all(_free(BASE_PORT + 10 * inst + k) for k in range(4)):
            return inst
    raise AssertionError("no free ArduSub instance ports")


class ArduSub:
    """One run-ardusub process (its own temporary work folder, parameters wiped)."""

    def __init__(self, tmp: Path, *extra: str) -> None:
        self.instance = free_instance()
        self.port = BASE_PORT + 10 * self.instance
        self.watch_port = self.port + 2
        self.work = tmp / f"ardusub{self.instance}"
        self.work.mkdir(parents=True, exist_ok=True)
        self.log = tmp / f"ardusub{self.instance}.log"
        self.extra = extra
        self.popen = self._start()

    def _start(self) -> subprocess.Popen[bytes]:
        env = dict(os.environ, ARDUSUB_WORKDIR=str(self.work))
        popen = subprocess.Popen([str(launcher()), "-I", str(self.instance), *self.extra],
                                 stdout=self.log.open("ab"), stderr=subprocess.STDOUT,
                                 env=env, start_new_session=True)
        wait_for(lambda: not _free(self.port) or popen.poll() is not None, 60.0,
                 "ArduSub to listen")
        assert popen.poll() is None, self.log.read_text(errors="replace")[-2000:]
        return popen

    def restart(self) -> None:
        """Power-cycle it: stop the simulator and boot it again on the same instance, ports
        and work folder (eeprom kept; run-ardusub wipes the parameters as at every boot)."""
        self.stop()
        wait_for(lambda: _free(self.port), 30.0, "ArduSub's port released")
        self.popen = self._start()

    def url(self) -> str:
        """Fathom's autopilot link to it."""
        return f"tcp:127.0.0.1:{self.port}"

    def stop(self) -> None:
        """SIGTERM (the launcher stops the simulator), then insist."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait(10)


@dataclass
class Seen:
    """What the watch heard, stamped with the monotonic clock."""

    depth: list[tuple[float, float]] = field(default_factory=list)  # SIM_STATE truth
    heartbeat: list[tuple[float, bool, int]] = field(default_factory=list)  # armed, mode
    servos: list[tuple[float, int, int]] = field(default_factory=list)  # vertical PWM
    throttle: list[tuple[float, int]] = field(default_factory=list)  # RC_CHANNELS chan3
    texts: list[tuple[float, str]] = field(default_factory=list)  # the autopilot's
    counts: dict[str, int] = field(default_factory=dict)
    acks: list[tuple[float, int, int]] = field(default_factory=list)


class Watch(PeerLink):
    """A second ground station on SERIAL1 (system 255): truth, outputs, and the third party
    that arms, disarms, switches modes, holds the sticks (MANUAL_CONTROL) or streams ALT_HOLD's
depth target (SET_POSITION_TARGET_GLOBAL_INT)."""

    def __init__(self, ardusub: ArduSub, port: int | None = None) -> None:
        super().__init__(wait_for(lambda: _connect(port or ardusub.watch_port), 60.0,
                                  "ArduSub's SERIAL1"))
        self.seen = Seen()
        self.lock = threading.Lock()
        self.stick: int | None = None  # MANUAL_CONTROL z sent at 5 Hz while set
        self.alt_hold_target: float | None = None  # ArduSub depth streamed at 5 Hz while set
        self.start(self._read, self._send)

    def _send(self) -> None:
        next_rate = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_rate:  # asked again now and then: a reboot forgets it
                self.send("command_long", 1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                SIM_STATE_ID, 100_000, 0, 0, 0, 0, 0)
                self.send("heartbeat", 6, 8, 0, 0, 4)
                next_rate = now + 1.0
            stick = self.stick  # once: the test may clear it meanwhile
            if stick is not None:
                self.send("manual_control", 1, 0, 0, stick, 0, 0)
            target = self.alt_hold_target
            if target is not None:  # ALT_HOLD follows a streamed target (its leash is short)
                self.send("set_position_target_global_int", 0, 1, 1, RELATIVE_ALT, Z_ONLY,
                          0, 0, -target, 0, 0, 0, 0, 0, 0, 0, 0)
            self._stop.wait(0.2)

    def _read(self) -> None:
        for m in self.received():
            kind, t = m.get_type(), time.monotonic()
            with self.lock:
                s = self.seen
                s.counts[kind] = s.counts.get(kind, 0) + 1
                if kind == "SIM_STATE":
                    s.depth.append((t, -float(m.alt)))
                elif kind == "HEARTBEAT" and m.type != 6:
                    s.heartbeat.append((t, bool(m.base_mode & 128), int(m.custom_mode)))
                elif kind == "SERVO_OUTPUT_RAW":
                    s.servos.append((t, int(m.servo5_raw), int(m.servo6_raw)))  # vertical
                elif kind == "RC_CHANNELS":
                    s.throttle.append((t, int(m.chan3_raw)))
                elif kind == "STATUSTEXT":
                    s.texts.append((t, str(m.text)))
                elif kind == "COMMAND_ACK":
                    s.acks.append((t, int(m.command), int(m.result)))

    # -- acting as the third party -------------------------------------------------------
    def arm(self, timeout: float = 30.0) -> None:
        """Arm ArduSub in MANUAL; neutral sticks meanwhile, so its pilot-input failsafe does
        not disarm it before Fathom's overrides take over (the caller clears `stick`)."""
        self.stick = 500
        self.set_mode(MANUAL)
        since = time.monotonic()  # MANUAL in a heartbeat after the request, and one more, so
        wait_for(lambda: [m for t, _, m in self._beats(since)][-2:] == [MANUAL, MANUAL],
                 10.0, "MANUAL")  # Fathom's view has it too before it engages
        self.arm_until(self.armed, timeout, "ArduSub armed")

    def _beats(self, since: float) -> list[tuple[float, bool, int]]:
        with self.lock:
            return [x for x in self.seen.heartbeat if x[0] >= since]

    def disarm(self) -> None:
        """Disarm it under whoever flies it."""
        self.send("command_long", 1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                        0, 0, 0, 0, 0, 0, 0)

    def set_mode(self, mode: int) -> None:
        """Switch its flight mode."""
        self.send("set_mode", 1, 1, mode)

    # -- what the tests read ---------------------------------------------------------------
    def armed(self) -> bool:
        """The last heartbeat said armed."""
        with self.lock:
            return bool(self.seen.heartbeat) and self.seen.heartbeat[-1][1]

    def mode(self) -> int | None:
        """The last heartbeat's custom mode."""
        with self.lock:
            return self.seen.heartbeat[-1][2] if self.seen.heartbeat else None

    def depth(self) -> float | None:
        """The last true depth (SIM_STATE)."""
        with self.lock:
            return self.seen.depth[-1][1] if self.seen.depth else None

    def depths(self, t0: float, t1: float = float("inf")) -> list[float]:
        """True depths between two monotonic times."""
        with self.lock:
            return [z for t, z in self.seen.depth if t0 <= t < t1]

    def servos(self, t0: float, t1: float = float("inf")) -> list[tuple[float, int, int]]:
        """Vertical thruster PWMs between two monotonic times."""
        with self.lock:
            return [x for x in self.seen.servos if t0 <= x[0] < t1]

    def said(self, words: str, since: float = 0.0) -> list[str]:
        """The autopilot's STATUSTEXTs containing `words`."""
        with self.lock:
            return [x for t, x in self.seen.texts if t >= since and words in x]


def _connect(port: int) -> Any:
    try:
        return mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255,
                                          source_component=191, autoreconnect=False)
    except OSError:
        return None


@contextlib.contextmanager
def running(tmp: Path, *extra: str) -> Iterator[ArduSub]:
    """An ArduSub for the block, stopped whatever happens."""
    ardusub = ArduSub(tmp, *extra)
    try:
        yield ardusub
    finally:
        ardusub.stop()
