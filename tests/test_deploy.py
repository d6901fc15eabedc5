"""Deployment: the systemd unit verifies and is hardened; install.sh dry-runs, installs into a
temporary root, is idempotent, upgrades and rolls back; uninstall.sh removes what it put."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from config import native
from config.load import load

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
UNIT = DEPLOY / "fathom.service"


def _unit_directives(text: str) -> dict[str, list[str]]:
    """Every `Key=value` of a unit file, repeated keys kept in order."""
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")) and "=" in line:
            key, value = line.split("=", 1)
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def _sh(*args: str | Path, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run a script; with `check`, a failure fails the test with the script's own output
    (its stderr says why: a bare CalledProcessError hides it)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PIP_REQUIRE")}
    result = subprocess.run([str(a) for a in args], capture_output=True, text=True,
                            timeout=300, check=False, env=env, cwd="/")
    if check and result.returncode != 0:
        pytest.fail(f"{' '.join(map(str, args))} exited {result.returncode}\n"
                    f"--- stderr ---\n{result.stderr[-4000:]}\n"
                    f"--- stdout ---\n{result.stdout[-2000:]}", pytrace=False)
    return result


def test_unit_is_notify_watchdog_restart_and_hardened() -> None:
    d = _unit_directives(UNIT.read_text(encoding="utf-8"))
    assert d["Type"] == ["notify"] and d["NotifyAccess"] == ["main"]
    assert float(d["WatchdogSec"][0]) > 0
    assert d["Restart"] == ["on-failure"] and d["RestartPreventExitStatus"] == ["2"]
    assert "StartLimitIntervalSec" in d and "StartLimitBurst" in d
    assert d["ExecReload"] == ["/bin/kill -HUP $MAINPID"]
    assert d["ExecStart"][0].startswith("/opt/fathom/venv/bin/fathom run --config "
                                        "/etc/fathom/fathom.toml")
    assert d["User"] == ["fathom"] and d["SupplementaryGroups"] == ["dialout"]
    for key, value in {"ProtectSystem": "strict", "StateDirectory": "fathom",
                       "LogsDirectory": "fathom", "ConfigurationDirectory": "fathom",
                       "NoNewPrivileges": "yes", "CapabilityBoundingSet": "",
                       "MemoryDenyWriteExecute": "yes", "LockPersonality": "yes",
                       "RestrictRealtime": "yes", "ProtectHome": "yes", "PrivateTmp": "yes",
                       "DevicePolicy": "closed"}.items():
        assert d[key] == [value], key
    assert d["SystemCallFilter"][0] == "@system-service"
    families = d["RestrictAddressFamilies"][0].split()
    assert set(families) == {"AF_UNIX", "AF_INET", "AF_INET6", "AF_NETLINK"}
    assert {"char-ttyUSB rw", "char-ttyACM rw"} <= set(d["DeviceAllow"])


def test_example_config_loads_and_uses_the_state_directory() -> None:
    s = load(DEPLOY / "fathom.toml.example")
    assert s.service.state_dir == ""  # → $STATE_DIRECTORY (/var/lib/fathom)
    assert s.recorder.directory == ""  # → <state_dir>/recordings
    assert s.mavlink.autopilot_url.startswith("udpin:127.0.0.1:")


def test_dry_run_prints_the_plan_and_changes_nothing(tmp_path: Path) -> None:
    root = tmp_path / "root"
    out = _sh(DEPLOY / "install.sh", "--dry-run", "--root", root).stdout
    assert not root.exists()
    assert "+ install -D -m 0644" in out and f"{root}/etc/systemd/system/fathom.service" in out
    assert re.search(rf"-m venv .*{root}/opt/fathom/releases/fathom-<version>-<content-hash>\n",
                     out)
    assert "/bin/fathom run --help" in out
    assert f"{root}/etc/fathom/fathom.toml" in out
    assert "multi-user.target.wants/fathom.service" in out
    host = _sh(DEPLOY / "install.sh", "--dry-run").stdout  # the real paths, still no change
    assert "+ install -D -m 0644" in host and " /etc/systemd/system/fathom.service" in host
    assert " /var/lib/fathom " in host or " /var/lib/fathom\n" in host
    assert _sh(DEPLOY / "uninstall.sh", "--dry-run", "--purge").returncode == 0


INSTALL_OPTS = ("--system-site-packages", "--no-deps", "--python", sys.executable)


@pytest.fixture(scope="module")
def snapshot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A frozen copy of the checkout: others edit the shared tree while these tests run, and
    the idempotence check needs two builds of the very same source."""
    dest = tmp_path_factory.mktemp("snapshot")
    for name in ("pyproject.toml", "setup.py", "README.md", "constraints.txt", "config",
                 "service", "protocol", "sim", "deploy", "docs/deploy.md"):
        src, to = REPO / name, dest / name
        if src.is_dir():  # the checkout's own compiled core stays out, as install.sh keeps it
            shutil.copytree(src, to, ignore=shutil.ignore_patterns(
                "__pycache__", "*.so", "native.json"))
        else:
            to.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, to)
    return dest


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory, snapshot: Path) -> Path:
    """The snapshot's wheel, built as install.sh builds it (pip wheel --no-deps)."""
    out = tmp_path_factory.mktemp("wheel")
    build = out / "src"
    shutil.copytree(snapshot, build)  # pip may leave build/ and *.egg-info behind
    _sh(sys.executable, "-m", "pip", "wheel", build, "--no-deps", "-q", "-w", out)
    return next(out.glob("fathom-*.whl"))


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory, snapshot: Path,
              wheel: Path) -> tuple[Path, str]:
    """One real install into a temporary root: a release venv, the wheel, the unit, the
    config; dependencies come from the host's site-packages to keep it within seconds."""
    root = tmp_path_factory.mktemp("root")
    return root, _sh(snapshot / "deploy/install.sh", "--root", root, "--wheel", wheel,
                     *INSTALL_OPTS).stdout


