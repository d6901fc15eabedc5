"""A fleet of three in formation through a Zenoh router (issue #17), judged from the SITLs' truth.

Three `fathom sitl`, three `fathom run` (zenoh clients of one router: they never meet peer
to peer) and the router in this process. a1 leads in depth mode; a2 follows a1 one metre
deeper and a3 follows a2 one metre deeper again (a chain). The leader flies depth steps and
the followers keep their offsets; the leader's service is killed and its follower holds and
says so (a3 keeps its offset from a2, which holds still); the leader's service comes back,
engages and steps again, and they rejoin; a ground station's formation command (MAV_CMD_USER_2)
moves a2's offset and a3 keeps its own.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from runtime_harness import Gcs, Proc, sitl_command, start_service, start_sitl, wait_for

from protocol.mavlink.dialect import MAV_FRAME_LOCAL_NED
from service.demo.fleet import last_depth, open_router

FLEET = ("a1", "a2", "a3")
OFFSET = 1.0
CMD_SET_MODE, CMD_ARM, CMD_DEPTH, CMD_FORMATION = 176, 400, 186, 31011


@dataclass
class Vehicle:
    """One vehicle of the rig: its SITL, its service, its ground station."""

    name: str
    sitl: Proc
    ap_port: int
    truth: Path
    gcs: Gcs
    state: Path
    service: Proc | None = None


def depths(fleet: list[Vehicle]) -> list[float]:
    """The three true depths now."""
    out = [last_depth(v.truth) for v in fleet]
    assert all(math.isfinite(d) for d in out), out
    return out


def errors(fleet: list[Vehicle]) -> tuple[float, float]:
    """The true offset errors of a2 from a1 and of a3 from a2."""
    z = depths(fleet)
    return z[1] - z[0] - OFFSET, z[2] - z[1] - OFFSET


def run(v: Vehicle, router: str, leader: int, tmp: Path) -> Proc:
    """`fathom run` of one fleet member, a zenoh client of the router."""
    return start_service(
        tmp, v.ap_port, v.gcs.port, v.state, f"vehicle.name={v.name}",
        "telemetry.enabled=true", "telemetry.mode=client",
        f'telemetry.connect=["{router}"]', "formation.enabled=true",
        'formation.fleet=["a1","a2","a3"]', f"formation.leader={leader}",
        f"formation.offset_m={OFFSET}", name=f"run-{v.name}-{time.monotonic_ns()}")


@contextlib.contextmanager
def router() -> Iterator[str]:
    """The demo's zenoh router (loopback, a port the OS picks); its endpoint."""
    session, endpoint = open_router()
    try:
        yield endpoint
    finally:
        session.close()  # type: ignore[no-untyped-call]


def engage_in(v: Vehicle, mode: int) -> None:
    """Select `mode` and engage through the vehicle's ground station."""
    assert v.gcs.command(CMD_SET_MODE, 1, mode) == 0, v.gcs.texts()[-3:]
    v.gcs.engage(timeout=30)


def hold_offsets(fleet: list[Vehicle], seconds: float, tol: float) -> float:
    """The largest offset error seen over `seconds` (truth polled at 4 Hz); fails past tol."""
    worst, end = 0.0, time.monotonic() + seconds
    while time.monotonic() < end:
        worst = max(worst, *(abs(e) for e in errors(fleet)))
        assert worst < tol, (worst, depths(fleet))
        time.sleep(0.25)
    return worst


@pytest.mark.e2e
def test_a_fleet_of_three_keeps_formation_holds_when_the_leader_goes_and_rejoins(
        tmp_path: Path) -> None:
    fleet: list[Vehicle] = []
    with router() as endpoint, contextlib.ExitStack() as stack:
        for k, name in enumerate(FLEET):
            sitl, ap_port, truth = start_sitl(tmp_path, "--arm", "--depth", str(2.0 + k),
                                              "--failsafe-timeout", "0", name=f"sitl-{name}")
            stack.callback(sitl.stop)
            gcs = Gcs()
            stack.callback(gcs.close)
            v = Vehicle(name, sitl, ap_port, truth, gcs, tmp_path / f"state-{name}")
            fleet.append(v)
            v.service = run(v, endpoint, k, tmp_path)  # a1 no leader, a2 → a1, a3 → a2
            stack.callback(lambda v=v: v.service.stop() if v.service else None)
        a1, a2, a3 = fleet
        for v in fleet:
            wait_for(lambda v=v: v.gcs.heartbeat_191(), 60, what=f"{v.name}'s heartbeat")
        assert a1.gcs.command(CMD_DEPTH, 2.0, MAV_FRAME_LOCAL_NED) == 0
        engage_in(a1, 2)
        engage_in(a2, 4)
        engage_in(a3, 4)
        wait_for(lambda: any("following a1" in t for t in a2.gcs.texts()), 30,
                 what="a2 to follow a1")
        wait_for(lambda: max(abs(e) for e in errors(fleet)) < 0.1, 90, step=0.5,
                 what=f"the offsets to settle: {depths(fleet)}")

        # the leader's profile of depth steps: the offsets hold through it
        worst = 0.0
        for z in (3.0, 2.0, 3.5):
            assert a1.gcs.command(CMD_DEPTH, z, MAV_FRAME_LOCAL_NED) == 0
            worst = max(worst, hold_offsets(fleet, 22.0, tol=0.35))
        assert abs(depths(fleet)[0] - 3.5) < 0.1
        print(f"largest offset error through the steps: {worst:.3f} m")

        # the leader's service dies: a2 holds and says why; a3 keeps its offset from a2
        t_kill = time.monotonic()
        assert a1.service is not None
        a1.service.popen.kill()
        a1.service.stop()
        wait_for(lambda: any("formation hold: a1 stale" in t for t in a2.gcs.texts(t_kill)),
                 30, what="a2 to say it holds")
        z_hold = depths(fleet)[1]
        time.sleep(6.0)
        assert abs(depths(fleet)[1] - z_hold) < 0.1
        assert abs(errors(fleet)[1]) < 0.15

        # the leader comes back: engaged again and stepping, its followers rejoin
        t_back = time.monotonic()
        a1.service = run(a1, endpoint, 0, tmp_path)
        wait_for(lambda: a1.gcs.heartbeat_191(t_back), 60, what="a1's heartbeat again")
        assert sitl_command(a1.ap_port, CMD_ARM, 1) == 0
        assert a1.gcs.command(CMD_DEPTH, 2.5, MAV_FRAME_LOCAL_NED) == 0
        engage_in(a1, 2)
        wait_for(lambda: any("following a1" in t for t in a2.gcs.texts(t_back)), 30,
                 what="a2 to rejoin a1")
        wait_for(lambda: max(abs(e) for e in errors(fleet)) < 0.1, 120, step=0.5,
                 what=f"the offsets after the rejoin: {depths(fleet)}")
        assert abs(depths(fleet)[0] - 2.5) < 0.1

        # the ground station changes a2's offset (MAV_CMD_USER_2: keep the leader, 1.5 m)
        assert a2.gcs.command(CMD_FORMATION, 0, 1.5) == 0
        wait_for(lambda: abs(depths(fleet)[1] - depths(fleet)[0] - 1.5) < 0.1
                 and abs(errors(fleet)[1]) < 0.1, 90, step=0.5,
                 what=f"a2 1.5 m below a1, a3 still 1 m below a2: {depths(fleet)}")
