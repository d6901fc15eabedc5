"""One state directory per vehicle, and one service per state directory (issue #15): the
default is keyed by vehicle name and system id, and a second `fathom run` on state another
holds is refused in one line with exit 2 (two real processes)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import free_port, stop_process, wait_for

from config.load import load, with_overrides
from config.state import StateLock, StateLocked, legacy_note, state_dir, vehicle_key

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def xdg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("STATE_DIRECTORY", raising=False)
    return tmp_path / "xdg" / "fathom"


def test_the_default_state_directory_is_one_per_vehicle(xdg: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    medusa = load()
    other = with_overrides(medusa, {"mavlink.system_id": 2})
    renamed = with_overrides(medusa, {"vehicle.name": "../odd name"})
    assert state_dir(medusa) == xdg / "medusa-1"
    assert state_dir(other) == xdg / "medusa-2"
    assert vehicle_key(renamed) == "odd_name-1"  # nothing can climb out of fathom/
    configured = with_overrides(medusa, {"service.state_dir": "/srv/fathom-a"})
    assert state_dir(configured) == Path("/srv/fathom-a")  # used as given
    monkeypatch.setenv("STATE_DIRECTORY", "/var/lib/fathom:/var/lib/other")
    assert state_dir(medusa) == Path("/var/lib/fathom")  # systemd's, as given


def test_state_an_older_fathom_shared_is_pointed_at_not_taken(xdg: Path) -> None:
    settings = load()
    assert legacy_note(settings) is None
    xdg.mkdir(parents=True)
    (xdg / "params.json").write_text("{}")
    note = legacy_note(settings)
    assert note is not None and "params.json" in note and str(xdg / "medusa-1") in note
    (xdg / "medusa-1").mkdir()
    (xdg / "medusa-1" / "params.json").write_text("{}")
    assert legacy_note(settings) is None  # this vehicle has its own


def test_a_second_lock_on_the_same_directory_is_refused_naming_the_holder(
        tmp_path: Path) -> None:
    first, second = StateLock(tmp_path / "s"), StateLock(tmp_path / "s")
    first.acquire()
    with pytest.raises(StateLocked, match=rf"in use by another service \(pid {os.getpid()}\)"):
        second.acquire()
    first.release()
    second.acquire()  # free again once released
    second.release()


def _run(state: Path | None, *extra: str, env: dict[str, str] | None = None
         ) -> subprocess.Popen[bytes]:
    """`fathom run` with no autopilot there (it keeps retrying) and a ground-station link
    to nowhere: enough to hold its state."""
    args = [sys.executable, "-m", "service", "run",
            "--set", f"mavlink.autopilot_url=tcp:127.0.0.1:{free_port('tcp')}",
            "--set", f"mavlink.gcs_url=udpout:127.0.0.1:{free_port('udp')}",
            "--set", "telemetry.enabled=false", "--set", "recorder.enabled=false", *extra]
    if state is not None:
        args += ["--set", f"service.state_dir={state}"]
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env or dict(os.environ))


@pytest.mark.e2e
def test_a_second_service_on_the_same_state_exits_2_in_one_line(tmp_path: Path) -> None:
    state = tmp_path / "state"
    first = _run(state)
    try:
        wait_for(lambda: (state / "lock").exists() and (state / "lock").read_text().strip()
                 == str(first.pid), 60, "the first service's lock")
        second = _run(state)
        _, err = second.communicate(timeout=60)
        assert second.returncode == 2
        assert err.decode().strip() == (
            f"fathom run: state directory {state} is in use by another service "
            f"(pid {first.pid}): one service per vehicle (set service.state_dir to run "
            "another)")
        assert first.poll() is None  # the first one is untouched
    finally:
        stop_process(first)


@pytest.mark.e2e
def test_two_vehicles_of_one_user_run_side_by_side_on_their_own_state(tmp_path: Path) -> None:
    env = {"XDG_STATE_HOME": str(tmp_path / "xdg")}
    env_no_systemd = {k: v for k, v in os.environ.items() if k != "STATE_DIRECTORY"}
    a = _run(None, env={**env_no_systemd, **env})
    b = _run(None, "--set", "mavlink.system_id=2", env={**env_no_systemd, **env})
    base = tmp_path / "xdg" / "fathom"
    try:
        for proc, key in ((a, "medusa-1"), (b, "medusa-2")):
            wait_for(lambda p=proc, k=key: (base / k / "lock").exists()  # type: ignore[misc]
                     and (base / k / "lock").read_text().strip() == str(p.pid), 60,
                     f"{key}'s lock")
        assert a.poll() is None and b.poll() is None
    finally:
        stop_process(a)
        stop_process(b)
