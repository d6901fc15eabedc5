"""Signing holds on the autopilot link too (issue #12, item 2), end to end.

A real `fathom sitl` and `fathom run` with `[mavlink].signing_key_file`; a signed pymavlink
ground station on the service's GCS link; and two more clients on the SITL's TCP endpoint,
behind the autopilot's MAVLink routing (which, like ArduPilot's, passes frames for 191 on
with their signatures): a rogue one without the key and a friendly one with it. The rogue's
DO_CHANGE_ALTITUDE and PREFLIGHT_CALIBRATION must not be obeyed (target and surface file
unchanged, refusals counted in FTH_SIGDRP and told in a STATUSTEXT warning); the friend's
signed ones are obeyed and ACKed signed.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest
from runtime_harness import Gcs, start_service, start_sitl, wait_for

from protocol.mavlink.dialect import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_PREFLIGHT_CALIBRATION,
    MAV_FRAME_LOCAL_NED,
    mavutil,
)

pytestmark = pytest.mark.e2e

KEY = bytes(range(100, 132))


class Side:
    """A client on the SITL's endpoint; signs with `key` when given (and then reads only
    signed frames, so an ACK it gets proves the service signed it)."""

    def __init__(self, port: int, system: int, key: bytes | None) -> None:
        self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=system,
                                               source_component=190)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, link_id=7)
        self.system = system
        self.acks: list[tuple[int, int]] = []

    def drain(self) -> None:
        """Read what arrived (the SITL streams to every client), keeping our ACKs."""
        while True:
            try:
                m = self.conn.recv_match(blocking=False)
            except (OSError, ValueError):
                return
            if m is None:
                return
            if m.get_type() == "COMMAND_ACK" and m.get_srcComponent() == 191 and \
                    m.target_system == self.system:  # the SITL routes ACKs to every client
                self.acks.append((int(m.command), int(m.result)))

    def command(self, cmd: int, *params: float) -> None:
        """A COMMAND_LONG to component 191 of system 1."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 191, cmd, 0, *p)

    def acked(self, cmd: int) -> list[int]:
        """The results of the ACKs for `cmd` received so far."""
        self.drain()
        return [r for c, r in self.acks if c == cmd]


def _values(gcs: Gcs, name: str, since: float = 0.0) -> list[float]:
    return [float(m.value) for m in gcs.got("NAMED_VALUE_FLOAT", since) if m.name == name]


def _dropped(gcs: Gcs) -> float:
    v = _values(gcs, "FTH_SIGDRP")
    return v[-1] if v else 0.0


def _until(pred: Any, sides: list[Side], timeout: float, what: str) -> Any:
    def check() -> Any:
        for s in sides:
            s.drain()
        return pred()
    return wait_for(check, timeout, what=what)


def test_commands_through_the_autopilot_link_need_a_signature(tmp_path: Path) -> None:
    key = tmp_path / "fathom.key"
    key.write_text(KEY.hex() + "\n")
    key.chmod(0o600)
    state = tmp_path / "state"
    surface = state / "surface.json"
    sitl, port, _ = start_sitl(tmp_path, "--depth", "10", "--arm", "--failsafe-timeout", "0")
    gcs = Gcs()
    gcs.conn.setup_signing(KEY, sign_outgoing=True, link_id=3)
    svc = start_service(tmp_path, port, gcs.port, state, f"mavlink.signing_key_file={key}",
                        "recorder.enabled=false")
    rogue = Side(port, 250, None)
    friend = Side(port, 254, KEY)
    sides = [rogue, friend]
    try:
        _until(lambda: gcs.heartbeat_191() is not None and _values(gcs, "FTH_Z"), sides, 60,
               "the service's heartbeat and depth")
        gcs.engage()
        assert gcs.command(MAV_CMD_DO_CHANGE_ALTITUDE, 10.0, MAV_FRAME_LOCAL_NED) == 0

        # the rogue's DO_CHANGE_ALTITUDE 12 m: refused (counted), not obeyed, never ACKed
        def settled() -> bool:
            r = _values(gcs, "FTH_R")
            return len(r) >= 4 and all(abs(x - 10.0) < 0.2 for x in r[-4:])
        _until(settled, sides, 30, "the reference at 10 m")
        before, t_settled = _dropped(gcs), time.monotonic()

        def verdict() -> str | None:
            rogue.command(MAV_CMD_DO_CHANGE_ALTITUDE, 12.0, MAV_FRAME_LOCAL_NED)
            time.sleep(0.3)
            if rogue.acked(MAV_CMD_DO_CHANGE_ALTITUDE) or \
                    max(_values(gcs, "FTH_R", t_settled), default=10.0) > 10.5:
                return "obeyed"
            return "refused" if _dropped(gcs) > before else None
        assert _until(verdict, sides, 20, "the rogue's command served or refused") == \
            "refused", "an unsigned DO_CHANGE_ALTITUDE through the autopilot was obeyed"
        t_refused = time.monotonic()
        _until(lambda: len(_values(gcs, "FTH_R", t_refused)) >= 6, sides, 20,
               "reference samples after the refusal")
        assert max(_values(gcs, "FTH_R", t_refused)) < 10.3
        assert not rogue.acked(MAV_CMD_DO_CHANGE_ALTITUDE)
        warned = [m for m in gcs.got("STATUSTEXT") if "signing: refused" in m.text]
        assert warned and warned[0].severity == 4, gcs.texts()

        # the friend's signed one is obeyed and ACKed (signed: the friend reads only those)
        def friend_acked_186() -> list[int]:
            if not friend.acked(MAV_CMD_DO_CHANGE_ALTITUDE):
                friend.command(MAV_CMD_DO_CHANGE_ALTITUDE, 12.0, MAV_FRAME_LOCAL_NED)
                time.sleep(0.5)
            return friend.acked(MAV_CMD_DO_CHANGE_ALTITUDE)
        assert _until(friend_acked_186, sides, 20, "the signed command's ACK")[0] == 0
        _until(lambda: max(_values(gcs, "FTH_R")) > 11.5, sides, 30, "the reference to 12 m")

        # disengaged at 12 m: the rogue's PREFLIGHT_CALIBRATION must not re-zero the surface
        assert gcs.command(MAV_CMD_COMPONENT_ARM_DISARM, 0) == 0
        assert not surface.exists()
        before = _dropped(gcs)

        def calibration_verdict() -> str | None:
            rogue.command(MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 1)
            time.sleep(0.3)
            if surface.exists() or rogue.acked(MAV_CMD_PREFLIGHT_CALIBRATION):
                return "obeyed"
            return "refused" if _dropped(gcs) > before else None
        assert _until(calibration_verdict, sides, 20, "the rogue's calibration") == \
            "refused", "an unsigned PREFLIGHT_CALIBRATION through the autopilot was obeyed"
        assert not surface.exists()

        # the friend's signed calibration is served — and, 12 m down, refused on its merits:
        # ~2220 hPa is no surface pressure (500..1200 hPa), so nothing is persisted either
        def friend_acked_241() -> list[int]:
            if not friend.acked(MAV_CMD_PREFLIGHT_CALIBRATION):
                friend.command(MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 1)
                time.sleep(0.5)
            return friend.acked(MAV_CMD_PREFLIGHT_CALIBRATION)
        assert _until(friend_acked_241, sides, 20, "the signed calibration's ACK")[0] == 1
        assert not surface.exists()
    finally:
        for s in sides:
            s.conn.close()
        gcs.close()
        svc.stop()
        sitl.stop()
