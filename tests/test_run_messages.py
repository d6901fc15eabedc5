"""What `fathom run` and `fathom sitl` say to the user who meets an error (issue #15): Ctrl-C
in the first second is one line and exit 130, never a traceback from inside the imports; a
`fathom run` whose autopilot is not listening says so, and says when it connects."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from conftest import free_port, wait_for
from runtime_harness import start_service, start_sitl

ROOT = Path(__file__).resolve().parent.parent


def _as_from_a_terminal() -> None:
    """In the child before exec: SIGINT delivered and handled by default, as for a command
    typed at a shell prompt — not whatever the test process inherited or earlier tests left
    (an ignored or blocked SIGINT is inherited across exec, and the child would never see
    the Ctrl-C this test sends)."""
    signal.pthread_sigmask(signal.SIG_SETMASK, [])
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _importtime_line(line: str) -> bool:
    return line.startswith("import time:")


@pytest.mark.parametrize("command", ["run", "sitl"])
@pytest.mark.parametrize("trigger", ["service.cli", "pymavlink"])
def test_ctrl_c_during_the_imports_is_one_line_and_130(command: str, trigger: str,
                                                       tmp_path: Path) -> None:
    """SIGINT the moment `trigger` has been imported — the command line itself, or a module
    deep in the subcommand's imports (`-X importtime` says when, on stderr) — ends the
    process with exit 130 and the one line `fathom COMMAND: interrupted`."""
    # hermetic: nothing the machine runs on the default ports (an ArduSub on 5760, a
    # Zenoh peer) or in the user's state directory can change what the process does
    private = {
        "run": ["--set", f"mavlink.autopilot_url=tcp:127.0.0.1:{free_port('tcp')}",
                "--set", f"mavlink.gcs_url=udpout:127.0.0.1:{free_port('udp')}",
                "--set", f"service.state_dir={tmp_path / 'state'}",
                "--set", "telemetry.enabled=false"],
        "sitl": ["--endpoint", "tcpin:127.0.0.1:0"],
    }[command]
    proc = subprocess.Popen([sys.executable, "-X", "importtime", "-m", "service", command,
                             *private],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, preexec_fn=_as_from_a_terminal)
    lines: list[str] = []

    def read() -> None:
        assert proc.stderr is not None
        sent = False
        for line in proc.stderr:
            lines.append(line.rstrip("\n"))
            if not sent and _importtime_line(line) and line.split("|")[-1].strip() == trigger:
                proc.send_signal(signal.SIGINT)  # as soon as the predicate holds: no sleep
                sent = True

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        code = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    reader.join(timeout=10)
    said = [line for line in lines if not _importtime_line(line)]
    assert not any("Traceback" in line for line in lines), "\n".join(said)
    assert said == [f"fathom {command}: interrupted"], said
    assert code == 130


def test_run_says_the_autopilot_is_not_connected_then_connected(tmp_path: Path) -> None:
    """`fathom run` against a closed loopback port says `autopilot tcp:…: not connected,
    retrying` (not silence after the rate request); once a SITL listens on that port it
    says `autopilot tcp:…: connected`."""
    # free_port, not port 0: the service dials a port nothing listens on yet (the SITL comes
    # there later), and sends to a ground-station port nobody listens on
    port = free_port("tcp")
    url = f"tcp:127.0.0.1:{port}"
    service = start_service(tmp_path, port, free_port("udp"), tmp_path / "state")
    sitl = None
    try:
        wait_for(lambda: f"autopilot {url}: not connected, retrying" in service.text(), 30,
                 what="the service to say the autopilot is not connected")
        assert "Traceback" not in service.text()
        sitl, _, _ = start_sitl(tmp_path, port=port)
        wait_for(lambda: f"autopilot {url}: connected" in service.text(), 30,
                 what="the service to say the autopilot is connected")
    finally:
        if sitl is not None:
            sitl.stop()
        assert service.stop() == 0
    assert "Traceback" not in service.text()


def _demo(tmp: Path, *args: str, env: dict[str, str] | None = None
          ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "service", "demo", "--out", str(tmp / "d"),
                           "--quiet", "--no-telemetry", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, env=env)


def test_demo_with_a_bad_config_is_one_line_and_2_before_starting_anything(
        tmp_path: Path) -> None:
    """`fathom demo --config typo.toml` names the field and what it allows, exit 2, at once:
    no SITL or service is started (no sitl.log)."""
    typo = tmp_path / "typo.toml"
    typo.write_text("[mavlink]\ntick_hz = -3\n")
    done = _demo(tmp_path, "--config", str(typo))
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith("fathom demo: config error: "), lines
    assert "tick_hz" in lines[0]
    assert "Traceback" not in done.stderr + done.stdout
    assert not (tmp_path / "d" / "sitl.log").exists()


def test_demo_says_the_line_a_child_died_with(tmp_path: Path) -> None:
    """A child that dies at start (here `fathom sitl`, made to fail by a sitecustomize on
    its PYTHONPATH) ends the demo at once, exit 1, with the child's own error line."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(
        "import os, sys\n"
        "if sys.argv[1:2] == ['sitl']:\n"
        "    sys.stderr.write('fathom sitl: error: injected failure\\n')\n"
        "    sys.stderr.flush()\n"
        "    os._exit(1)\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(hook), str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    done = _demo(tmp_path, env=env)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1, done.stderr
    assert len(lines) == 1, lines
    assert "fathom sitl exited with 1: fathom sitl: error: injected failure" in lines[0]
    assert "Traceback" not in done.stderr + done.stdout
