"""End-to-end: `fathom sitl` and `fathom run` as real processes on loopback (issue #4).

Engage over MAVLink, depth steps reached and held, kill -9 mid-hold → the SITL's own
failsafe goes neutral, restart → re-acquires without re-zeroing depth and without a thrust
jump; an autopilot reboot → the sensor rates are requested again.
"""

from __future__ import annotations

import itertools
import signal
import time
from pathlib import Path

import pytest
from conftest import free_port
from runtime_harness import (
    MAV_FRAME_LOCAL_NED,
    Gcs,
    Proc,
    sitl_command,
    start_service,
    start_sitl,
    ticks,
    truth,
    wait_for,
)

from config.load import load
from protocol.mavlink.dialect import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_PREFLIGHT_CALIBRATION,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_TEMPORARILY_REJECTED,
)
from protocol.recorder import read_tlog

pytestmark = pytest.mark.e2e

ARM_DISARM, SET_MODE = MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE
CHANGE_ALTITUDE, CALIBRATION = MAV_CMD_DO_CHANGE_ALTITUDE, MAV_CMD_PREFLIGHT_CALIBRATION
ACCEPTED, TEMPORARILY_REJECTED = MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED
HOLD_BAND_M = 0.05


def _held(truth_path: Path, target: float, hold_s: float = 3.0) -> bool:
    rows = truth(truth_path)
    if not rows:
        return False
    t_end = rows[-1]["t_s"]
    recent = [r for r in rows if r["t_s"] >= t_end - hold_s]
    return (t_end - rows[0]["t_s"] > hold_s
            and all(abs(r["depth_m"] - target) < HOLD_BAND_M for r in recent))


def _retry(gcs: Gcs, cmd: int, *params: float, timeout: float = 20.0) -> int:
    deadline = time.monotonic() + timeout
    while True:
        result = gcs.command(cmd, *params)
        if result != TEMPORARILY_REJECTED or time.monotonic() > deadline:
            return result
        time.sleep(0.3)


def _arm_and_engage(gcs: Gcs, port: int) -> None:
    assert sitl_command(port, ARM_DISARM, 1) == ACCEPTED
    gcs.engage()


def test_depth_steps_kill_restart_reacquire(tmp_path: Path) -> None:
    state = tmp_path / "state"
    sitl, port, truth_path = start_sitl(tmp_path, "--seed", "3")
    gcs = Gcs()
    procs: list[Proc] = [sitl]
    try:
        svc = start_service(tmp_path, port, gcs.port, state)
        procs.append(svc)
        hb = wait_for(gcs.heartbeat_191, 60, what="HEARTBEAT of component 191")
        assert hb.type == 18 and hb.autopilot == 8 and hb.system_status == 3  # STANDBY
        assert hb.custom_mode == 2  # depth-precise, the shipped default
        assert _retry(gcs, CALIBRATION, 0, 0, 1) == ACCEPTED  # zero depth at the surface
        assert gcs.command(SET_MODE, 1, 2) == ACCEPTED
        _arm_and_engage(gcs, port)
        t_engaged = time.monotonic()
        wait_for(lambda: (h := gcs.heartbeat_191(t_engaged)) and h.system_status == 4, 10,
                 what="ACTIVE heartbeat")

        assert gcs.command(CHANGE_ALTITUDE, 1.5, MAV_FRAME_LOCAL_NED) == ACCEPTED
        wait_for(lambda: _held(truth_path, 1.5), 60, step=0.5, what="1.5 m reached and held")
        assert gcs.command(CHANGE_ALTITUDE, -3.0, MAV_FRAME_GLOBAL_RELATIVE_ALT) == ACCEPTED
        wait_for(lambda: _held(truth_path, 3.0), 60, step=0.5, what="3.0 m reached and held")
        assert any("engaged precise" in t for t in gcs.texts())

        # kill -9 mid-hold: nothing releases the channel; the SITL's own failsafe must
        t_kill = truth(truth_path)[-1]["t_s"]
        svc.stop(signal.SIGKILL)
        wait_for(lambda: truth(truth_path)[-1]["t_s"] > t_kill + 4.0, 30, what="SITL time")
        after = [r for r in truth(truth_path) if r["t_s"] > t_kill + 1.5]
        assert after and all(r["rpm_pct"] == 0.0 for r in after)  # neutral
        assert "pilot-input failsafe" in sitl.text()
        z_at_restart = truth(truth_path)[-1]["depth_m"]
        assert z_at_restart > 1.5  # still submerged (it floats up slowly)

        # restart: the persisted surface calibration must hold (no re-zero at depth)
        rows_before = len(ticks(state))
        t_restart = time.monotonic()
        svc2 = start_service(tmp_path, port, gcs.port, state, name="run2")
        procs.append(svc2)
        wait_for(lambda: gcs.heartbeat_191(t_restart), 60, what="restarted service")
        first = wait_for(lambda: [r for r in ticks(state)[rows_before:] if r["depth_m"]], 30,
                         what="a depth sample after restart")[0]
        z_truth = truth(truth_path)[-1]["depth_m"]  # a moment later: it rises ~0.12 m/s
        assert abs(float(first["depth_m"]) - z_truth) < 0.5, (first["depth_m"], z_truth)

        _arm_and_engage(gcs, port)
        assert gcs.command(CHANGE_ALTITUDE, 3.0, MAV_FRAME_LOCAL_NED) == ACCEPTED
        wait_for(lambda: _held(truth_path, 3.0), 60, step=0.5, what="3.0 m re-acquired")
        engaged = [r for r in ticks(state)[rows_before:] if r["engaged"] == "1"]
        thrust = [float(r["thrust_n"]) for r in engaged[:30]]
        # Starts from the neutral the vehicle had; the only step allowed is the reference's
        # acceleration feed-forward as it brakes the drift: at most max_accel/γ (≈ 4 N).
        s = load()
        bound = s.reference.max_accel_mps2 / s.vehicle.model.gamma + 1.0
        assert abs(thrust[0]) < bound, thrust[:5]
        assert max(abs(b - a) for a, b in itertools.pairwise(thrust)) < bound, thrust

        assert svc2.stop() == 0  # SIGTERM: clean exit, thrusters released
        assert "thrusters released" in " ".join(gcs.texts(t_restart))
    finally:
        for p in reversed(procs):
            p.stop(signal.SIGKILL)
        gcs.close()


