"""A real `fathom sitl` + `fathom run` pair on loopback, as the fault and fuzz tests use it.

The service starts first and retries its TCP link until the SITL listens, so a slow start on
a loaded machine never eats the timeline (SITL time 0 is when the SITL says it is ready; it
paces itself in real time). A pymavlink ground station sits on the service's GCS link
(heartbeats at 2 Hz until told to go silent) and a second client on the SITL's TCP endpoint
reads the truth it reports (NAMED_VALUE_FLOAT SIM_Z/SIM_W/SIM_U/SIM_H) and can play the third
party that disarms the autopilot or changes its mode.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from conftest import free_port, wait_for

from protocol.mavlink.dialect import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_FRAME_LOCAL_NED,
    MAV_STATE_ACTIVE,
    mavutil,
)
from protocol.mavlink.dialect import (  # re-exported to the e2e tests
    MAV_FRAME_GLOBAL_TERRAIN_ALT as MAV_FRAME_GLOBAL_TERRAIN_ALT,
)

ROOT = Path(__file__).resolve().parent.parent
FAULT_AT = 20.0  # SITL seconds: every rig is engaged and settled well before this
RUN_FOR = FAULT_AT + 14.0  # SITL seconds each rig lives
NEUTRAL_PCT = 0.5  # |rpm %| at or below this is neutral
START_DEADLINE_S = 90.0  # wall seconds for every process to come up on a loaded machine
RIGS_AT_ONCE = 6  # `run_all`: pairs alive at once (17 starting together on 2 cores missed
# any start budget: minutes of imports, then real-time pacing on starved cores)
START_CEILING_S = 600.0  # `run_all`: a rig not ready this long after its own start is broken


@dataclass
class Row:
    """One fault-table row as a rig: SITL options, service settings, scripted actions."""

    name: str
    sitl: list[str] = field(default_factory=list)
    service: dict[str, object] = field(default_factory=dict)
    depth0: float = 4.0
    target: tuple[int, float] = (MAV_FRAME_LOCAL_NED, 4.0)
    actions: list[tuple[float, str]] = field(default_factory=list)  # (SITL s, action)
    env: dict[str, str] = field(default_factory=dict)  # extra environment of the service
    rehearse: list[str] = field(default_factory=list)  # tests/rehearsal.py options (faults)


class Rig:
    """A SITL + service pair, a ground station on the service and a client on the SITL."""

    def __init__(self, row: Row, tmp: Path) -> None:
        self.row = row
        self.tmp = tmp / row.name
        self.tmp.mkdir(parents=True)
        self.port = free_port()  # the service dials it first, the SITL listens later
        self.gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                              source_component=190)
        self.gcs_port = int(self.gcs.port.getsockname()[1])
        self.sitl: subprocess.Popen[bytes] | None = None
        self.service: subprocess.Popen[bytes] | None = None
        self.observer: Any = None
        self.ready_wall: float | None = None  # wall time of SITL t = 0
        self.lock = threading.Lock()
        self.texts: list[tuple[float, int, str]] = []  # (SITL s, severity, text) from 191
        self.status: list[tuple[float, int, int]] = []  # (SITL s, system_status, mode)
        self.truth: dict[str, list[tuple[float, float]]] = {}
        self.acks: list[tuple[float, int, int]] = []
        self.engaged_at: float | None = None
        self.gcs_silent = False
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        self.errors: list[str] = []

    # -- processes -------------------------------------------------------------------------
    def start(self) -> None:
        """The service; it retries its TCP link until the SITL listens (`start_sitl`)."""
        r = self.row
        sets = {"mavlink.autopilot_url": f"tcp:127.0.0.1:{self.port}",
                "mavlink.gcs_url": f"udpout:127.0.0.1:{self.gcs_port}",
                "service.state_dir": str(self.tmp / "state"), "recorder.enabled": False,
                "telemetry.enabled": False, "safety.overrun_limit": 40, **r.service}
        args = [sys.executable, str(ROOT / "tests" / "rehearsal.py"), *r.rehearse, "run"] \
            if r.rehearse else [sys.executable, "-m", "service", "run"]
        for k, v in sets.items():
            args += ["--set", f"{k}={_toml(v)}"]
        env = dict(os.environ, **r.env)
        self.service = subprocess.Popen(args, cwd=ROOT, env=env,
                                        stdout=(self.tmp / "service.log").open("wb"),
                                        stderr=subprocess.STDOUT)

    def start_sitl(self) -> bool:
        """The SITL, once the service is up (so a slow start never eats the timeline)."""
        if self.sitl is not None:
            return True
        if "fathom run: autopilot" not in self.log("service"):
            return False
        r = self.row
        self.sitl = subprocess.Popen(
            [sys.executable, "-m", "service", "sitl", "--endpoint",
             f"tcpin:127.0.0.1:{self.port}", "--depth", str(r.depth0), "--arm",
             "--failsafe-timeout", "0", "--truth-hz", "10", *r.sitl],
            cwd=ROOT, stdout=(self.tmp / "sitl.log").open("wb"), stderr=subprocess.STDOUT)
        return True

    def poll_ready(self) -> bool:
        """Whether the SITL says it is ready (and note when)."""
        if self.start_sitl() and self.ready_wall is None and "ready on" in self.log("sitl"):
            self.ready_wall = time.monotonic()
            self.observer = mavutil.mavlink_connection(f"tcp:127.0.0.1:{self.port}",
                                                       source_system=250, source_component=1)
            for target in (self._read_gcs, self._read_observer, self._script):
                th = threading.Thread(target=self._guard(target), daemon=True)
                th.start()
                self.threads.append(th)
        for name, proc in (("sitl", self.sitl), ("service", self.service)):
            if proc is not None and proc.poll() is not None:
                raise AssertionError(f"{self.row.name}: {name} exited: {self.log(name)[-2000:]}")
        return self.ready_wall is not None

    def t(self) -> float:
        """SITL time now (real-time pacing: wall seconds since it was ready)."""
        return 0.0 if self.ready_wall is None else time.monotonic() - self.ready_wall

    def log(self, which: str) -> str:
        """A process's output so far."""
        p = self.tmp / f"{which}.log"
        return p.read_text(errors="replace") if p.exists() else ""

    def close(self) -> None:
        """Kill both processes and the reader threads."""
        self.stop.set()
        for proc in (self.service, self.sitl):
            if proc is None:
                continue
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGCONT)
            proc.terminate()
        for proc in (self.service, self.sitl):
            if proc is None:
                continue
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for th in self.threads:
            th.join(2)
        with self.lock:  # what the rig saw, for a post-mortem of a failed row
            (self.tmp / "seen.json").write_text(json.dumps(
                {"texts": self.texts, "status": self.status, "truth": self.truth,
                 "acks": self.acks, "engaged_at": self.engaged_at}))
        for conn in (self.gcs, self.observer):
            if conn is not None:
                with contextlib.suppress(Exception):
                    conn.close()

    # -- threads ---------------------------------------------------------------------------
    def _guard(self, fn: Callable[[], None]) -> Callable[[], None]:
        def run() -> None:
            try:
                fn()
            except Exception as exc:  # recorded and reported by the tests
                self.errors.append(f"{fn.__name__}: {exc!r}")
        return run

    def _read_gcs(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb and not self.gcs_silent:
                self.gcs.mav.heartbeat_send(6, 8, 0, 0, 4)  # GCS, MAV_AUTOPILOT_INVALID
                next_hb = now + 0.5
            m = self.gcs.recv_match(blocking=True, timeout=0.1)
            if m is None or m.get_srcComponent() != 191:
                continue
            kind, t = m.get_type(), self.t()
            with self.lock:
                if kind == "STATUSTEXT":
                    self.texts.append((t, int(m.severity), str(m.text)))
                elif kind == "HEARTBEAT":
                    self.status.append((t, int(m.system_status), int(m.custom_mode)))
                elif kind == "COMMAND_ACK":
                    self.acks.append((t, int(m.command), int(m.result)))
                    if m.command == MAV_CMD_COMPONENT_ARM_DISARM and m.result == 0 \
                            and self.engaged_at is None:
                        self.engaged_at = t

    def _read_observer(self) -> None:
        while not self.stop.is_set():
            m = self.observer.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.2)
            if m is None:
                continue
            with self.lock:
                self.truth.setdefault(str(m.name), []).append((self.t(), float(m.value)))

    def _command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.gcs.mav.command_long_send(1, 191, cmd, 0, *p)

    def _script(self) -> None:
        """Engage and command the row's target as soon as possible, then its actions."""
        while not self.stop.is_set() and self.engaged_at is None:
            if self.status and self.truth.get("SIM_Z"):
                self._command(MAV_CMD_COMPONENT_ARM_DISARM, 1)
            self.stop.wait(0.5)  # the ARM again until its ACK says engaged
        frame, value = self.row.target
        self._command(MAV_CMD_DO_CHANGE_ALTITUDE, value, frame)
        for at, action in sorted(self.row.actions):
            if self.stop.wait(max(at - self.t(), 0.0)):  # until the action's SITL time
                return
            self._act(action)

    def _act(self, action: str) -> None:
        name, _, arg = action.partition(":")
        if name == "target":
            self._command(MAV_CMD_DO_CHANGE_ALTITUDE, float(arg), MAV_FRAME_LOCAL_NED)
        elif name == "disarm":  # someone else disarms the autopilot
            self.observer.mav.command_long_send(1, 1, MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                0, 0, 0, 0, 0, 0, 0)
        elif name == "mode":  # someone else switches the autopilot's mode
            self.observer.mav.set_mode_send(1, 1, int(arg))
        elif name == "gcs_silent":
            self.gcs_silent = True
        elif name == "stall":  # the service's process stops: its loop cannot tick
            assert self.service is not None
            self.service.send_signal(signal.SIGSTOP)
            time.sleep(float(arg))
            self.service.send_signal(signal.SIGCONT)

    # -- what the tests read ---------------------------------------------------------------
    def series(self, name: str, t0: float = 0.0, t1: float = 1e9) -> list[tuple[float, float]]:
        """Truth samples of `name` with t0 ≤ t < t1."""
        with self.lock:
            return [(t, v) for t, v in self.truth.get(name, []) if t0 <= t < t1]

    def said(self, *words: str, after: float = 0.0) -> list[tuple[float, int, str]]:
        """STATUSTEXTs from the service after `after` containing every word."""
        with self.lock:
            return [x for x in self.texts if x[0] >= after and all(w in x[2] for w in words)]

    def first_said(self, *words: str, after: float = 0.0) -> float:
        """When the service first said a text with every word (fails when it never did)."""
        hits = self.said(*words, after=after)
        assert hits, (f"{self.row.name}: never said {words!r}; said "
                      f"{[x[2] for x in self.texts]}")
        return hits[0][0]

    def severity(self, *words: str) -> int:
        """MAV_SEVERITY of the first STATUSTEXT with every word (2 is critical)."""
        return next(s for (_, s, _) in self.said(*words))

    def settled_before_fault(self) -> float:
        """Mean rpm % of the 3 s before the fault, after checking the rig was engaged."""
        assert not self.errors, self.errors
        assert self.engaged_at is not None and self.engaged_at < FAULT_AT - 8.0, \
            f"{self.row.name}: engaged at {self.engaged_at} (service log: " \
            f"{self.log('service')[-1500:]})"
        u = [v for _, v in self.series("SIM_U", FAULT_AT - 3.0, FAULT_AT)]
        assert u, f"{self.row.name}: no truth before the fault"
        return sum(u) / len(u)

    def assert_no_kick(self, t0: float, t1: float, steady: float, band: float = 12.0) -> None:
        """Between t0 and t1 the thrusters stayed within `band` % of the steady command, or
        neutral: the fault never turned into a thrust command."""
        for t, u in self.series("SIM_U", t0, t1):
            assert abs(u - steady) <= band or abs(u) <= NEUTRAL_PCT, \
                f"{self.row.name}: rpm {u:.1f} % at t={t:.1f} (steady {steady:.1f})"

    def assert_neutral(self, t0: float, t1: float) -> None:
        """The thrusters were neutral on [t0, t1)."""
        u = self.series("SIM_U", t0, t1)
        assert u, f"{self.row.name}: no truth in [{t0:.1f}, {t1:.1f})"
        worst = max(abs(v) for _, v in u)
        assert worst <= NEUTRAL_PCT, f"{self.row.name}: rpm {worst:.1f} % after the failsafe"

    def fails_safe_without_a_kick(self, reason: str, within: float,
                                  band: float | None = 12.0) -> float:
        """Settled before the fault, then `assert_failsafe(reason, within)`; with a `band`,
        no kick (`assert_no_kick`) from the fault until the failsafe. Returns its time."""
        steady = self.settled_before_fault()
        t = self.assert_failsafe(reason, within)
        if band is not None:
            self.assert_no_kick(FAULT_AT, t, steady, band)
        return t

    def assert_failsafe(self, reason: str, within: float) -> float:
        """The service failed safe naming `reason` within `within` s of the fault, said so
        at critical severity, released (neutral) and stayed disengaged; returns when."""
        t = self.first_said("failsafe", reason, after=FAULT_AT - 0.5)
        assert t <= FAULT_AT + within, f"{self.row.name}: failsafe only at {t:.1f}"
        sev = self.severity("failsafe", reason)
        assert sev <= 2, f"{self.row.name}: failsafe said at severity {sev}"
        self.assert_neutral(t + 1.5, RUN_FOR)  # 0.5 s SITL input hold, one truth period
        with self.lock:
            later = [s for (tt, s, _) in self.status if tt > t + 1.5]
        assert later and MAV_STATE_ACTIVE not in later, \
            f"{self.row.name}: service active again after the failsafe"
        return t


