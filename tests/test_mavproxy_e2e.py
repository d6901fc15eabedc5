"""docs/ground-station.md walked in MAVProxy 1.8.75 against `fathom sitl --arm` and `fathom run`
(issue #15), on a separate link (MAVProxy alone on Fathom's ground-station port) and on a link
shared with the autopilot (both behind one router port, `vehicle 1:191`). Every printed text
the doc's MAVProxy section shows is awaited here, and the conventions are counted, not timed:
FTP is NAKed at once (MAVProxy's ftp module prints no retry, says the open failed, and `param
fetch` falls back to the parameter protocol; whether that fetch or MAVProxy's own start-up
fetch tries FTP first is a race, so `param ftp` tries it once more with debug on), a refused
set retried three times is said once, MAVProxy's broadcast 410 poll is not answered by Fathom.
MAVProxy is not a project dependency: skipped without it."""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import free_port, wait_for
from mavlink_hub import Hub
from runtime_harness import Proc

from protocol.mavlink.params import PARAMS

pytestmark = [pytest.mark.e2e,
              pytest.mark.skipif(shutil.which("mavproxy.py") is None,
                                 reason="MAVProxy is not installed (not a project dependency)")]
WAYPOINTS = ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t38.7\t-9.1\t0\t1\n"
             "1\t0\t1\t19\t3\t0\t0\t0\t0\t0\t2.0\t1\n2\t0\t3\t19\t3\t0\t0\t0\t0\t0\t-3.0\t1\n"
             "3\t0\t10\t19\t2\t0\t0\t0\t0\t0\t4.0\t1\n")  # docs/ground-station.md's file
START_S = 90.0  # wall s for the processes to come up on a loaded machine


def _port(proc: Proc, prefix: str) -> int:
    m = wait_for(lambda: re.search(re.escape(prefix) + r"(\d+)", proc.text()), START_S,
                 f"'{prefix}' in {proc.log.name}")
    return int(m.group(1))


@pytest.fixture(params=["separate", "shared"])
def rig(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[str, str]]:
    """(link kind, MAVProxy --master) with `fathom sitl --arm` and `fathom run` up."""
    kind = str(request.param)
    sitl = Proc(["sitl", "--arm", "--endpoint", "udpin:127.0.0.1:0"], tmp_path / "sitl.log")
    run: Proc | None = None
    hub: Hub | None = None
    try:
        ap = _port(sitl, "ready on udpin:127.0.0.1:")
        if kind == "shared":  # ArduSub's telemetry and Fathom's gcs_url into one router
            hub = Hub(static=[("127.0.0.1", ap)]).__enter__()
            gcs_url, master = f"udpout:127.0.0.1:{hub.port}", f"udpout:127.0.0.1:{hub.port}"
        else:
            port = free_port("udp")
            gcs_url, master = f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}"
        run = Proc(["run", "--set", f"mavlink.autopilot_url=udpout:127.0.0.1:{ap}",
                    "--set", f"mavlink.gcs_url={gcs_url}",
                    "--set", f"service.state_dir={tmp_path / 'state'}",
                    "--set", "telemetry.enabled=false"], tmp_path / "run.log")
        (tmp_path / "profile.waypoints").write_text(WAYPOINTS)
        yield kind, master
    finally:
        if run is not None:
            run.stop()
        sitl.stop()
        if hub is not None:
            hub.__exit__()


def _said(out: str, text: str) -> int:
    return out.count(text)


