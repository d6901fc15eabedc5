"""Structured logging for `fathom run`: one event per line with fields, to the journal natively.

Three sinks, all stdlib:
- under systemd (the journal socket exists and `$INVOCATION_ID`/`$JOURNAL_STREAM` say systemd
  started us) records go over the native journal protocol (`systemd.journal-fields(7)`), so
  `journalctl -u fathom FATHOM_EVENT=failsafe` filters on our own fields;
- otherwise each record is one `logfmt` line on stderr (`ts=… level=… event=… msg="…" k=v`),
  which is also what the journal stores if the native socket is unusable;
- with a logs directory (`$LOGS_DIRECTORY`, systemd's `LogsDirectory=`) the same logfmt lines
  go to a size-rotated `events.log` through a queue, written by a background thread: many
  companion computers keep the journal in RAM only, and a file write never runs on the tick.

A logging call never raises into the control loop: a full or missing socket drops the record
to stderr instead.
"""

from __future__ import annotations

import atexit
import logging
import logging.handlers
import os
import queue
import re
import socket
import struct
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

JOURNAL_SOCKET = "/run/systemd/journal/socket"
LOGGER_NAME = "fathom"
EVENT_LOG = "events.log"

LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
          "error": logging.ERROR}

_BARE = re.compile(r"^[A-Za-z0-9_.:/@+\-]+$")
_FIELD = re.compile(r"[^A-Z0-9_]")


def syslog_priority(levelno: int) -> int:
    """The syslog priority (0 emerg … 7 debug) the journal stores for a logging level."""
    if levelno >= logging.CRITICAL:
        return 2
    if levelno >= logging.ERROR:
        return 3
    if levelno >= logging.WARNING:
        return 4
    if levelno >= logging.INFO:
        return 6
    return 7


def logging_level(severity: int) -> int:
    """The logging level of a syslog severity (the core's `Event.severity`)."""
    if severity <= 2:
        return logging.CRITICAL
    if severity == 3:
        return logging.ERROR
    if severity == 4:
        return logging.WARNING
    if severity <= 6:
        return logging.INFO
    return logging.DEBUG


def field_name(key: str) -> str:
    """A journal field name for a structured key: `depth_m` → `FATHOM_DEPTH_M`."""
    name = _FIELD.sub("_", key.upper())
    return ("FATHOM_" + name)[:64]


def _fields_of(record: logging.LogRecord) -> dict[str, object]:
    fields = getattr(record, "fields", None)
    return dict(fields) if isinstance(fields, Mapping) else {}


def _text(value: object) -> str:
    """A field value as text: floats to 6 significant digits, booleans lower case."""
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def _logfmt_value(value: object) -> str:
    text = _text(value)
    if text and _BARE.match(text):
        return text
    escaped = text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
    return f'"{escaped}"'


class LogfmtFormatter(logging.Formatter):
    """One record → one `key=value` line: ts, level, event, msg, then the record's fields."""

    def format(self, record: logging.LogRecord) -> str:
        """The record as one logfmt line (newlines in values are escaped)."""
        ts = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
        parts = [f"ts={ts}.{int(record.msecs):03d}Z", f"level={record.levelname.lower()}"]
        event = getattr(record, "event", None)
        if event:
            parts.append(f"event={_logfmt_value(event)}")
        parts.append(f"msg={_logfmt_value(record.getMessage())}")
        parts.extend(f"{k}={_logfmt_value(v)}" for k, v in _fields_of(record).items())
        if record.exc_info:
            parts.append(f"exc={_logfmt_value(self.formatException(record.exc_info))}")
        return " ".join(parts)


def _encode_field(name: str, value: str) -> bytes:
    """One field in the journal's native format (binary-safe form for multi-line values)."""
    data = value.encode("utf-8", "replace")
    key = name.encode()
    if b"\n" in data:
        return key + b"\n" + struct.pack("<Q", len(data)) + data + b"\n"
    return key + b"=" + data + b"\n"


