"""Errors a user meets at the command line (issue #15): each is one line on stderr, the right
exit code (1 runtime failure, 2 usage or configuration error) and no traceback. The CLIs run
as real processes, as a user starts them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def fathom(*argv: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    """`python3 -m service ARGV…`, finished."""
    return subprocess.run([sys.executable, "-m", "service", *argv], cwd=cwd,
                          capture_output=True, text=True, timeout=120, check=False)


def one_line(done: subprocess.CompletedProcess[str], code: int, *words: str) -> str:
    """The run exited `code` with exactly one line on stderr, no traceback, naming `words`."""
    lines = done.stderr.splitlines()
    assert done.returncode == code, (done.returncode, done.stderr)
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.mark.parametrize("flag,endpoint", [
    ("--connect", "notanendpoint"), ("--connect", "tcp/127.0.0.1:notaport"),
    ("--listen", "udp/nohostport")])
def test_console_refuses_a_malformed_endpoint_before_opening_zenoh(flag: str,
                                                                   endpoint: str) -> None:
    line = one_line(fathom("console", flag, endpoint, "--once", "--wait", "0"), 2,
                    flag, endpoint)
    assert "tcp/192.168.2.2:7447" in line  # what a valid one looks like


def test_console_says_zenohs_reason_for_a_bad_endpoint_in_the_config(tmp_path: Path) -> None:
    cfg = tmp_path / "shore.toml"
    cfg.write_text('[telemetry]\nconnect = ["bad"]\n', encoding="utf-8")
    line = one_line(fathom("console", "--config", str(cfg), "--once", "--wait", "0"), 2,
                    "bad zenoh configuration", "<protocol>/<address>")
    assert ".rs:" not in line


def test_console_once_that_saw_no_vehicle_fails() -> None:
    # a private listener no vehicle knows of: nothing can be heard in 0.5 s
    done = fathom("console", "--listen", "tcp/127.0.0.1:0", "--once", "--json",
                  "--wait", "0.5")
    assert done.returncode == 1, done.stderr
    lines = [ln for ln in done.stderr.splitlines() if not ln.startswith(
        "fathom console: listening on")]
    assert lines == ["fathom console: no vehicle seen in 0.5 s"], done.stderr
    assert json.loads(done.stdout)["vehicles"] == {}  # the snapshot is printed all the same


@pytest.mark.parametrize("url", ["badurl", "udpout:127.0.0.1:0", "tcp:127.0.0.1:99999"])
def test_gcs_refuses_a_malformed_url(url: str) -> None:
    line = one_line(fathom("gcs", "--url", url, "status"), 2, url, "udpin:HOST:PORT")
    assert "Mav" not in line and "mavsdk" not in line.lower()


def test_gcs_says_when_its_link_cannot_open() -> None:
    # 192.0.2.1 (TEST-NET-1) is no address of this machine: the bind fails at once
    one_line(fathom("gcs", "--url", "udpin:192.0.2.1:14550", "--timeout", "1", "status"), 1,
             "cannot open udpin:192.0.2.1:14550")


def test_gcs_profile_upload_of_a_missing_file_is_a_usage_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.csv"
    one_line(fathom("gcs", "--timeout", "1", "profile", "upload", str(missing)), 2,
             str(missing))


@pytest.mark.parametrize("argv", [
    ["identify", "{tmp}/LOG.tlog"], ["replay", "{tmp}/LOG.ticks.csv"],
    ["replay", "{tmp}/LOG.tlog"], ["sim", "--scenario-file", "{tmp}/LOG.toml"],
    ["identify", "{tmp}"]])
def test_a_missing_input_file_is_a_usage_error(argv: list[str], tmp_path: Path) -> None:
    args = [a.format(tmp=tmp_path) for a in argv]
    one_line(fathom(*args), 2, f"fathom {argv[0]}: ", args[-1])


@pytest.mark.parametrize("argv", [
    ["sim", "quick-steps", "--plot", "{out}.png"], ["sim", "quick-steps", "--json", "{out}.json"],
    ["sim", "quick-steps", "--csv", "{out}.csv"], ["gains", "--json", "{out}.json"],
    ["gains", "--write", "{out}.toml"], ["identify", "{log}", "--plot", "{out}.png"],
    ["identify", "{log}", "--write-config", "{out}.toml"],
    ["replay", "{log}", "--json", "{out}.json"],
    ["identify", "{out}.tlog", "--manoeuvre", "udpin:127.0.0.1:9"],  # the log it would write
    ["demo", "--plot", "{out}.png", "--out", "{tmp}/demo"]])
def test_an_output_into_a_missing_folder_is_refused_not_created(argv: list[str],
                                                                tmp_path: Path) -> None:
    log = tmp_path / "flight.ticks.csv"
    log.write_text("time_s\n", encoding="utf-8")  # exists: refused before it is read
    out = tmp_path / "no" / "such" / "out"
    args = [a.format(out=out, log=log, tmp=tmp_path) for a in argv]
    one_line(fathom(*args), 2, f"fathom {argv[0]}: ", f"no folder {out.parent}")
    assert not (tmp_path / "no").exists() and not (tmp_path / "demo").exists()


def test_a_reader_that_leaves_early_is_a_quiet_exit(tmp_path: Path) -> None:
    """`fathom sim --list | head -1`: the reader closes the pipe before Fathom writes, and
    Fathom stops without a word on stderr (no 'Broken pipe', no traceback), exit 141 as a
    Unix tool killed by SIGPIPE."""
    proc = subprocess.Popen([sys.executable, "-m", "service", "sim", "--list"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # before the child has imported anything: its first write fails
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == 141, err
    assert err == ""
