"""`fathom identify --manoeuvre`'s link side: an autopilot booted long ago (ArduSub sends
HEARTBEATs before any `time_boot_ms`, then a stamp of 13.5 s) is not taken for a lost one; a
dead or silent URL is one line, exit 1, and no file; SIGTERM ends any wait at once with the
release line (issues #15, #16)."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import wait_for

from config.load import with_overrides
from config.settings import Settings
from config.types import Reason
from protocol.mavlink.dialect import mavlink2
from service.core.excitation import ExcitationPlan
from service.offline import manoeuvre
from service.offline.manoeuvre import DeferredLog, Manoeuvre

BOOT_S = 13.5  # ArduSub's boot time when the tool connected (issue #16)


class FakeLink:
    """What the manoeuvre sends through: collected, never on a wire."""

    def __init__(self) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.sent: list[Any] = []

    def send(self, msg: Any) -> None:
        self.sent.append(msg)

    def send_as(self, msg: Any, source_system: int, source_component: int) -> None:
        self.sent.append(msg)


class FakeAutopilot:
    """The autopilot's messages as the link would hand them over (parsed frames)."""

    def __init__(self, settings: Settings) -> None:
        mav = settings.mavlink
        self._tx = mavlink2.MAVLink(None, srcSystem=mav.system_id,
                                    srcComponent=mav.autopilot_component_id)
        self._rx = mavlink2.MAVLink(None)

    def _wire(self, msg: Any) -> Any:
        out = self._rx.parse_buffer(msg.pack(self._tx))
        assert out and len(out) == 1
        return out[0]

    def heartbeat(self) -> Any:
        return self._wire(self._tx.heartbeat_encode(
            mavlink2.MAV_TYPE_SUBMARINE, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
            mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            19, mavlink2.MAV_STATE_ACTIVE))

    def depth(self, boot_s: float, depth_m: float) -> Any:
        return self._wire(self._tx.global_position_int_encode(
            int(boot_s * 1000), 0, 0, 0, int(-depth_m * 1000), 0, 0, 0, 0))

    def attitude(self, boot_s: float) -> Any:
        return self._wire(self._tx.attitude_encode(int(boot_s * 1000), 0, 0, 0, 0, 0, 0))


@pytest.fixture
def wall(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[float]]:
    """The manoeuvre's monotonic clock, stepped by the test (the module's own `time`)."""
    now = [1000.0]
    fake = types.SimpleNamespace(monotonic=lambda: now[0], strftime=time.strftime,
                                 gmtime=time.gmtime)
    monkeypatch.setattr(manoeuvre, "time", fake)
    yield now


def test_an_autopilot_booted_long_ago_is_not_lost(wall: list[float], tmp_path: Path) -> None:
    settings = with_overrides(Settings(), {"mavlink.depth_source": "global_position"})
    log = DeferredLog(tmp_path / "trial.tlog")
    m = Manoeuvre(settings, ExcitationPlan(duration_s=60.0), log, 1013.25)
    link = FakeLink()
    m.link = link  # type: ignore[assignment]
    ap = FakeAutopilot(settings)
    for _ in range(2):  # ArduSub: heartbeats before any stamped message
        m.on_message(ap.heartbeat())
        wall[0] += 1.0
    assert m.heard and link.sent, "the first heartbeat asks for the stamped streams"
    assert m.decoder.last_heartbeat_t is None, "no time on the autopilot's clock yet"
    boot, engaged_at = BOOT_S, None
    lost: list[float] = []
    timeout = settings.safety.autopilot_timeout_s
    for i in range(60):  # 6 s of 10 Hz streams, heartbeats at 1 Hz, the core at 10 Hz
        m.on_message(ap.attitude(boot))
        m.on_message(ap.depth(boot, 3.0))
        if i % 10 == 5:
            m.on_message(ap.heartbeat())
        wall[0] += 0.1
        if m.decoder.last_heartbeat_t is None:
            continue  # the run's wait: the core ticks from the first stamped heartbeat on
        command, _, now = m._tick()
        if command.reasons & Reason.AUTOPILOT_LOST:
            lost.append(now)
        if engaged_at is None and m.core.engage(now, m.decoder.view()) is None:
            engaged_at = now
        boot += 0.1
    assert not lost, f"the core took the autopilot for lost at {lost}"
    assert engaged_at is not None and engaged_at < BOOT_S + timeout
    assert m.decoder.last_heartbeat_t is not None and \
        m.decoder.last_heartbeat_t > BOOT_S  # stamped on the autopilot's clock
    assert not log.opened  # (the run opens it once heard; this test never does)


def test_the_log_is_created_only_once_the_autopilot_is_heard(tmp_path: Path) -> None:
    log = DeferredLog(tmp_path / "trial.tlog")
    log.write(b"held")
    assert not log.path.exists() and not log.opened
    log.open()
    log.write(b" then written")
    log.close()
    assert log.path.read_bytes() == b"held then written"
    unheard = DeferredLog(tmp_path / "never.tlog")
    unheard.write(b"x")
    unheard.close()
    assert not unheard.path.exists()


def _identify(tmp_path: Path, url: str, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "service", "identify", "trial.tlog", "--manoeuvre", url,
         *extra], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture
def silent_udp() -> Iterator[int]:
    """A UDP port that is bound and never answers."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        yield int(s.getsockname()[1])


def test_a_silent_url_is_one_line_exit_1_and_no_file(tmp_path: Path, silent_udp: int) -> None:
    url = f"udpout:127.0.0.1:{silent_udp}"
    proc = _identify(tmp_path, url, "--wait", "2")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, (out, err)
    assert err.strip().splitlines() == [
        f"fathom identify: autopilot URL: no heartbeat from {url} within 2 s"], err
    assert "Traceback" not in out + err
    assert list(tmp_path.iterdir()) == [], "no log left behind"


def test_sigterm_while_waiting_releases_at_once(tmp_path: Path, silent_udp: int) -> None:
    proc = _identify(tmp_path, f"udpout:127.0.0.1:{silent_udp}", "--wait", "600")
    try:
        wait_for(lambda: _waiting(proc), 120, "the manoeuvre to wait for its autopilot")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)  # the wait is 600 s: prompt, or it hangs
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, (out, err)
    assert out.strip().splitlines()[-1] == (
        "manoeuvre: interrupted after 0 commands, 0 band turns; channel released; "
        "no log written"), out
    assert "Traceback" not in out + err
    assert list(tmp_path.iterdir()) == []


def _waiting(proc: subprocess.Popen[str]) -> bool:
    """The process has its UDP link open, so it is in the heartbeat wait (its signal handlers
    are installed before the link opens)."""
    assert proc.poll() is None, proc.communicate()
    try:
        udp = {line.split()[9] for line in
               Path(f"/proc/{proc.pid}/net/udp").read_text().splitlines()[1:]}
        links = [str(p.readlink()) for p in Path(f"/proc/{proc.pid}/fd").iterdir()]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return any(link.removeprefix("socket:[").removesuffix("]") in udp for link in links
               if link.startswith("socket:["))