class JournalHandler(logging.Handler):
    """Sends each record as one datagram over the native journal protocol."""

    MAX_DATAGRAM = 64 * 1024  # larger payloads would need memfd passing; we truncate instead

    def __init__(self, identifier: str = LOGGER_NAME, path: str = JOURNAL_SOCKET,
                 fallback: TextIO | None = None) -> None:
        super().__init__()
        self.identifier = identifier
        self.path = path
        self.fallback = fallback
        self.dropped = 0
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self._sock.setblocking(False)
        self._logfmt = LogfmtFormatter()

    def payload(self, record: logging.LogRecord) -> bytes:
        """The datagram for a record: MESSAGE, PRIORITY, identity, code location, fields."""
        message = record.getMessage()
        if record.exc_info:
            message += "\n" + self._logfmt.formatException(record.exc_info)
        fields = {
            "MESSAGE": message,
            "PRIORITY": str(syslog_priority(record.levelno)),
            "SYSLOG_IDENTIFIER": self.identifier,
            "LOGGER": record.name,
            "CODE_FILE": record.pathname,
            "CODE_LINE": str(record.lineno),
            "CODE_FUNC": record.funcName,
        }
        event = getattr(record, "event", None)
        if event:
            fields["FATHOM_EVENT"] = str(event)
        for k, v in _fields_of(record).items():
            fields[field_name(k)] = _text(v)
        data = b"".join(_encode_field(k, v) for k, v in fields.items())
        if len(data) > self.MAX_DATAGRAM:
            fields["MESSAGE"] = message[: self.MAX_DATAGRAM // 2] + " …(truncated)"
            data = b"".join(_encode_field(k, v) for k, v in fields.items())[: self.MAX_DATAGRAM]
        return data

    def emit(self, record: logging.LogRecord) -> None:
        """Send the record; on failure write its logfmt line to the fallback stream."""
        try:
            self._sock.sendto(self.payload(record), self.path)
        except Exception:
            self.dropped += 1
            if self.fallback is not None:
                try:
                    self.fallback.write(self._logfmt.format(record) + "\n")
                    self.fallback.flush()
                except Exception:
                    self.handleError(record)

    def close(self) -> None:
        """Close the socket with the handler."""
        self._sock.close()
        super().close()


def under_systemd(environ: Mapping[str, str], journal_socket: str) -> bool:
    """True when systemd started us and the native journal socket is there."""
    started = bool(environ.get("INVOCATION_ID") or environ.get("JOURNAL_STREAM"))
    return started and Path(journal_socket).is_socket()


class _Logs:
    """The handlers `setup` installed, so a second call (or `shutdown`) replaces them."""

    handlers: list[logging.Handler] = []  # noqa: RUF012 - module-level registry
    listener: logging.handlers.QueueListener | None = None
    at_exit = False  # shutdown() registered, so the last records reach events.log


def setup(level: str = "info", *, identifier: str = LOGGER_NAME,
          environ: Mapping[str, str] | None = None, journal_socket: str = JOURNAL_SOCKET,
          logs_dir: str | None = None, stream: TextIO | None = None,
          max_bytes: int = 5_000_000, backups: int = 5) -> logging.Logger:
    """Configure the `fathom` logger for this process and return it (idempotent).

    `logs_dir` defaults to `$LOGS_DIRECTORY` (systemd's `LogsDirectory=`); empty: no file.
    """
    env = os.environ if environ is None else environ
    out = sys.stderr if stream is None else stream
    shutdown()
    logger = logging.getLogger(LOGGER_NAME)
    logger.setLevel(LEVELS.get(level, logging.INFO))
    logger.propagate = False
    handlers: list[logging.Handler] = []
    if under_systemd(env, journal_socket):
        handlers.append(JournalHandler(identifier, journal_socket, fallback=out))
    else:
        console = logging.StreamHandler(out)
        console.setFormatter(LogfmtFormatter())
        handlers.append(console)
    logger.handlers = list(handlers)
    _Logs.handlers = handlers
    directory = env.get("LOGS_DIRECTORY", "").split(":")[0] if logs_dir is None else logs_dir
    if directory:
        try:
            Path(directory).mkdir(parents=True, exist_ok=True)
            rotating = logging.handlers.RotatingFileHandler(
                Path(directory) / EVENT_LOG, maxBytes=max_bytes, backupCount=backups,
                encoding="utf-8")
        except OSError as exc:
            log_event(logger, "log_file_unavailable", f"cannot write {directory}: {exc}",
                      severity=4)
        else:
            rotating.setFormatter(LogfmtFormatter())
            q: queue.SimpleQueue[logging.LogRecord] = queue.SimpleQueue()
            _Logs.listener = logging.handlers.QueueListener(q, rotating)
            _Logs.listener.start()
            if not _Logs.at_exit:
                atexit.register(shutdown)
                _Logs.at_exit = True
            to_file = logging.handlers.QueueHandler(q)
            handlers.append(to_file)
            logger.addHandler(to_file)
    return logger


def set_level(level: str) -> None:
    """Change the level in flight (a reload of `service.log_level`)."""
    logging.getLogger(LOGGER_NAME).setLevel(LEVELS.get(level, logging.INFO))


def shutdown() -> None:
    """Flush and remove what `setup` installed (the file writer thread is joined); the
    `fathom` logger propagates to the root logger again, as before `setup`."""
    logger = logging.getLogger(LOGGER_NAME)
    if not _Logs.handlers and _Logs.listener is None:
        return
    logger.propagate = True
    logger.setLevel(logging.NOTSET)
    if _Logs.listener is not None:
        _Logs.listener.stop()
        for h in _Logs.listener.handlers:
            h.close()
        _Logs.listener = None
    for h in _Logs.handlers:
        logger.removeHandler(h)
        h.close()
    _Logs.handlers = []


def log_event(logger: logging.Logger, event: str, text: str, severity: int = 6,
              **fields: Any) -> None:
    """Log one structured event: a code (`FATHOM_EVENT`), a message and typed fields.

    `severity` is syslog's (the control core's `Event.severity`): 3 error, 4 warning, 6 info.
    """
    logger.log(logging_level(severity), text, extra={"event": event, "fields": fields},
               stacklevel=2)
