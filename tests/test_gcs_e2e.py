"""Ground station end to end: `fathom sitl` + `fathom run` + `fathom gcs` as real processes.

Issue #5's "done when": a gain set over MAVLink takes effect and survives a restart; a
five-item profile is followed to the end; an out-of-range depth, an unknown command and an
out-of-range parameter are refused with the right ACK and text; with signing on, an
unsigned engage is dropped and a signed one works.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import free_port
from runtime_harness import (
    ROOT,
    Gcs,
    Proc,
    start_service,
    start_sitl,
    ticks,
    wait_for,
)

pytestmark = pytest.mark.e2e
FAST_REFERENCE = ("reference.max_speed_mps=0.5", "reference.max_accel_mps2=0.2")
# Up to 9 people share 2 cores: a loaded machine overrunning ticks must not trip the
# overrun failsafe and disengage a behaviour test half-way.
NO_OVERRUN_FAILSAFE = "safety.overrun_limit=1000"


@dataclass
class Rig:
    """A SITL vehicle, the service and the ground-station port."""

    tmp: Path
    sitl: Proc
    ap_port: int
    gcs_port: int
    state: Path
    service: Proc

    def gcs(self, *args: str) -> subprocess.CompletedProcess[str]:
        """`fathom gcs` at this rig's ground-station port."""
        return subprocess.run([sys.executable, "-m", "service", "gcs", "--url",
                               f"udpin:127.0.0.1:{self.gcs_port}", "--timeout", "20", *args],
                              cwd=ROOT, capture_output=True, text=True, timeout=120)

    def restart(self, *sets: str) -> None:
        """Stop the service and start it again on the same state directory."""
        self.service.stop()
        self.service = start_service(self.tmp, self.ap_port, self.gcs_port, self.state,
                                     NO_OVERRUN_FAILSAFE, *sets,
                                     name=f"run{time.monotonic_ns()}")

    def depth_since(self, t_wall: float) -> list[float]:
        """The service's depth estimates recorded since wall time `t_wall`."""
        return [float(r["z_est"]) for r in ticks(self.state)
                if r["z_est"] and float(r["wall_time_s"]) >= t_wall]


def _rig(tmp: Path, *sets: str) -> Rig:
    sitl, ap_port, _ = start_sitl(tmp, "--arm", "--failsafe-timeout", "0")
    # free_port, not port 0: every `fathom gcs` run (and the service after a restart) must
    # meet on one ground-station port, known before any of those listeners exists
    gcs_port = free_port("udp")
    state = tmp / "state"
    return Rig(tmp, sitl, ap_port, gcs_port, state,
               start_service(tmp, ap_port, gcs_port, state, NO_OVERRUN_FAILSAFE, *sets))


def _close(rig: Rig) -> None:
    rig.service.stop()
    rig.sitl.stop()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    r = _rig(tmp_path_factory.mktemp("gcs-e2e"), *FAST_REFERENCE)
    try:
        yield r
    finally:
        _close(r)


def test_refusals_carry_the_right_ack_and_text(rig: Rig) -> None:
    r = rig.gcs("depth", "500")
    assert r.returncode == 1
    assert r.stdout.strip() == "depth 500: DENIED: depth 500.00 m outside [0, 20] m"
    r = rig.gcs("command", "31999")
    assert r.returncode == 1
    assert r.stdout.strip() == "command 31999: UNSUPPORTED: command 31999 unsupported"
    r = rig.gcs("param", "set", "FTH_MAX_DEPTH", "9000")
    assert r.returncode == 1
    assert r.stdout.strip() == "FTH_MAX_DEPTH: refused: FTH_MAX_DEPTH=9000 refused: 0.1..6000"
    assert rig.gcs("param", "get", "FTH_MAX_DEPTH").stdout.strip() == "FTH_MAX_DEPTH = 20"


def test_a_five_item_profile_is_followed_to_the_end(rig: Rig, tmp_path: Path) -> None:
    values = [0.4, 0.7, 0.45, 0.75, 0.5]
    profile = tmp_path / "profile.csv"
    profile.write_text("time,value\n" + "".join(f"{i / 2},{v}\n" for i, v in
                                                 enumerate(values)))
    wait_for(lambda: rig.gcs("engage").stdout.strip() == "engage: ACCEPTED", 60,
             what="engage to be accepted (the service hears the autopilot and depth)")
    r = rig.gcs("profile", "upload", str(profile))
    assert (r.returncode, r.stdout.strip()) == (0, "profile upload: ACCEPTED (5 items)")
    started = time.time()
    assert rig.gcs("profile", "start").stdout.strip() == "profile start: ACCEPTED"
    wait_for(lambda: "profile complete: 5 items" in rig.service.text(), 120,
             step=0.5, what="the profile to complete")
    for seq in range(1, 6):
        assert f"profile item {seq} reached" in rig.service.text()
    rows = [r for r in ticks(rig.state) if float(r["wall_time_s"]) >= started and r["target"]]
    targets: list[float] = []
    for row in rows:
        t = float(row["target"])
        if not targets or t != targets[-1]:
            targets.append(t)
    assert targets[-5:] == pytest.approx(values)
    for v in values:  # each value was reached (within the tolerance) while it was the target
        near = [abs(float(r["z_est"]) - v) for r in rows
                if r["z_est"] and abs(float(r["target"]) - v) < 1e-5]
        assert min(near) <= 0.1
    assert max(abs(float(r["r_dot"])) for r in rows if r["r_dot"]) <= 0.5 + 1e-6
    r = rig.gcs("--backend", "pymavlink", "status", "--listen", "1.5")
    assert "(complete)" in r.stdout and "engaged (ACTIVE)" in r.stdout


