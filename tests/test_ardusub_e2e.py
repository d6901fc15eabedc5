"""Fathom on the real ArduSub (issue #16, item 1): `fathom run` against ArduPilot's own ArduSub
SITL, judged from ArduSub's SIMSTATE truth — the boot-time depth placeholder refused with its
reason, streams and parameters, engage and depth steps, disengage, ArduSub's mode changed or
disarmed under Fathom (Fathom fails safe and says why), and Fathom killed (ArduSub's own
pilot-input failsafe disarms it). Skipped with the reason without `FATHOM_ARDUSUB`.

One ArduSub and one service for the module, in the order a dive goes: its boot takes ~20 s
(EKF origin), so each test starts from where the previous one left the vehicle. Real time
throughout (Fathom's tick is the wall clock).
"""

from __future__ import annotations

import signal
import statistics
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from ardusub_rig import (
    ALT_HOLD,
    DEAD_BAND_PWM,
    EKF_ORIGIN_S,
    MANUAL,
    NEUTRAL_PWM,
    ArduSub,
    Watch,
    launcher,
)
from conftest import wait_for
from runtime_harness import Gcs, Proc

from protocol.mavlink.dialect import (
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_FRAME_LOCAL_NED,
    MAV_STATE_ACTIVE,
)

pytestmark = pytest.mark.e2e
ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "config" / "ardusub-sitl.toml"
ARRIVE_S = 60.0  # wall s for a depth step to arrive on a loaded machine
HOLD_BAND_M = 0.15  # |true depth − target| while holding (the profile holds within ~2 cm)
RC_OVERRIDE_TIME_S = 3.0  # ArduSub's default: an override stands this long


@dataclass
class Dive:
    """One ArduSub, a ground station on SERIAL1 watching it, Fathom flying it."""

    ardusub: ArduSub
    watch: Watch
    service: Proc
    gcs: Gcs

    def command(self, cmd: int, *params: float) -> int:
        """A command to Fathom (191) and its ACK result."""
        return self.gcs.command(cmd, *params)

    def texts(self, since: float = 0.0) -> list[str]:
        """What Fathom said to the ground station."""
        return self.gcs.texts(since)

    def active(self) -> bool:
        """Fathom's heartbeat says engaged (MAV_STATE_ACTIVE)."""
        hb = self.gcs.heartbeat_191(time.monotonic() - 2.0)
        return hb is not None and hb.system_status == MAV_STATE_ACTIVE

    def engage_armed(self) -> None:
        """Arm ArduSub (neutral sticks meanwhile), engage Fathom, let go of the sticks."""
        self.watch.arm()
        self.gcs.engage(timeout=30.0)
        self.watch.stick = None
        wait_for(self.active, 10.0, "Fathom engaged")

    def assert_neutral_after(self, t0: float, within: float = 3.0) -> None:
        """Servos 5/6 reach neutral (within the ESC's dead band) within `within` s of t0
        and the reports after that stay there, for two seconds of reports."""
        def neutral(x: tuple[float, int, int]) -> bool:
            return all(abs(p - NEUTRAL_PWM) <= DEAD_BAND_PWM for p in x[1:])
        first = wait_for(lambda: next((x[0] for x in self.watch.servos(t0)
                                              if neutral(x)), None),
                                within, "servos 5/6 at neutral")
        assert first is not None
        wait_for(lambda: self.watch.servos(first + 2.0), 5.0, "two seconds of servo reports")
        after = self.watch.servos(first)
        assert all(neutral(x) for x in after), after

    def depth_to(self, target: float) -> None:
        """Command a depth target; wait until the truth has been within the hold band for 3 s."""
        assert self.command(MAV_CMD_DO_CHANGE_ALTITUDE, target, MAV_FRAME_LOCAL_NED) == 0

        def settled() -> bool:
            now = time.monotonic()
            recent = self.watch.depths(now - 3.0)
            return len(recent) > 10 and all(abs(z - target) <= HOLD_BAND_M for z in recent)
        wait_for(settled, ARRIVE_S, f"true depth held at {target} m")


def _service_args(ardusub: ArduSub, gcs: Gcs, state: Path) -> list[str]:
    """`fathom run` on the shipped ArduSub SITL profile (ArduSub's depth and water)."""
    sets = [f"mavlink.autopilot_url={ardusub.url()}",
            f"mavlink.gcs_url=udpout:127.0.0.1:{gcs.port}", f"service.state_dir={state}",
            "telemetry.enabled=false", "safety.overrun_limit=40"]
    if not PROFILE.exists():  # (before the profile: its two depth keys)
        sets += ['mavlink.depth_source="vfr_hud"', "mavlink.water_density=1024.0"]
    config = ["--config", str(PROFILE)] if PROFILE.exists() else []
    return ["run", *config, *[x for s in sets for x in ("--set", s)]]