def test_autopilot_reboot_rates_requested_again(tmp_path: Path) -> None:
    state = tmp_path / "state"
    gcs = Gcs()
    procs: list[Proc] = []
    try:
        # The service first (its tcp: link retries), then the SITL with the reboot fault at
        # 8 s of its own time — by then the service is connected and has asked for rates.
        port = free_port()  # the service dials it before the SITL listens there: no port 0
        svc = start_service(tmp_path, port, gcs.port, state)
        procs.append(svc)
        wait_for(gcs.heartbeat_191, 60, what="the service up")
        sitl, _, _ = start_sitl(tmp_path, "--fault", "reboot@8+3", port=port)
        procs.append(sitl)
        wait_for(lambda: any(t.startswith("ready") for t in gcs.texts()), 60,
                 what="the service ready")
        assert "rebooting" not in sitl.text(), "service too slow: ready after the fault"
        wait_for(lambda: "booted" in sitl.text(), 60, step=0.1, what="the SITL reboot")
        t_boot = time.time()
        wait_for(lambda: any("autopilot" in t and "rates" in t for t in gcs.texts()), 30,
                 what="the reboot STATUSTEXT")

        def sensor_rate_after_boot() -> float:
            """Depth messages/s over ≥ 3 s recorded after the last rate request following the
            reboot; 0 while the recording does not hold that much yet."""
            records = [(t, f) for p in sorted((state / "recordings").glob("*.tlog"))
                       for t, f in read_tlog(p)]
            asked = [t for t, f in records if _is_rate_request(f) and t > t_boot - 1.0]
            if not asked:
                return 0.0
            press = [t for t, f in records if _msg_id(f) == 137 and t > max(asked) + 0.5]
            span = (max(press) - min(press)) if len(press) > 1 else 0.0
            return (len(press) - 1) / span if span >= 3.0 else 0.0

        rate = wait_for(sensor_rate_after_boot, 30, step=0.5,
                        what="a SET_MESSAGE_INTERVAL after the reboot, then 3 s of depth")
        assert rate > 7.0  # 10 Hz asked; ArduSub's default after boot is 2 Hz
        assert svc.stop() == 0
    finally:
        for p in reversed(procs):
            p.stop(signal.SIGKILL)
        gcs.close()


def _msg_id(frame: bytes) -> int:
    if frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5]


def _is_rate_request(frame: bytes) -> bool:
    """A COMMAND_LONG (76) carrying MAV_CMD_SET_MESSAGE_INTERVAL (511)."""
    if _msg_id(frame) != 76:
        return False
    import struct

    payload = frame[10:10 + frame[1]] + bytes(33)
    (command,) = struct.unpack_from("<H", payload, 28)
    return bool(command == 511)