def test_the_ground_station_doc_in_mavproxy(rig: tuple[str, str], tmp_path: Path) -> None:
    pexpect = pytest.importorskip("pexpect")
    kind, master = rig
    target = "--target-component=191" if kind == "separate" else ""
    mp: Any = pexpect.spawn(
        f"mavproxy.py --master={master} --target-system=1 {target} --no-state "
        "--default-modules=param,wp,cmdlong,ftp", cwd=str(tmp_path), encoding="utf-8",
        timeout=45)
    log = (tmp_path / "mavproxy.log").open("w", buffering=1)
    mp.logfile_read = log
    try:
        if kind == "shared":
            seen: set[int] = set()
            while len(seen) < 2:  # the autopilot and Fathom, in whichever order they come
                seen.add(mp.expect([r"Detected vehicle 1:1 ", "Detected vehicle 1:191"]))
            mp.sendline("vehicle 1:191")
            mp.expect(re.escape("Set vehicle 1:191 (link 1)"))
        else:
            mp.expect("Detected vehicle 1:191")
        mp.sendline("ftp set debug 1")
        mp.sendline("param fetch")
        # "(ftp)" when this fetch is MAVProxy's first FTP try; without it when MAVProxy's own
        # once-a-second start-up fetch met the NAK first (a loaded machine): both are right
        mp.expect([re.escape("Requested parameter list (ftp)"), r"Requested parameter list\r?\n"])
        mp.expect(r"Received (\d+) parameters")
        assert int(mp.match.group(1)) == len(PARAMS)  # the doc's table, every row
        mp.sendline("param ftp")  # FTP again, debug on, nothing else in flight: NAKed at once
        mp.expect("ftp open failed")
        mp.sendline("param set FTH_P_KP 0.42")
        mp.expect("FTH_P_KP = 0.42")
        mp.sendline("param set FTH_MAX_DEPTH 9000")
        mp.expect("FTH_MAX_DEPTH=9000 refused: 0.1..6000")
        mp.expect(re.escape("Failed to set FTH_MAX_DEPTH to 9000 (invalid returned value 20.0)"))
        mp.sendline("long PREFLIGHT_CALIBRATION 0 0 1")  # zero depth at the surface
        mp.expect(re.escape("surface 1013.2 hPa (command, was 1013.2)"))
        mp.expect("Got COMMAND_ACK: PREFLIGHT_CALIBRATION: ACCEPTED")
        mp.sendline("long DO_SET_MODE 1 1")  # depth-simple
        mp.expect("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED")
        mp.expect("mode simple")
        mp.sendline("long COMPONENT_ARM_DISARM 1")  # engage: the SITL is still armed
        mp.expect("Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        mp.expect("engaged simple")
        mp.sendline("wp load profile.waypoints")
        mp.expect("Sent all 4 waypoints")
        mp.expect("Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
        mp.expect(re.escape("profile of 3 items loaded (home at seq 0 ignored)"))
        mp.sendline("long MISSION_START 0 0")
        mp.expect("profile started")
        mp.expect("Got COMMAND_ACK: MISSION_START: ACCEPTED")
        mp.sendline("long DO_PAUSE_CONTINUE 0")
        mp.expect("profile paused")
        mp.expect("Got COMMAND_ACK: DO_PAUSE_CONTINUE: ACCEPTED")
        mp.sendline("long DO_PAUSE_CONTINUE 1")
        mp.expect("profile continued")
        mp.sendline("long DO_CHANGE_ALTITUDE 3 1")
        mp.expect("Got COMMAND_ACK: DO_CHANGE_ALTITUDE: ACCEPTED")
        mp.sendline("long DO_CHANGE_ALTITUDE 300 1")
        mp.expect(re.escape("depth 300.00 m outside [0, 20] m"))
        mp.expect("Got COMMAND_ACK: DO_CHANGE_ALTITUDE: DENIED")
        mp.sendline("long COMPONENT_ARM_DISARM 0")
        mp.expect("Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        mp.expect("disengaged: operator")
    finally:
        mp.terminate(force=True)
        log.close()
    out = (tmp_path / "mavproxy.log").read_text()
    assert "ftp open failed" in out  # the NAK arrived: MAVProxy's ftp module says so
    assert _said(out, "FTP: retry request") == 0 and "timed out" not in out
    assert _said(out, "FTH_MAX_DEPTH=9000 refused: 0.1..6000") == 1  # three tries, said once
    assert _said(out, "command 410 unsupported") == 0  # its broadcast poll is not ours
    assert _said(out, "outside [0, 20] m") == 1  # only the 300 m asked for: the pause is fine
    assert "Lost manual control" not in out and "Disarming motors" not in out