def test_a_setpoint_stream_sets_the_target_and_a_stale_one_holds_the_last_value(
        rig: Rig) -> None:
    gcs = Gcs(rig.gcs_port)
    try:
        wait_for(lambda: gcs.heartbeat_191() is not None, 30, what="the service's heartbeat")
        only_z = 0b110111111011
        for i in range(10):  # 5 Hz for 2 s, guidance creeping down
            gcs.conn.mav.set_position_target_local_ned_send(
                0, 1, 191, 1, only_z, 0, 0, 0.5 + 0.02 * i, 0, 0, 0, 0, 0, 0, 0, 0)
            time.sleep(0.2)
        wait_for(lambda: "setpoint stream stale: holding 0.68 m" in rig.service.text(), 30,
                 what="the stale-stream notice")
        last = [r for r in ticks(rig.state) if r["target"]][-1]
        assert float(last["target"]) == pytest.approx(0.68, abs=1e-5)
    finally:
        gcs.close()


def test_a_gain_set_over_mavlink_takes_effect_and_survives_a_restart(tmp_path: Path) -> None:
    rig = _rig(tmp_path, *FAST_REFERENCE)
    try:
        # FTH_MODE 1: the simple controller, now and (persisted) after a restart
        assert rig.gcs("param", "set", "FTH_MODE", "1").stdout.strip() == "FTH_MODE = 1"
        for name in ("FTH_S_KP", "FTH_S_KI"):  # no position feedback: it cannot leave
            assert rig.gcs("param", "set", name, "0").stdout.strip() == f"{name} = 0"

        rig.restart(*FAST_REFERENCE)
        assert rig.gcs("param", "get", "FTH_S_KP").stdout.strip() == "FTH_S_KP = 0"
        wait_for(lambda: rig.gcs("engage").stdout.strip() == "engage: ACCEPTED", 60,
                 what="engage to be accepted after the restart (autopilot heard)")
        t1 = time.time()
        assert rig.gcs("depth", "1.0").returncode == 0

        def commanded_ticks() -> list[dict[str, str]]:
            return [r for r in ticks(rig.state) if float(r["wall_time_s"]) >= t1
                    and r["target"] and abs(float(r["target"]) - 1.0) < 1e-6]

        # 3 s of ticks under the 1.0 m target, so "it did not move" means something
        wait_for(lambda: len(commanded_ticks()) >= 30, 30, "30 ticks holding the 1.0 m target")
        assert max(rig.depth_since(t1)) < 0.3  # the persisted zero gains are in force
        hb = rig.gcs("--backend", "pymavlink", "status", "--listen", "0.5").stdout
        assert "mode depth-simple, engaged" in hb
        r = rig.gcs("param", "set", "FTH_S_KP", "17.1174")
        assert r.stdout.strip() == "FTH_S_KP = 17.1174"
        wait_for(lambda: max(rig.depth_since(t1), default=0.0) > 0.7, 40, step=0.5,
                 what="the vehicle to follow once the gain is back")
    finally:
        _close(rig)


def test_with_signing_an_unsigned_engage_is_dropped_and_a_signed_one_works(
        tmp_path: Path) -> None:
    key = tmp_path / "gcs.key"
    key.write_text(os.urandom(32).hex())
    rig = _rig(tmp_path, f"mavlink.signing_key_file={key}")
    try:
        r = rig.gcs("--backend", "pymavlink", "--timeout", "20", "engage")
        assert r.returncode == 1 and "did not answer" in r.stderr
        assert "engaged" not in rig.service.text()
        wait_for(lambda: rig.gcs("--signing-key-file", str(key), "engage").stdout.strip()
                 == "engage: ACCEPTED", 60, what="a signed engage to be accepted")
        r = rig.gcs("--signing-key-file", str(key), "status", "--listen", "1.5")
        assert "engaged (ACTIVE)" in r.stdout
        drops = [line.split()[-1] for line in r.stdout.splitlines() if "FTH_SIGDRP" in line]
        assert drops and float(drops[0]) >= 3  # the unsigned engage and its retries
    finally:
        _close(rig)
