"""`fathom console` always ends on Ctrl-C: a zenoh close that hangs (seen in CI when the
vehicle had just gone and a reconnect was under way) is bounded, the recording still closed."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from service.console import cli
from service.console.subscriber import Recording


class HangingSession:
    """A subscriber whose close never returns, like a zenoh session stuck reconnecting."""

    def __init__(self) -> None:
        self.entered = threading.Event()

    def close(self) -> None:
        self.entered.set()
        threading.Event().wait()


class ClosingSession:
    """A subscriber that closes at once."""

    closed = False

    def close(self) -> None:
        self.closed = True


def test_a_hanging_close_is_bounded_and_the_recording_is_closed(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cli, "CLOSE_TIMEOUT_S", 0.2)
    rec = Recording(str(tmp_path / "rec.jsonl"))
    rec.write("event", "medusa", {"seq": 0})
    sub = HangingSession()
    assert cli._shutdown(sub, rec) is False  # type: ignore[arg-type]
    assert sub.entered.is_set()
    rec.write("event", "medusa", {"seq": 1})  # a late callback: dropped, no error
    assert (tmp_path / "rec.jsonl").read_text().count("\n") == 1


def test_a_normal_close_reports_clean(tmp_path: Path) -> None:
    rec = Recording(str(tmp_path / "rec.jsonl"))
    sub = ClosingSession()
    assert cli._shutdown(sub, rec) is True  # type: ignore[arg-type]
    assert sub.closed
