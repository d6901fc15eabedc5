"""Structured logging: native journal datagrams with FATHOM_* fields, logfmt lines elsewhere."""

from __future__ import annotations

import io
import logging
import socket
import struct
from collections.abc import Iterator
from pathlib import Path

import pytest
from unix_socket import bound_datagram_socket

from service.runtime import journal


def _parse_native(data: bytes) -> dict[str, str]:
    """Decode the journal's native protocol, including the binary form of multi-line values."""
    out: dict[str, str] = {}
    i = 0
    while i < len(data):
        nl = data.index(b"\n", i)
        line = data[i:nl]
        if b"=" in line:
            k, v = line.split(b"=", 1)
            out[k.decode()] = v.decode()
            i = nl + 1
        else:
            (size,) = struct.unpack("<Q", data[nl + 1:nl + 9])
            out[line.decode()] = data[nl + 9:nl + 9 + size].decode()
            i = nl + 9 + size + 1
    return out


@pytest.fixture
def journal_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    """A datagram socket standing in for /run/systemd/journal/socket."""
    path = str(tmp_path / "journal.sock")
    with bound_datagram_socket(path) as sock:
        try:
            yield sock, path
        finally:
            journal.shutdown()


def test_under_systemd_events_go_natively_with_fathom_fields(
        journal_socket: tuple[socket.socket, str]) -> None:
    sock, path = journal_socket
    stream = io.StringIO()
    log = journal.setup("info", environ={"INVOCATION_ID": "abc"}, journal_socket=path,
                        logs_dir="", stream=stream)
    journal.log_event(log, "failsafe", "depth breach: surfacing", severity=3,
                      depth_m=21.25, reason="max_depth")
    fields = _parse_native(sock.recv(65536))
    assert fields["MESSAGE"] == "depth breach: surfacing"
    assert fields["PRIORITY"] == "3"
    assert fields["SYSLOG_IDENTIFIER"] == "fathom"
    assert fields["FATHOM_EVENT"] == "failsafe"
    assert fields["FATHOM_DEPTH_M"] == "21.25"
    assert fields["FATHOM_REASON"] == "max_depth"
    assert fields["CODE_FILE"].endswith("test_journal.py")  # the caller, not log_event
    log.info("two\nlines")
    assert _parse_native(sock.recv(65536))["MESSAGE"] == "two\nlines"
    assert stream.getvalue() == ""  # no duplicate on stderr (systemd would store it twice)


def test_debug_is_filtered_until_the_level_is_reloaded(
        journal_socket: tuple[socket.socket, str]) -> None:
    sock, path = journal_socket
    log = journal.setup("info", environ={"JOURNAL_STREAM": "8:1"}, journal_socket=path,
                        logs_dir="", stream=io.StringIO())
    log.debug("hidden")
    journal.set_level("debug")
    log.debug("shown")
    fields = _parse_native(sock.recv(65536))
    assert (fields["MESSAGE"], fields["PRIORITY"]) == ("shown", "7")
    sock.setblocking(False)
    with pytest.raises(BlockingIOError):
        sock.recv(65536)  # "hidden" never left


def test_without_systemd_each_event_is_one_logfmt_line(tmp_path: Path) -> None:
    stream = io.StringIO()
    log = journal.setup("info", environ={}, journal_socket=str(tmp_path / "none"),
                        logs_dir="", stream=stream)
    try:
        journal.log_event(log, "engage", 'engaged "precise"', depth_m=3.0, armed=True)
        log.warning("plain")
    finally:
        journal.shutdown()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2
    assert " level=info event=engage " in lines[0]
    assert 'msg="engaged \\"precise\\""' in lines[0]
    assert lines[0].endswith("depth_m=3 armed=true")
    assert lines[1].startswith("ts=") and lines[1].endswith("level=warning msg=plain")


def test_a_missing_journal_socket_falls_back_to_stderr(tmp_path: Path) -> None:
    stream = io.StringIO()
    handler = journal.JournalHandler(path=str(tmp_path / "gone.sock"), fallback=stream)
    record = logging.LogRecord("fathom", logging.ERROR, __file__, 1, "lost %s", ("link",), None)
    handler.emit(record)
    handler.close()
    assert handler.dropped == 1
    assert "level=error msg=\"lost link\"" in stream.getvalue()


def test_logs_directory_gets_a_rotated_event_file(tmp_path: Path) -> None:
    logs = tmp_path / "log" / "fathom"
    log = journal.setup("info", environ={"LOGS_DIRECTORY": str(logs)},
                        journal_socket=str(tmp_path / "none"), stream=io.StringIO())
    journal.log_event(log, "start", "fathom run started", version="0.1.0")
    journal.shutdown()  # joins the writer thread
    text = (logs / journal.EVENT_LOG).read_text(encoding="utf-8")
    assert "event=start" in text and "version=0.1.0" in text


def test_priority_and_level_mappings_round_trip_the_syslog_scale() -> None:
    for severity in (2, 3, 4, 6, 7):
        assert journal.syslog_priority(journal.logging_level(severity)) == severity
    assert journal.field_name("depth-m") == "FATHOM_DEPTH_M"


def test_shutdown_hands_the_logger_back_to_the_root(tmp_path: Path) -> None:
    log = journal.setup("error", environ={}, journal_socket=str(tmp_path / "none"),
                        logs_dir="", stream=io.StringIO())
    assert not log.propagate
    journal.shutdown()
    assert log.propagate and log.handlers == [] and log.level == logging.NOTSET