@pytest.fixture(scope="module")
def dive(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Dive]:
    launcher()  # skip the module, saying why, without FATHOM_ARDUSUB
    tmp = tmp_path_factory.mktemp("ardusub")
    ardusub = ArduSub(tmp)
    gcs = Gcs()
    service = Proc(_service_args(ardusub, gcs, tmp / "state"), tmp / "service.log")
    d = Dive(ardusub, Watch(ardusub), service, gcs)  # SERIAL1 opens once Fathom is on SERIAL0
    try:
        yield d
    finally:
        d.watch.close()
        service.stop()
        gcs.close()
        ardusub.stop()


def test_before_the_ekf_origin_engage_is_refused_saying_why(dive: Dive) -> None:
    wait_for(lambda: any("no EKF origin" in t for t in dive.texts()), 60.0,
             "Fathom saying the boot zero is no depth")
    assert dive.command(400, 1) == 1  # TEMPORARILY_REJECTED
    wait_for(lambda: any("autopilot depth 0 until EKF origin" in t for t in dive.texts()),
             5.0, "the refusal's reason")
    wait_for(lambda: any("depth valid: EKF origin set" in t for t in dive.texts()),
             EKF_ORIGIN_S, "ArduSub's EKF origin")
    assert dive.watch.said("origin set"), "ArduSub never said its origin was set"
    wait_for(lambda: "ready: depth from VFR_HUD" in dive.service.text(), 10.0, "READY")
    assert "uncalibrated" not in dive.service.text()  # no surface pressure is in play


def test_streams_parameters_and_the_depth_conversion(dive: Dive) -> None:
    counts = dict(dive.watch.seen.counts)
    for kind in ("HEARTBEAT", "VFR_HUD", "SIM_STATE", "SERVO_OUTPUT_RAW", "RC_CHANNELS"):
        assert counts.get(kind, 0) > 0, counts
    wait_for(lambda: any("BARO_SPEC_GRAV 1" in t for t in dive.texts()), 30.0,
             "Fathom reading BARO_SPEC_GRAV")
    assert any("x0.976" in t for t in dive.texts()), dive.texts()
    wait_for(lambda: "FS_PILOT_INPUT" in dive.service.text(), 30.0, "the failsafe check")
    assert not any("FS_PILOT" in t for t in dive.texts()), "sub.parm's failsafe is fine"


def test_engage_and_depth_steps_held_by_the_truth(dive: Dive) -> None:
    dive.engage_armed()
    for target in (2.0, 3.0):
        dive.depth_to(target)
        t0 = time.monotonic()
        time.sleep(5.0)  # a hold to measure, not a wait for a condition
        held = dive.watch.depths(t0)
        assert held and max(abs(z - target) for z in held) <= HOLD_BAND_M, held
        assert abs(statistics.fmean(held) - target) <= 0.05, (target, statistics.fmean(held))
    assert dive.watch.armed() and dive.watch.mode() == MANUAL


def test_disengage_releases_the_vertical_thrusters(dive: Dive) -> None:
    assert dive.command(400, 0) == 0
    wait_for(lambda: not dive.active(), 5.0, "Fathom disengaged")
    dive.assert_neutral_after(time.monotonic())


def test_mode_changed_under_fathom_fails_safe_and_says_why(dive: Dive) -> None:
    dive.engage_armed()
    dive.depth_to(2.0)
    since = time.monotonic()
    dive.watch.set_mode(ALT_HOLD)
    wait_for(lambda: any("failsafe" in t and "autopilot_mode" in t
                         for t in dive.texts(since)), 5.0, "the mode failsafe")
    wait_for(lambda: not dive.active(), 5.0, "Fathom disengaged")
    assert dive.watch.mode() == ALT_HOLD
    time.sleep(3.0)  # ArduSub's own depth hold has the vehicle now
    assert all(abs(z - 2.0) < 0.5 for z in dive.watch.depths(since)), "the vehicle ran off"
    dive.watch.set_mode(MANUAL)


def test_disarmed_under_fathom_fails_safe_and_says_why(dive: Dive) -> None:
    dive.engage_armed()
    dive.depth_to(3.0)
    since = time.monotonic()
    dive.watch.disarm()
    wait_for(lambda: any("failsafe" in t and "disarmed" in t for t in dive.texts(since)),
             5.0, "the disarm failsafe")
    wait_for(lambda: not dive.active(), 5.0, "Fathom disengaged")
    wait_for(lambda: not dive.watch.armed(), 5.0, "ArduSub disarmed")
    dive.assert_neutral_after(time.monotonic())


@pytest.mark.parametrize(("stick", "said"), [(500, "held neutral by another GCS"),
                                             (750, "pilot throttle RC3")])