def _pin_bump(snapshot: Path, dest: Path) -> Path:
    """install.sh and friends with a changed constraints.txt: a dependency-pin upgrade."""
    (dest / "docs").mkdir(parents=True)
    shutil.copytree(snapshot / "deploy", dest / "deploy")
    shutil.copy(snapshot / "docs/deploy.md", dest / "docs/deploy.md")
    pins = (snapshot / "constraints.txt").read_text()
    (dest / "constraints.txt").write_text(pins + "# upgrade test: pins revised\n")
    return dest / "deploy/install.sh"


def test_real_install_into_a_temporary_root(installed: tuple[Path, str],
                                            snapshot: Path) -> None:
    root, _out = installed
    venv = root / "opt/fathom/venv"
    assert venv.is_symlink()
    release = venv.resolve()
    assert release.parent == (root / "opt/fathom/releases").resolve()
    assert (release / ".complete").exists() and (release / "constraints.txt").exists()
    help_text = _sh(venv / "bin/fathom", "run", "--help").stdout
    assert "--config" in help_text
    where = _sh(venv / "bin/python", "-c", "import service; print(service.__file__)").stdout
    assert Path(where.strip()).resolve().is_relative_to(release)  # the wheel's, not the checkout
    if native.built():  # this machine compiles the core: so does the release's wheel
        version = _sh(venv / "bin/fathom", "--version").stdout
        assert version.strip().endswith("(control core: compiled (mypyc))"), version
    conf = root / "etc/fathom/fathom.toml"
    assert conf.read_text() == (snapshot / "deploy/fathom.toml.example").read_text()
    assert (conf.stat().st_mode & 0o777) == 0o640
    assert (root / "etc/systemd/system/fathom.service").read_text() == \
        (snapshot / "deploy/fathom.service").read_text()
    wants = root / "etc/systemd/system/multi-user.target.wants/fathom.service"
    assert os.readlink(wants) == "/etc/systemd/system/fathom.service"
    for d in ("var/lib/fathom", "var/log/fathom"):
        assert ((root / d).stat().st_mode & 0o777) == 0o750
    if shutil.which("systemd-sysusers") and os.geteuid() == 0:
        assert re.search(r"^fathom:x:\d+:\d+:", (root / "etc/passwd").read_text(), re.M)


