"""The runtime in-process, links replaced by recorders: the closed loop over the real message
mapping, sink and core, with bad depth (NaN, +50 m spike, silence) and a failing task."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from config.load import load, with_overrides
from config.types import Reason
from protocol.mavlink.frames import LinkStats, new_mavlink
from protocol.mavlink.messages import depth_to_pressure
from protocol.mavlink.sinks import rpm_from_rc_override
from service.runtime.app import Runtime

SURFACE = 1013.25


@dataclass
class FakeLink:
    """What the runtime uses of a `Link`: an encoder, send/send_as, counters."""

    mav: Any = field(default_factory=lambda: new_mavlink(1, 191))
    sent: list[tuple[Any, int, int]] = field(default_factory=list)
    connected: bool = True
    stats: LinkStats = field(default_factory=LinkStats)
    on_sent: Any = None

    def send(self, msg: Any) -> None:
        msg.pack(self.mav)
        self.sent.append((msg, 1, 191))

    def send_as(self, msg: Any, source_system: int, source_component: int) -> None:
        self.sent.append((msg, source_system, source_component))

    def of(self, kind: str) -> list[Any]:
        return [m for m, _, _ in self.sent if m.get_type() == kind]


class Loop:
    """Runtime + heave plant, stepped in simulated time at the tick rate."""

    def __init__(self, tmp: Path) -> None:
        settings = with_overrides(load(), {"service.state_dir": str(tmp),
                                           "telemetry.enabled": False,
                                           "recorder.enabled": False})
        self.rt = Runtime(settings)
        self.t = 100.0
        self.rt.now = lambda: self.t  # type: ignore[method-assign]
        self.ap = FakeLink()
        self.gcs = FakeLink()
        self.rt.autopilot, self.rt.gcs = self.ap, self.gcs  # type: ignore[assignment]
        self.apmav = new_mavlink(1, 1)
        self.model = settings.vehicle.model
        self.curve = settings.vehicle.thrusters
        self.z, self.w, self.u = 0.0, 0.0, 0.0
        self.armed = True
        self.depth_fault: Any = None  # None, "nan", "silent", or an offset in m
        self.log: list[tuple[float, float | None]] = []  # (t, command rpm or None)
        self.rt.calibration.set(SURFACE, "test")

    def _feed(self, msg: Any) -> None:
        msg.pack(self.apmav)
        self.rt.dispatch.on_autopilot(msg)

    def step(self) -> None:
        """One 0.1 s tick: plant, sensor messages, tick, read back the sink."""
        dt = 0.1
        for _ in range(10):
            thrust = self.curve.thrust(self.u)
            self.w += self.model.acceleration(self.w, thrust) * dt / 10
            self.z = max(self.z + self.w * dt / 10, 0.0)
        self.t += dt
        boot = int(self.t * 1000)
        if round(self.t * 10) % 10 == 0:
            self._feed(self.apmav.heartbeat_encode(12, 3, 81 | (128 if self.armed else 0),
                                                   19, 4))
        self._feed(self.apmav.attitude_encode(boot, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        if self.depth_fault != "silent":
            z = self.z if not isinstance(self.depth_fault, float) else self.z + \
                self.depth_fault
            press = math.nan if self.depth_fault == "nan" else depth_to_pressure(
                z, SURFACE, 1025.0, 9.80665)
            self._feed(self.apmav.scaled_pressure2_encode(boot, press, 0.0, 1500))
        before = len(self.ap.sent)
        self.rt.tick_once(self.t, 0.0)
        cmd = None
        for msg, _, _ in self.ap.sent[before:]:
            if msg.get_type() == "RC_CHANNELS_OVERRIDE":
                u = rpm_from_rc_override(msg, 3, 1500, 400)
                if msg.chan3_raw == 0:
                    cmd = None
                    self.u = 0.0
                elif u is not None:
                    cmd = self.u = u
        self.log.append((self.t, cmd))

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds * 10)):
            self.step()

    def texts(self) -> list[str]:
        return [m.text for m in self.gcs.of("STATUSTEXT")]

    def commands_since(self, t0: float) -> list[float]:
        return [u for t, u in self.log if t > t0 and u is not None]


def holding(tmp: Path, seconds: float) -> Loop:
    """A loop engaged on a 2 m target `seconds` ago."""
    loop = Loop(tmp)
    loop.run(2.0)
    assert loop.rt.port.engage() is None
    assert loop.rt.port.set_target("depth", 2.0) is None
    loop.run(seconds)
    return loop


@pytest.fixture()
def held(tmp_path: Path) -> Loop:
    """A loop engaged and holding 2 m."""
    loop = holding(tmp_path, 40.0)
    assert abs(loop.z - 2.0) < 0.05
    return loop


def test_closed_loop_holds_depth_and_streams_every_tick(held: Loop) -> None:
    recent = held.log[-50:]
    assert all(u is not None for _, u in recent)  # a command every tick while active
    hb = held.rt.heartbeat()
    assert (hb.type, hb.autopilot, hb.system_status, hb.custom_mode) == (18, 8, 4, 2)
    overrides = held.ap.of("RC_CHANNELS_OVERRIDE")
    assert overrides[-1].chan1_raw == 65535 and overrides[-1].chan3_raw != 0
    assert all(sys == 255 and comp == 190 for m, sys, comp in held.ap.sent
               if m.get_type() == "RC_CHANNELS_OVERRIDE")  # as the GCS, as ArduSub wants


def test_nan_depth_is_gated_and_commands_stay_bounded(held: Loop) -> None:
    u0 = held.log[-1][1]
    assert u0 is not None
    t0 = held.t
    held.depth_fault = "nan"
    held.run(0.5)  # shorter than the depth timeout: the observer predicts through it
    held.depth_fault = None
    held.run(5.0)
    us = held.commands_since(t0)
    assert len(us) == 55 and max(abs(u - u0) for u in us) < 3.0
    assert held.rt.core.engaged and abs(held.z - 2.0) < 0.05
    assert held.rt.inputs.stats.depth_invalid == 5


def test_plus_50m_spike_is_gated_and_commands_stay_bounded(held: Loop) -> None:
    u0 = held.log[-1][1]
    assert u0 is not None
    t0 = held.t
    held.depth_fault = 50.0
    held.run(0.3)  # three spiked samples
    held.depth_fault = None
    held.run(5.0)
    us = held.commands_since(t0)
    assert len(us) == 53 and max(abs(u - u0) for u in us) < 3.0
    assert held.rt.core.engaged and abs(held.z - 2.0) < 0.05
    assert held.rt.core.state.observer.depth.primary.rejected >= 3


def test_depth_silence_releases_and_does_not_reengage(held: Loop) -> None:
    u0 = held.log[-1][1]
    assert u0 is not None
    t0 = held.t
    held.depth_fault = "silent"
    held.run(3.0)
    timeout = held.rt.settings.safety.depth_timeout_s
    late = [u for t, u in held.log if t > t0 + timeout + 0.15 and u is not None]
    assert late == []  # nothing after the depth went stale
    assert max(abs(u - u0) for u in held.commands_since(t0)) < 3.0  # predicted until then
    releases = [m for m in held.ap.of("RC_CHANNELS_OVERRIDE") if m.chan3_raw == 0]
    assert releases  # the channel handed back
    assert any("failsafe" in t and "depth_stale" in t for t in held.texts())
    held.depth_fault = None
    held.run(3.0)  # depth is back: still disengaged until the operator engages
    assert not held.rt.core.engaged
    assert [u for t, u in held.log if t > t0 + timeout + 0.15 and u is not None] == []
    assert held.rt.heartbeat().system_status == 5  # CRITICAL: failsafe latched


def test_disarm_under_us_releases(held: Loop) -> None:
    held.armed = False
    held.run(1.5)
    assert not held.rt.core.engaged and held.log[-1][1] is None
    assert any("autopilot_disarmed" in t for t in held.texts())


def test_a_failing_tick_hook_is_a_failsafe_until_acknowledged(held: Loop) -> None:
    calls = []

    def broken(now: float, out: object) -> None:
        calls.append(now)
        raise RuntimeError("boom")

    held.rt.add_tick_hook("broken", broken)
    held.run(0.2)
    refusal = held.rt.port.engage()  # it raised in the latest tick: the cause persists
    assert refusal is not None and refusal.kind == "temporarily_rejected"
    assert "broken still failing" in refusal.text
    held.rt.tick_hooks.pop()
    held.run(1.0)
    assert held.rt.supervisor.faults & Reason.TASK_FAILED
    assert not held.rt.core.engaged
    assert held.log[-1][1] is None  # released
    assert any(t.startswith("FAILSAFE task broken failed") for t in held.texts())
    assert held.rt.port.disengage("operator") is None
    assert held.rt.supervisor.faults & Reason.TASK_FAILED  # disengage acknowledges nothing
    assert held.rt.heartbeat().system_status == 5  # CRITICAL until acknowledged
    assert held.rt.port.engage() is None  # the one acknowledgement: the cause is gone
    assert not held.rt.supervisor.faults
    assert any(t.startswith("fault acknowledged: broken") for t in held.texts())
    held.run(1.0)
    assert held.log[-1][1] is not None


def test_a_failed_task_is_acknowledged_by_engage_once_it_restarted(tmp_path: Path) -> None:
    import asyncio

    from service.runtime import supervisor

    loop = Loop(tmp_path)
    loop.run(2.0)
    assert loop.rt.port.set_mode(2) is None
    runs: list[int] = []

    async def flaky() -> None:
        runs.append(len(runs))
        if len(runs) == 1:
            raise RuntimeError("first run fails")
        await asyncio.Event().wait()

    async def scenario() -> list[str]:
        loop.rt.spawn("flaky", flaky)
        await asyncio.sleep(0)  # the task runs and raises
        await asyncio.sleep(0)
        assert loop.rt.supervisor.faults & Reason.TASK_FAILED
        refusal = loop.rt.port.engage()  # not restarted yet: the cause persists
        assert refusal is not None and "flaky still failing" in refusal.text
        async def restarted() -> None:
            while len(runs) < 2:
                await asyncio.sleep(0.01)

        await asyncio.wait_for(restarted(), supervisor.TASK_RESTART_S + 5.0)
        still = loop.rt.supervisor.persisting()
        await loop.rt.supervisor.stop()
        return still

    assert asyncio.run(scenario()) == [] and runs == [0, 1]  # restarted and running
    loop.run(0.2)
    assert loop.rt.supervisor.faults & Reason.TASK_FAILED and not loop.rt.core.engaged
    assert loop.rt.port.engage() is None  # the same gesture acknowledges and engages
    assert not loop.rt.supervisor.faults and loop.rt.core.engaged


def test_refusals_map_to_ack_kinds(tmp_path: Path) -> None:
    loop = Loop(tmp_path)
    port = loop.rt.port
    deep = port.set_target("depth", 500.0)
    assert deep is not None and deep.kind == "denied"
    assert port.set_mode(7) is not None and port.set_mode(7).kind == "denied"  # type: ignore
    early = port.engage()  # no depth yet
    assert early is not None and early.kind == "temporarily_rejected"


def test_sighup_reload_keeps_command_line_overrides(tmp_path: Path) -> None:
    import asyncio

    config = tmp_path / "fathom.toml"
    config.write_text("[controllers.precise]\nkp = 0.3\n")
    overrides = {"service.state_dir": str(tmp_path), "telemetry.enabled": False,
                 "recorder.enabled": False, "safety.max_depth_m": 12.0}
    rt = Runtime(with_overrides(load(config), overrides), str(config), overrides)
    rt.gcs = FakeLink()  # type: ignore[assignment]
    config.write_text("[controllers.precise]\nkp = 0.4\n[safety]\nmax_depth_m = 15.0\n")
    asyncio.run(rt.reload())
    assert rt.core.settings.controllers.precise.kp == 0.4  # the file's change applied
    assert rt.core.settings.safety.max_depth_m == 12.0  # --set still wins
    assert any(m.text.startswith("reloaded:") for m in rt.gcs.of("STATUSTEXT"))


def test_commands_on_either_link_and_plugged_handlers(tmp_path: Path) -> None:
    loop = Loop(tmp_path)
    gcs_mav = new_mavlink(255, 190)

    def from_gcs(msg: Any) -> Any:
        msg.pack(gcs_mav)
        return msg

    # a ground station behind the autopilot's router: the ACK goes back on that link
    loop.rt.dispatch.on_autopilot(from_gcs(gcs_mav.command_long_encode(1, 191, 176, 0, 1, 1, 0,
                                                                        0, 0, 0, 0)))
    [ack] = loop.ap.of("COMMAND_ACK")
    assert ack.command == 176 and ack.result == 0 and int(loop.rt.core.mode) == 1
    seen: list[str] = []

    def param_set(msg: Any, now: float) -> bool:
        seen.append(msg.get_type())
        return True

    def broken(msg: Any, now: float) -> bool:
        raise ValueError("bug in a microservice")

    loop.rt.on_message("PARAM_SET", param_set)
    loop.rt.on_message("PARAM_REQUEST_LIST", broken)
    loop.rt.dispatch.on_gcs(from_gcs(gcs_mav.param_set_encode(1, 191, b"FTH_X", 1.0, 9)))
    loop.rt.dispatch.on_gcs(from_gcs(gcs_mav.param_request_list_encode(1, 191)))
    assert seen == ["PARAM_SET"]
    assert loop.rt.dispatch.handler_errors == 1  # counted,
    assert not loop.rt.supervisor.faults  # no failsafe
    assert loop.rt.dispatch.gcs_last_heard is None  # only a GCS heartbeat says it is there
    loop.rt.dispatch.on_gcs(from_gcs(gcs_mav.heartbeat_encode(6, 8, 0, 0, 4)))
    assert loop.rt.dispatch.gcs_last_heard == loop.t


def test_engage_while_the_ground_station_is_lost_is_refused(tmp_path: Path) -> None:
    loop = Loop(tmp_path)
    gcs_mav = new_mavlink(255, 190)
    hb = gcs_mav.heartbeat_encode(6, 8, 0, 0, 4)
    hb.pack(gcs_mav)
    loop.rt.dispatch.on_gcs(hb)  # heard once, then silent
    loop.run(loop.rt.settings.safety.gcs_timeout_s + 2.0)
    assert loop.rt.port.set_mode(2) is None
    refusal = loop.rt.port.engage()  # the tick's faults: GCS_LOST (issue #13, the engage bug)
    assert refusal is not None and "gcs_lost" in refusal.text
    assert not loop.rt.core.engaged
    hb = gcs_mav.heartbeat_encode(6, 8, 0, 0, 4)
    hb.pack(gcs_mav)
    loop.rt.dispatch.on_gcs(hb)  # the ground station is back
    assert loop.rt.port.engage() is None
