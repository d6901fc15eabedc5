"""Flight recorder: every MAVLink message in a `.tlog`, every control tick in a CSV beside it.

The `.tlog` is the format mavproxy/QGC write and `mavutil.mavlink_connection("x.tlog")` or
`mavlogdump.py` read: for each message an 8-byte big-endian timestamp (µs since the Unix
epoch), then the raw frame (`msg.get_msgbuf()`). The tick log is a CSV whose columns the
caller names once (the runtime documents them in `service/runtime/ticklog.py`); every rotated
file starts with the header.

Nothing here runs on the caller's path except a `put_nowait` on a bounded queue: a writer
thread batches, writes each batch with one `write()` on an unbuffered file (so a crash never
leaves half a record behind what the OS already has), flushes at least every
`FLUSH_INTERVAL_S`, rotates files by size and prunes old ones. A full queue drops the newest
item and counts it (`dropped`) instead of blocking the control loop.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import queue
import struct
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

FLUSH_INTERVAL_S = 0.5  # longest time a record waits in memory before reaching the OS
QUEUE_LIMIT = 20_000  # items queued before new ones are dropped (≈ 4 s of a 5 kmsg/s flood)
TLOG = "tlog"
TICKS = "ticks.csv"


@dataclass
class RecorderStats:
    """Counters the status/telemetry can show."""

    messages: int = 0  # tlog records written
    ticks: int = 0  # tick rows written
    dropped: int = 0  # items refused because the queue was full
    files: int = 0  # files opened (rotations + 1 per kind)
    errors: int = 0  # write failures (the recorder keeps trying with a new file)
    last_error: str = ""


def tlog_record(t_wall_s: float, frame: bytes) -> bytes:
    """One tlog record: big-endian µs timestamp then the frame bytes."""
    return struct.pack(">Q", int(t_wall_s * 1e6)) + bytes(frame)


def read_tlog(path: str | os.PathLike[str]) -> list[tuple[float, bytes]]:
    """Split a tlog into (timestamp s, frame bytes) by parsing frame lengths (no pymavlink).

    Stops at the first incomplete record, which is what a reader of a crashed file sees.
    """
    data = Path(path).read_bytes()
    out: list[tuple[float, bytes]] = []
    i = 0
    while i + 8 + 2 <= len(data):
        (us,) = struct.unpack_from(">Q", data, i)
        j = i + 8
        magic = data[j]
        if magic == 0xFD:  # MAVLink 2: len, incompat, compat, seq, sys, comp, id×3, payload, crc
            if j + 3 > len(data):
                break
            n = 10 + data[j + 1] + 2 + (13 if data[j + 2] & 0x01 else 0)
        elif magic == 0xFE:  # MAVLink 1
            n = 6 + data[j + 1] + 2
        else:
            break
        if j + n > len(data):
            break
        out.append((us / 1e6, data[j:j + n]))
        i = j + n
    return out


def session_files(directory: str | os.PathLike[str], session: str, kind: str) -> list[Path]:
    """The files of one recording session and kind (TLOG or TICKS), oldest first."""
    return sorted(Path(directory).glob(f"{session}.*.{kind}"))


class _RotatingFile:
    """One kind of output (tlog or tick CSV): numbered files, rotated by size, pruned."""

    def __init__(self, directory: Path, session: str, kind: str, max_bytes: int,
                 keep_files: int, header: bytes = b"") -> None:
        self.directory, self.session, self.kind = directory, session, kind
        self.max_bytes, self.keep_files, self.header = max_bytes, keep_files, header
        self.index = -1
        self.size = 0
        self.fh: io.RawIOBase | None = None
        self.path: Path | None = None
        self.opened = 0

    def _open_next(self) -> None:
        self.close()
        self.index += 1
        self.path = self.directory / f"{self.session}.{self.index:03d}.{self.kind}"
        fh = open(self.path, "ab", buffering=0)  # noqa: SIM115 - lives across calls
        assert isinstance(fh, io.RawIOBase)
        self.fh = fh
        self.size = self.path.stat().st_size
        self.opened += 1
        if self.header and self.size == 0:
            self._write_all(self.header)
        self._prune()

    def _write_all(self, data: bytes) -> None:
        assert self.fh is not None
        view = memoryview(data)
        while view:
            n = self.fh.write(view)
            if n is None:  # pragma: no cover - only non-blocking files return None
                continue
            view = view[n:]
        self.size += len(data)

    def _prune(self) -> None:
        """Delete the oldest files of this kind beyond `keep_files` (all sessions)."""
        files = sorted(self.directory.glob(f"*.{self.kind}"), key=lambda p: p.stat().st_mtime)
        for old in files[:-self.keep_files]:
            if old != self.path:
                with contextlib.suppress(OSError):
                    old.unlink()

    def write(self, records: Sequence[bytes]) -> None:
        """Append records, rotating before a record that would cross `max_bytes`."""
        if self.fh is None:
            self._open_next()
        batch: list[bytes] = []
        batch_size = 0
        for rec in records:
            used = self.size + batch_size
            if used > len(self.header) and used + len(rec) > self.max_bytes:
                if batch:
                    self._write_all(b"".join(batch))
                    batch, batch_size = [], 0
                self._open_next()
            batch.append(rec)
            batch_size += len(rec)
        if batch:
            self._write_all(b"".join(batch))

    def flush(self) -> None:
        """Push what the OS holds towards the disk (fsync; the data is already in the OS)."""
        if self.fh is not None:
            with contextlib.suppress(OSError):
                os.fsync(self.fh.fileno())

    def close(self) -> None:
        """Close the current file (the next write opens a new one)."""
        if self.fh is not None:
            with contextlib.suppress(OSError):
                self.fh.close()
            self.fh = None


class FlightRecorder:
    """The recorder of one service run: `message()` and `tick()` are cheap and never block."""

    def __init__(self, directory: str | os.PathLike[str], columns: Sequence[str],
                 max_bytes: int = 50_000_000, keep_files: int = 20,
                 session: str | None = None, fsync_interval_s: float = 5.0) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.session = session or time.strftime("fathom-%Y%m%d-%H%M%S", time.gmtime())
        self.columns = tuple(columns)
        self.stats = RecorderStats()
        self._queue: queue.Queue[tuple[str, object] | None] = queue.Queue(QUEUE_LIMIT)
        self._tlog = _RotatingFile(self.directory, self.session, TLOG, max_bytes, keep_files)
        self._ticks = _RotatingFile(self.directory, self.session, TICKS, max_bytes, keep_files,
                                    header=self._csv_line(self.columns))
        self._fsync_interval = fsync_interval_s
        self._thread = threading.Thread(target=self._run, name="fathom-recorder", daemon=True)
        self._closed = False
        self._thread.start()

    # -- the caller's side (the asyncio loop) ---------------------------------------------
    def _put(self, item: tuple[str, object]) -> None:
        if self._closed:
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.stats.dropped += 1

    def message(self, frame: bytes, t_wall_s: float | None = None) -> None:
        """Record one MAVLink frame (received or sent) at wall time `t_wall_s` (now if None)."""
        self._put((TLOG, tlog_record(time.time() if t_wall_s is None else t_wall_s, frame)))

    def tick(self, row: Mapping[str, object] | Sequence[object]) -> None:
        """Record one tick row (a mapping by column name, or values in column order)."""
        self._put((TICKS, row))

    def close(self, timeout: float = 5.0) -> None:
        """Write what is queued, flush and close the files (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(queue.Full):
            self._queue.put(None, timeout=timeout)
        self._thread.join(timeout)

    @property
    def tlog_path(self) -> Path | None:
        """The tlog file being written (None before the first message)."""
        return self._tlog.path

    @property
    def ticks_path(self) -> Path | None:
        """The tick CSV being written (None before the first tick)."""
        return self._ticks.path

    # -- the writer thread ------------------------------------------------------------------
    @staticmethod
    def _csv_line(values: Iterable[object]) -> bytes:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(values)
        return buf.getvalue().encode("utf-8")

    def _row(self, row: object) -> bytes:
        if isinstance(row, Mapping):
            values: Iterable[object] = (_cell(row.get(c)) for c in self.columns)
        else:
            assert isinstance(row, Sequence)
            values = (_cell(v) for v in row)
        return self._csv_line(values)

    def _run(self) -> None:
        last_fsync = time.monotonic()
        stop = False
        while not stop:
            try:
                first = self._queue.get(timeout=FLUSH_INTERVAL_S)
            except queue.Empty:
                first = ("", b"")
            items = [first]
            while len(items) < 5000:
                try:
                    items.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            tlog: list[bytes] = []
            ticks: list[bytes] = []
            for item in items:
                if item is None:
                    stop = True
                    continue
                kind, payload = item
                if kind == TLOG:
                    assert isinstance(payload, bytes)
                    tlog.append(payload)
                elif kind == TICKS:
                    try:
                        ticks.append(self._row(payload))
                    except (TypeError, ValueError, AssertionError) as exc:
                        self._error(exc)
            self._write(self._tlog, tlog)
            self._write(self._ticks, ticks)
            self.stats.messages += len(tlog)
            self.stats.ticks += len(ticks)
            if stop or time.monotonic() - last_fsync > self._fsync_interval:
                self._tlog.flush()
                self._ticks.flush()
                last_fsync = time.monotonic()
        self._tlog.close()
        self._ticks.close()

    def _write(self, out: _RotatingFile, records: list[bytes]) -> None:
        if not records:
            return
        try:
            out.write(records)
        except OSError as exc:
            self._error(exc)
            out.close()
        self.stats.files = self._tlog.opened + self._ticks.opened

    def _error(self, exc: BaseException) -> None:
        self.stats.errors += 1
        self.stats.last_error = f"{type(exc).__name__}: {exc}"


def _cell(value: object) -> object:
    """A CSV cell: None empty, floats with enough digits, bools as 0/1."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return format(value, ".9g") if abs(value) < 1e6 else format(value, ".6f")
    return value
