"""`fathom console` always ends on Ctrl-C: a zenoh close that does not return is bounded and
the recording still closed; SIGINT works even when inherited ignored (a background job)."""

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


def test_sigint_and_sigterm_interrupt_even_when_sigint_was_inherited_ignored() -> None:
    import signal
    before = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # what a background job's shell does
        cli._stop_on_signals()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with pytest.raises(KeyboardInterrupt):
                signal.raise_signal(sig)
    finally:
        signal.signal(signal.SIGINT, before[0])
        signal.signal(signal.SIGTERM, before[1])