def test_another_ground_stations_stick_is_noticed_and_fathom_yields(
        dive: Dive, stick: int, said: str) -> None:
    """QGroundControl or Cockpit with a joystick: MANUAL_CONTROL from system 255, which
    ArduSub turns into an override of channel 3 over Fathom's."""
    dive.engage_armed()
    dive.depth_to(2.0)
    since = time.monotonic()
    dive.watch.stick = stick
    try:
        wait_for(lambda: any(said in t for t in dive.texts(since)), 8.0,
                 f"'{said}' (RC3 reports {[p for t, p in dive.watch.seen.throttle[-12:]]})")
        wait_for(lambda: not dive.active(), 5.0, "Fathom yielded (disengaged)")
    finally:
        dive.watch.stick = None
    assert not any("failsafe" in t for t in dive.texts(since)), dive.texts(since)


def test_ardusub_rebooted_under_fathom_fails_safe_and_does_not_reengage(dive: Dive) -> None:
    """ArduSub power-cycled (the launcher stopped and started on the same instance) while
    Fathom holds 2 m: Fathom fails safe (autopilot_disarmed: the new boot is disarmed;
    autopilot_lost when the link stays down past `autopilot_timeout_s`), reconnects on its
    own and says the autopilot rebooted, treats the new boot's VFR_HUD 0 as the placeholder
    (refuses to engage, saying why) and stays released when ArduSub is armed again, the
    thrusters neutral by the truth of the new boot."""
    wait_for(lambda: any("depth valid: EKF origin set" in t for t in dive.texts()),
             EKF_ORIGIN_S, "ArduSub's EKF origin")  # (also when this test runs alone)
    dive.engage_armed()
    dive.depth_to(2.0)
    since = time.monotonic()
    dive.watch.close()
    dive.ardusub.restart()
    failsafe = wait_for(lambda: [t for t in dive.texts(since) if "failsafe" in t], 15.0,
                        "a failsafe")
    assert any(x in t for t in failsafe for x in ("autopilot_lost", "autopilot_disarmed")), \
        (failsafe, dive.texts(since))
    wait_for(lambda: not dive.active(), 5.0, "Fathom released")
    wait_for(lambda: any("autopilot back" in t or "autopilot rebooted" in t
                         for t in dive.texts(since)), 60.0, "Fathom saying it rebooted")
    dive.watch = Watch(dive.ardusub)  # SERIAL1 of the new boot (opens after Fathom's link)
    wait_for(lambda: dive.watch.depths(since), 15.0, "the new boot's truth")
    assert all(z < 0.5 for z in dive.watch.depths(since)), "a new boot starts at the surface"
    wait_for(lambda: any("no EKF origin" in t for t in dive.texts(since)), 30.0,
             "Fathom saying the new boot's zero is no depth")
    dive.watch.arm()
    dive.watch.stick = None
    placeholder = dive.command(400, 1)
    wait_for(lambda: any("depth valid: EKF origin set" in t for t in dive.texts(since)),
             EKF_ORIGIN_S, "the new boot's EKF origin")
    if placeholder == 1:  # TEMPORARILY_REJECTED, with the reason
        assert any("cannot engage: autopilot depth 0" in t for t in dive.texts(since))
    else:  # the origin came before the engage: no placeholder to refuse
        assert placeholder == 0, placeholder
        assert dive.command(400, 0) == 0
    released = time.monotonic()
    time.sleep(3.0)  # Fathom left alone on an armed ArduSub: a span to watch, not a wait
    assert not dive.active(), "Fathom re-engaged on its own after the reboot"
    dive.assert_neutral_after(released)
    assert dive.watch.armed() and all(z < 0.5 for z in dive.watch.depths(released))


def test_fathom_killed_mid_dive_the_thrusters_go_neutral(dive: Dive) -> None:
    """SIGKILL mid-dive: nothing releases the channel, ArduSub's RC_OVERRIDE_TIME (3 s) ends
    the last override and the thrusters go neutral. On a vehicle its pilot-input failsafe
    also disarms after FS_PILOT_TIMEOUT; ArduSub's SITL build compiles that failsafe out
    (ArduSub/failsafe.cpp), so here it stays armed (docs/sitl.md)."""
    dive.engage_armed()
    assert dive.command(MAV_CMD_DO_CHANGE_ALTITUDE, 6.0, MAV_FRAME_LOCAL_NED) == 0
    wait_for(lambda: (dive.watch.depth() or 0.0) > 3.5, ARRIVE_S, "the dive under way")
    pushing = dive.watch.servos(time.monotonic() - 1.0)
    assert any(abs(a - NEUTRAL_PWM) > DEAD_BAND_PWM for _, a, _b in pushing), pushing
    killed = time.monotonic()
    dive.service.popen.send_signal(signal.SIGKILL)
    dive.service.popen.wait(10)
    dive.assert_neutral_after(killed, RC_OVERRIDE_TIME_S + 3.0)
    neutral = next(x[0] for x in dive.watch.servos(killed)
                   if all(abs(p - NEUTRAL_PWM) <= DEAD_BAND_PWM for p in x[1:]))
    assert neutral - killed <= RC_OVERRIDE_TIME_S + 1.0, neutral - killed  # 2 Hz reports
    assert dive.watch.armed() and dive.watch.said("Lost manual control") == []