def test_installed_unit_verifies_against_the_installed_binary(
        installed: tuple[Path, str], tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze not installed (.ci/run installs it)")
    root, _out = installed
    unit = tmp_path / "fathom.service"
    text = (root / "etc/systemd/system/fathom.service").read_text()
    unit.write_text(text.replace("/opt/fathom/", f"{root}/opt/fathom/"))
    result = _sh(analyze, "verify", unit, check=False)
    assert result.returncode == 0, result.stderr
    assert "fathom.service" not in result.stderr, result.stderr


def test_security_exposure_is_at_most_2_5() -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze not installed (.ci/run installs it)")
    out = _sh(analyze, "security", "--offline=true", UNIT, check=False).stdout
    score = float(re.search(r"Overall exposure level for fathom\.service: ([0-9.]+)",
                            out).group(1))  # type: ignore[union-attr]
    assert score <= 2.5


def test_second_run_is_idempotent_and_keeps_the_operators_config(
        installed: tuple[Path, str], snapshot: Path) -> None:
    root, _out = installed
    conf = root / "etc/fathom/fathom.toml"
    conf.write_text(conf.read_text().replace('name = "medusa"', 'name = "medusa-2"'))
    releases = sorted((root / "opt/fathom/releases").iterdir())
    out = _sh(snapshot / "deploy/install.sh", "--root", root, *INSTALL_OPTS).stdout  # builds
    assert "building the wheel" in out
    assert "already installed" in out and "already current" in out  # same content, same name
    assert "keeping existing" in out and "unit unchanged" in out
    assert sorted((root / "opt/fathom/releases").iterdir()) == releases
    assert 'name = "medusa-2"' in conf.read_text()


def test_upgrade_keeps_the_previous_release_and_rollback_returns_to_it(
        installed: tuple[Path, str], snapshot: Path, wheel: Path, tmp_path: Path) -> None:
    root, _out = installed
    first = (root / "opt/fathom/venv").resolve()
    _sh(_pin_bump(snapshot, tmp_path / "src"), "--root", root, "--wheel", wheel, *INSTALL_OPTS)
    second = (root / "opt/fathom/venv").resolve()
    assert second != first
    assert (second / "constraints.txt").read_text().endswith("pins revised\n")
    assert (root / "opt/fathom/previous").resolve() == first
    _sh(DEPLOY / "install.sh", "--root", root, "--rollback")
    assert (root / "opt/fathom/venv").resolve() == first
    assert (root / "opt/fathom/previous").resolve() == second


def test_an_upgrade_that_rejects_the_config_does_not_switch(
        installed: tuple[Path, str], snapshot: Path, wheel: Path, tmp_path: Path) -> None:
    root, _out = installed
    current = (root / "opt/fathom/venv").resolve()
    conf = root / "etc/fathom/fathom.toml"
    good = conf.read_text()
    conf.write_text(good + "\n[observer]\nno_such_key = 1\n")
    try:
        result = _sh(_pin_bump(snapshot, tmp_path / "src"), "--root", root, "--wheel", wheel,
                     *INSTALL_OPTS, check=False)
        assert result.returncode == 1
        assert "observer.no_such_key: unknown key" in result.stderr
        assert "not switching" in result.stderr
        assert (root / "opt/fathom/venv").resolve() == current
    finally:
        conf.write_text(good)


def test_uninstall_keeps_config_and_state_unless_purged(
        installed: tuple[Path, str]) -> None:
    root, _out = installed
    (root / "var/lib/fathom/params.json").write_text("{}")
    _sh(DEPLOY / "uninstall.sh", "--root", root)
    assert not (root / "opt/fathom").exists()
    assert not (root / "etc/systemd/system/fathom.service").exists()
    assert not (root / "etc/systemd/system/multi-user.target.wants/fathom.service").exists()
    assert (root / "etc/fathom/fathom.toml").exists()
    assert (root / "var/lib/fathom/params.json").exists()
    _sh(DEPLOY / "uninstall.sh", "--root", root, "--purge")
    assert not (root / "etc/fathom").exists() and not (root / "var/lib/fathom").exists()
    if (root / "etc/passwd").exists():
        assert not re.search(r"^fathom:", (root / "etc/passwd").read_text(), re.M)


MDWE_PRELUDE = """
import ctypes, json, os, runpy, sys
PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN = 65, 1
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN, 0, 0, 0) != 0:
    sys.exit(77)
import mmap
try:
    mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
    sys.exit("W+X mapping was allowed: MDWE is not in force")
except PermissionError:
    pass
os.environ["MAVLINK20"] = "1"
import zenoh
from pymavlink.dialects.v20 import ardupilotmega
cfg = zenoh.Config()
cfg.insert_json5("scouting/multicast/enabled", "false")
cfg.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
zenoh.open(cfg).close()
ardupilotmega.MAVLink(None).heartbeat_encode(18, 8, 0, 0, 3).pack(ardupilotmega.MAVLink(None))
sys.argv = ["fathom", "gains", "--controller", "precise"]
runpy.run_module("service", run_name="__main__")
"""


def test_the_stack_runs_under_memory_deny_write_execute() -> None:
    """MemoryDenyWriteExecute=yes in the unit: numpy, scipy, python-control (LQR), pymavlink
    and zenoh must not need writable+executable memory. Checked with the kernel's own
    equivalent, prctl(PR_SET_MDWE) (Linux ≥ 6.3), which systemd's seccomp rule mirrors."""
    result = subprocess.run([sys.executable, "-c", MDWE_PRELUDE], capture_output=True,
                            text=True, timeout=300, cwd=REPO, check=False)
    if result.returncode == 77:
        pytest.skip("kernel without PR_SET_MDWE")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "poles" in result.stdout.lower()
