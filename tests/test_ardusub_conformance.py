"""Conformance of `fathom sitl` to the real ArduSub (issue #16, item 8): the same wire checks
(tests/conformance.py) against both — heartbeat and modes, default streams and
SET_MESSAGE_INTERVAL, what the depth messages carry and when (VFR_HUD's boot zero), the
pressure-to-depth conversion, arming and the pilot-input failsafe, RC override and
MANUAL_CONTROL semantics from system 255 only, SERVO_OUTPUT_RAW. Where the two differ by
design the difference is one field of `Kind` here and one row of docs/sitl.md.

The ArduSub half is skipped with the reason without `FATHOM_ARDUSUB`; the `fathom sitl` half
always runs. Each vehicle is started once for the module, the tests run in dive order.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterator

import pytest
from ardusub_rig import ArduSub, launcher
from conformance import SERVO_ID, VFR_HUD_ID, Kind, Peer, paired, rate_hz
from conftest import RealTime, wait_for
from runtime_harness import Proc, start_sitl

pytestmark = pytest.mark.e2e

SITL = Kind("fathom sitl", truth="SIM_Z", servo="servo3_raw", servo_sign=-1,
            pa_per_m=1025.0 * 9.80665)
ARDUSUB = Kind("ardusub", truth="SIM_STATE", servo="servo5_raw", servo_sign=1,
               pa_per_m=9800.0)
BOOT_ZERO = {"fathom sitl": False, "ardusub": True}  # VFR_HUD 0 until the EKF origin
TRUE_PA_PER_M = {"fathom sitl": 1025.0 * 9.80665, "ardusub": 1024.0 * 9.80665}
FS_PILOT_TIMEOUT_S = 3.0  # both defaults
FAILSAFE_DISARMS = {"fathom sitl": True, "ardusub": False}  # ArduSub's SITL build: compiled out


@pytest.fixture(scope="module", params=["fathom sitl", "ardusub"])
def peer(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
         ) -> Iterator[Peer]:
    tmp = tmp_path_factory.mktemp(str(request.param).replace(" ", "-"))
    stop: list[ArduSub | Proc] = []
    if request.param == "ardusub":
        launcher()
        ardusub = ArduSub(tmp)
        stop.append(ardusub)
        p = Peer(ardusub.url(), ARDUSUB)
        p.side_url = f"tcp:127.0.0.1:{ardusub.watch_port}"  # SERIAL1
        p.interval(108, 10.0)  # SIM_STATE, the truth
    else:
        proc, port, _ = start_sitl(tmp, "--truth-hz", "10")
        stop.append(proc)
        p = Peer(f"tcp:127.0.0.1:{port}", SITL)
        p.side_url = p.url  # its TCP endpoint takes several clients
    try:
        yield p
    finally:
        p.close()
        for s in stop:
            s.stop()


def test_vfr_hud_boot_zero_until_the_ekf_origin(peer: Peer) -> None:
    wait_for(lambda: len(peer.since("VFR_HUD")) >= 5, 30.0, "VFR_HUD")
    first = [float(m.alt) for m in peer.since("VFR_HUD")[:5]]
    if BOOT_ZERO[peer.kind.name]:
        assert all(a == 0.0 for a in first), first  # the placeholder
        wait_for(lambda: peer.since("VFR_HUD")[-1].alt != 0.0, 90.0, "the EKF origin")
    else:
        assert any(a != 0.0 for a in first) or peer.truth()[-1:] == [0.0], first
    assert peer.truth(), "no truth"


def test_heartbeat_and_modes(peer: Peer) -> None:
    hb = peer.heartbeat()
    assert (hb.type, hb.autopilot, hb.custom_mode) == (12, 3, 19)
    assert hb.base_mode & 128 == 0 and hb.base_mode & 1  # disarmed, custom mode enabled
    since = time.monotonic()
    peer.send("set_mode", 1, 1, 2)  # ALT_HOLD
    wait_for(lambda: any(m.custom_mode == 2 for m in peer.since("HEARTBEAT", since)), 10.0,
             "ALT_HOLD")
    since = time.monotonic()
    peer.send("set_mode", 1, 1, 19)
    wait_for(lambda: any(m.custom_mode == 19 for m in peer.since("HEARTBEAT", since)), 10.0,
             "MANUAL")


def test_default_streams_and_set_message_interval(peer: Peer, realtime: RealTime) -> None:
    t0 = time.monotonic()
    needed = ("VFR_HUD", "ATTITUDE", "GLOBAL_POSITION_INT", "SCALED_PRESSURE2",
              "DISTANCE_SENSOR")
    wait_for(lambda: all(peer.since(k, t0) for k in needed), 10.0, f"default {needed}")
    assert peer.interval(SERVO_ID, 10.0) == 0  # (fathom sitl: off until asked; docs/sitl.md)
    wait_for(lambda: peer.since("SERVO_OUTPUT_RAW", time.monotonic() - 1.0), 5.0,
             "SERVO_OUTPUT_RAW")
    assert peer.interval(VFR_HUD_ID, 20.0) == 0
    hz = rate_hz(peer, "VFR_HUD", 3.0)
    realtime.check(hz >= 15.0, f"{peer.kind.name}: VFR_HUD at {hz:.1f} Hz after asking 20")
    assert hz > 12.0, hz  # clearly above the 10 Hz default, even loaded
    assert peer.interval(VFR_HUD_ID, 10.0) == 0


def test_rc_override_only_from_system_255_and_its_direction(peer: Peer) -> None:
    peer.arm()  # neutral MANUAL_CONTROL from 255 meanwhile
    intruder = Peer(peer.side_url, peer.kind, source_system=254)
    try:
        intruder.stick = ("rc", 1300)  # 50 % down, from a system ArduSub does not listen to
        t0 = time.monotonic()
        time.sleep(2.0)  # a window in which nothing may happen
        assert all(abs(u) <= 6.25 for u in peer.thrust_u(t0)), peer.thrust_u(t0)
    finally:
        intruder.close()
    peer.stick = ("rc", 1400)  # command PWM 1500 − 4u: u = 25 % down
    t0 = time.monotonic()
    wait_for(lambda: any(abs(u - 25.0) <= 2.0 for u in peer.thrust_u(t0)), 5.0,
             "25 % down on the vertical thrusters")
    wait_for(lambda: (peer.truth(t0)[-1:] or [0.0])[0] > 2.5, 30.0, "the dive")
    peer.stick = ("rc", 1500)
    wait_for(lambda: all(abs(u) <= 6.25 for u in peer.thrust_u(time.monotonic() - 0.6)),
             5.0, "neutral")


def test_depth_messages_and_the_pressure_conversion(peer: Peer) -> None:
    t0 = time.monotonic()
    time.sleep(4.0)  # a window to compare in (SCALED_PRESSURE2 is 0.1–0.3 m noisy on ArduSub)
    hud = [(t, -float(m.alt)) for t, m in peer.stamped("VFR_HUD", t0)]
    gpi = [(t, -m.relative_alt / 1000.0) for t, m in peer.stamped("GLOBAL_POSITION_INT", t0)]
    press = [(t, float(m.press_abs)) for t, m in peer.stamped("SCALED_PRESSURE2", t0)]
    truth = peer.truth_stamped(t0)
    assert statistics.fmean(z for _, z in truth) > 1.5, "not at depth: the check is void"
    pairs = paired(gpi, hud)  # ArduSub: two datums (its EKF's and the baro's), 3 % apart
    assert pairs and abs(statistics.fmean(a / b for a, b in pairs) - 1.0) <= 0.05, pairs[:5]
    # the autopilot's depth is the truth seen through its own pressure constant
    ratio = TRUE_PA_PER_M[peer.kind.name] / peer.kind.pa_per_m
    pairs = paired(truth, hud)
    assert abs(statistics.fmean(h - z * ratio for z, h in pairs)) <= 0.03, \
        (peer.kind.name, ratio, pairs[:5])
    # and its pressure is that depth at that constant (above its surface pressure)
    pairs = paired(press, hud, within=0.1)
    surface = statistics.fmean(p - h * peer.kind.pa_per_m / 100.0 for p, h in pairs)
    assert 1000.0 < surface < 1030.0, surface
    if peer.kind.name == "ardusub":
        assert peer.param("BARO_SPEC_GRAV") == 1.0


def test_manual_control_from_system_255_drives_the_thrusters(peer: Peer) -> None:
    peer.stick = ("manual", 700)  # above neutral: up in both
    t0 = time.monotonic()
    wait_for(lambda: any(u < -5.0 for u in peer.thrust_u(t0)), 5.0, "thrust up")
    wait_for(lambda: (peer.truth(t0)[-1:] or [9.0])[0] < 1.5, 30.0, "the climb")
    peer.stick = ("manual", 500)
    wait_for(lambda: all(abs(u) <= 6.25 for u in peer.thrust_u(time.monotonic() - 0.6)),
             5.0, "neutral")


def test_when_input_stops_the_thrusters_go_neutral_and_the_failsafe(peer: Peer) -> None:
    """The last input is held RC_OVERRIDE_TIME, then neutral, in both. ArduSub's SITL build
    compiles its pilot-input failsafe out (ArduSub/failsafe.cpp: `#if CONFIG_HAL_BOARD !=
    HAL_BOARD_SITL`), so there it stays armed; `fathom sitl` disarms after FS_PILOT_TIMEOUT
    as ArduSub does on a vehicle (docs/sitl.md)."""
    hold = peer.param("RC_OVERRIDE_TIME")
    assert hold is not None and 0.0 < hold <= 3.0, hold
    assert peer.armed()
    peer.stick = ("rc", 1450)  # 12.5 % down
    t0 = time.monotonic()
    wait_for(lambda: any(abs(u - 12.5) <= 2.0 for u in peer.thrust_u(t0)), 5.0, "12.5 % down")
    peer.stick = None
    lost = time.monotonic()
    neutral = wait_for(lambda: next((t for t, m in peer.stamped("SERVO_OUTPUT_RAW", lost)
                                     if abs(int(getattr(m, peer.kind.servo)) - 1500) <= 25),
                                    None), hold + 5.0, "neutral after the input hold")
    assert neutral is not None
    assert neutral - lost <= hold + 1.5, (neutral - lost, hold)
    time.sleep(FS_PILOT_TIMEOUT_S + 2.0)  # the failsafe's window, then what it did
    assert peer.armed() is not FAILSAFE_DISARMS[peer.kind.name], peer.kind.name
