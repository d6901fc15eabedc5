"""`fathom gcs` as a real process against a stand-in component 191 (the real GCS
microservices on a real UDP link, no control core): parameters, profile files and
failed uploads, exit codes (a plain MAVSDK program's are in test_gcs_mavsdk_e2e.py). The
full loop with the service is in test_gcs_e2e.py."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import printed_port, stop_process

from protocol.mavlink.params import PARAMS

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.e2e


def gcs(port: int, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    """Run `fathom gcs --url udpout:127.0.0.1:PORT ARGS…` against the listening stand-in."""
    return subprocess.run([sys.executable, "-m", "service", "gcs", "--url",
                           f"udpout:127.0.0.1:{port}", "--timeout", "15", *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def vehicle(tmp_path: Path) -> Iterator[int]:
    """The stand-in component listening on a port the OS picks; that port."""
    out = tmp_path / "vehicle.out"
    cmd = [sys.executable, str(ROOT / "tests" / "gcs_vehicle.py"), "--gcs-url",
           "udpin:127.0.0.1:0", "--state", str(tmp_path)]
    with out.open("wb") as fh:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT,
                                env={**os.environ, "MAVLINK20": "1"})
    try:
        yield printed_port(out.read_text, "listening on udpin:", what="the stand-in's port")
    finally:
        stop_process(proc)


def test_parameters(vehicle: int) -> None:
    r = gcs(vehicle, "param", "list")
    assert r.returncode == 0 and "FTH_P_KP" in r.stdout and "FTH_MODE" in r.stdout
    r = gcs(vehicle, "param", "set", "FTH_P_KP", "0.5")
    assert (r.returncode, r.stdout.strip()) == (0, "FTH_P_KP = 0.5")
    assert gcs(vehicle, "param", "get", "FTH_P_KP").stdout.strip() == "FTH_P_KP = 0.5"


def test_profile_upload_show_and_a_refused_upload_keeps_the_profile(vehicle: int,
                                                                   tmp_path: Path) -> None:
    good = tmp_path / "p.csv"
    good.write_text("time,value\n0,1\n5,2\n10,1.5\n15,3\n20,2\n")
    r = gcs(vehicle, "profile", "upload", str(good))
    assert (r.returncode, r.stdout.strip()) == (0, "profile upload: ACCEPTED (5 items)")
    bad = tmp_path / "bad.csv"
    bad.write_text("0,1\n5,200\n")
    r = gcs(vehicle, "profile", "upload", str(bad))
    assert r.returncode == 1
    assert r.stdout.strip() == ("profile upload: INVALID_PARAM7: upload refused: item 2: "
                                "depth 200.00 m outside [0, 20] m")
    r = gcs(vehicle, "profile", "show")
    rows = r.stdout.strip().splitlines()
    assert len(rows) == 6 and rows[4].split()[-1] == "3"
    r = gcs(vehicle, "profile", "upload", str(tmp_path / "missing.csv"))
    assert r.returncode == 2 and "cannot read" in r.stderr


def test_an_absent_vehicle_is_a_one_line_error_with_exit_1() -> None:
    r = subprocess.run([sys.executable, "-m", "service", "gcs", "--url",
                        "udpin:127.0.0.1:0", "--timeout", "1", "status"],  # no vehicle sends
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert r.stderr.strip() == ("fathom gcs: vehicle not there: no heartbeat from 1/191 on "
                                "udpin:127.0.0.1:0 within 1 s")


@pytest.mark.skipif(shutil.which("mavproxy.py") is None,
                    reason="MAVProxy is not installed (not a project dependency)")
def test_mavproxy_lists_before_setting_and_uploads_a_profile_with_a_home_item(
        vehicle: int, tmp_path: Path) -> None:
    """The MAVProxy steps of docs/ground-station.md, driven interactively."""
    pexpect = pytest.importorskip("pexpect")
    (tmp_path / "profile.waypoints").write_text(
        "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t38.7\t-9.1\t0\t1\n"
        "1\t0\t1\t19\t3\t0\t0\t0\t0\t0\t2.0\t1\n2\t0\t3\t19\t3\t0\t0\t0\t0\t0\t-3.0\t1\n"
        "3\t0\t10\t19\t2\t0\t0\t0\t0\t0\t4.0\t1\n")
    mp = pexpect.spawn(
        f"mavproxy.py --master=udpout:127.0.0.1:{vehicle} --target-system=1 "
        "--target-component=191 --no-state --default-modules=param,wp,cmdlong",
        cwd=str(tmp_path), encoding="utf-8", timeout=30)
    try:
        mp.expect("Detected vehicle 1:191")
        mp.sendline("param fetch")
        mp.expect(r"Received (\d+) parameters")
        assert int(mp.match.group(1)) == len(PARAMS)  # every parameter of the table
        mp.sendline("param set FTH_P_KP 0.42")
        mp.expect("FTH_P_KP = 0.42")
        mp.sendline("param set FTH_MAX_DEPTH 9000")
        mp.expect("FTH_MAX_DEPTH=9000 refused: 0.1..6000")
        mp.sendline("wp load profile.waypoints")
        mp.expect("MISSION_ACK: TYPE_MISSION: ACCEPTED")
        mp.expect(re.escape("profile of 3 items loaded (home at seq 0 ignored)"))
        mp.sendline("long MISSION_START 0 0")
        mp.expect("MISSION_START: ACCEPTED")
    finally:
        mp.terminate(force=True)
    r = gcs(vehicle, "profile", "show")
    assert [row.split()[2] for row in r.stdout.strip().splitlines()] == ["0", "1", "3", "10"]