def _toml(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)




def run_all(rigs: Mapping[str, Rig], until: float, at_once: int = RIGS_AT_ONCE) -> None:
    """Run every rig for `until` SITL seconds, at most `at_once` alive at a time, each closed
    once its timeline is done (what it saw stays readable). A rig's start is its own
    predicates — the service's autopilot line, then the SITL's "ready on" — not a budget
    shared with every other start; START_CEILING_S from its own start only catches a hang."""
    waiting, live = list(rigs.values()), list[Rig]()
    started: dict[str, float] = {}
    try:
        while waiting or live:
            while waiting and len(live) < at_once:
                rig = waiting.pop(0)
                rig.start()
                started[rig.row.name] = time.monotonic()
                live.append(rig)
            for rig in list(live):
                if rig.poll_ready():  # a process that died fails here
                    if rig.t() >= until:
                        rig.close()
                        live.remove(rig)
                elif time.monotonic() - started[rig.row.name] > START_CEILING_S:
                    raise AssertionError(f"{rig.row.name}: not ready {START_CEILING_S:g} s "
                                         f"after its start: {rig.log('service')[-1000:]}"
                                         f"{rig.log('sitl')[-1000:]}")
            time.sleep(0.2)  # (the predicates above are polled: nothing is asserted on time)
    finally:
        for rig in live:
            rig.close()


@contextlib.contextmanager
def running(rigs: Mapping[str, Rig], until: float) -> Iterator[None]:
    """Every rig started together and run for `until` SITL seconds; closed afterwards."""
    try:
        for rig in rigs.values():
            rig.start()
        wait_for(lambda: all(rig.poll_ready() for rig in rigs.values()), START_DEADLINE_S,
                 "every rig ready")

        def ran() -> bool:
            for rig in rigs.values():
                rig.poll_ready()  # a process that died fails here
            return min(rig.t() for rig in rigs.values()) >= until

        wait_for(ran, START_DEADLINE_S + until, f"every rig at {until:g} SITL s", step=0.2)
        yield
    finally:
        for rig in rigs.values():
            rig.close()
