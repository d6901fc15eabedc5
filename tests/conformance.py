"""One set of wire checks for an ArduSub-like autopilot (issue #16, item 8), run by
tests/test_ardusub_conformance.py against both `fathom sitl` and ArduPilot's real ArduSub SITL.

A `Peer` is a pymavlink ground station (system 255, the only one ArduSub takes pilot input
from) on the autopilot's link, with the two things that differ by design between the two
vehicles behind one face: where the truth comes from (`fathom sitl`: NAMED_VALUE_FLOAT SIM_Z;
ArduSub: SIM_STATE) and which servo carries the vertical thrust (`fathom sitl`: servo 3 at
1500 − 4u, the command's own PWM; ArduSub's vectored frame: servos 5 and 6 at 1500 + 4u).
docs/sitl.md lists every difference these checks found and why it is kept.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

from conftest import wait_for
from mavlink_peer import PeerLink, command_acked

from protocol.mavlink.dialect import MAV_CMD_SET_MESSAGE_INTERVAL, mavutil

SERVO_ID = 36  # SERVO_OUTPUT_RAW
VFR_HUD_ID = 74
SIM_STATE_ID = 108
UINT16_MAX = 65535


@dataclass(frozen=True)
class Kind:
    """What differs by design between the two autopilots, as data."""

    name: str
    truth: str  # "SIM_Z" (NAMED_VALUE_FLOAT) or "SIM_STATE"
    servo: str  # the vertical thrusters' servo field
    servo_sign: int  # servo PWM = 1500 + sign · 4u for a command PWM 1500 − 4u
    pa_per_m: float  # the autopilot's own pressure → depth constant


class Peer(PeerLink):
    """A ground station on the autopilot link, recording everything it hears by type."""

    def __init__(self, url: str, kind: Kind, source_system: int = 255) -> None:
        self.kind, self.url = kind, url
        self.side_url = url  # where a second ground station connects (set by the fixture)
        super().__init__(wait_for(lambda: _connect(url, source_system), 60.0, url))
        self.msgs: dict[str, list[tuple[float, Any]]] = defaultdict(list)
        self.lock = threading.Lock()
        self.stick: tuple[str, int] | None = None  # ("manual", z) or ("rc", pwm) at 5 Hz
        self.start(self._read, self._send)

    def _read(self) -> None:
        for m in self.received():
            with self.lock:
                self.msgs[m.get_type()].append((time.monotonic(), m))

    def _send(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb:
                self.send("heartbeat", 6, 8, 0, 0, 4)
                next_hb = time.monotonic() + 1.0
            stick = self.stick  # once: the test may clear it meanwhile
            if stick is not None:
                how, value = stick
                if how == "manual":
                    self.send("manual_control", 1, 0, 0, value, 0, 0)
                else:
                    chans = [UINT16_MAX] * 8
                    chans[2] = value
                    self.send("rc_channels_override", 1, 1, *chans)
            self._stop.wait(0.2)

    # -- asking ----------------------------------------------------------------------------
    def command(self, cmd: int, *params: float, timeout: float = 10.0) -> int:
        """COMMAND_LONG to the autopilot and its ACK result (asked again each second)."""
        return command_acked(lambda c, p: self.send("command_long", 1, 1, c, 0, *p),
                             lambda t0: self.since("COMMAND_ACK", t0), cmd, params, timeout,
                             self.kind.name)

    def interval(self, msg_id: int, hz: float) -> int:
        """SET_MESSAGE_INTERVAL; the ACK result."""
        return self.command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, round(1e6 / hz))

    def param(self, name: str, timeout: float = 10.0) -> float | None:
        """A parameter's value as PARAM_VALUE answers it, None when never answered."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            t0 = time.monotonic()
            self.send("param_request_read", 1, 1, name.encode(), -1)
            while time.monotonic() - t0 < 1.0:
                got = [m for m in self.since("PARAM_VALUE", t0) if m.param_id == name]
                if got:
                    return float(got[0].param_value)
                time.sleep(0.05)
        return None

    def arm(self) -> None:
        """MANUAL, neutral sticks, armed."""
        self.stick = ("manual", 500)
        self.send("set_mode", 1, 1, 19)
        self.arm_until(self.armed, 30.0, "armed")

    # -- reading ---------------------------------------------------------------------------
    def since(self, kind: str, t0: float = 0.0) -> list[Any]:
        """Messages of a type heard since monotonic time t0."""
        with self.lock:
            return [m for t, m in self.msgs.get(kind, []) if t >= t0]

    def stamped(self, kind: str, t0: float = 0.0) -> list[tuple[float, Any]]:
        """(time, message) of a type since t0."""
        with self.lock:
            return [(t, m) for t, m in self.msgs.get(kind, []) if t >= t0]

    def heartbeat(self) -> Any:
        """The autopilot's last HEARTBEAT (waited for)."""
        return wait_for(lambda: (self.since("HEARTBEAT") or [None])[-1], 15.0, "heartbeat")

    def armed(self) -> bool:
        """Its last heartbeat says armed."""
        hbs = self.since("HEARTBEAT")
        return bool(hbs) and bool(hbs[-1].base_mode & 128)

    def truth(self, t0: float = 0.0) -> list[float]:
        """True depths since t0."""
        return [z for _, z in self.truth_stamped(t0)]

    def truth_stamped(self, t0: float = 0.0) -> list[tuple[float, float]]:
        """(time, true depth) since t0."""
        if self.kind.truth == "SIM_STATE":
            return [(t, -float(m.alt)) for t, m in self.stamped("SIM_STATE", t0)]
        return [(t, float(m.value)) for t, m in self.stamped("NAMED_VALUE_FLOAT", t0)
                if m.name == "SIM_Z"]

    def thrust_u(self, t0: float = 0.0) -> list[float]:
        """The vertical thrusters' output as rpm % (positive down) from SERVO_OUTPUT_RAW."""
        k = self.kind
        return [k.servo_sign * (int(getattr(m, k.servo)) - 1500) / 4.0
                for m in self.since("SERVO_OUTPUT_RAW", t0)]


def _connect(url: str, source_system: int) -> Any:
    try:
        return mavutil.mavlink_connection(url, source_system=source_system,
                                          source_component=190, autoreconnect=False)
    except OSError:
        return None


def rate_hz(peer: Peer, kind: str, seconds: float) -> float:
    """Messages of `kind` per wall second, counted over `seconds` from now."""
    t0 = time.monotonic()
    time.sleep(seconds)  # a count over a window: the window is the measurement
    return len(peer.since(kind, t0)) / (time.monotonic() - t0)


def paired(a: list[tuple[float, float]], b: list[tuple[float, float]],
           within: float = 0.06) -> list[tuple[float, float]]:
    """(a, b) values heard within `within` s of each other: two streams compared at the
    same moment, so a moving vehicle does not look like an offset."""
    out = []
    for t, x in a:
        near = min(b, key=lambda tb: abs(tb[0] - t), default=None)
        if near is not None and abs(near[0] - t) <= within:
            out.append((x, near[1]))
    return out
