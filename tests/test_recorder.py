"""Flight recorder: tlogs readable by pymavlink, tick CSVs, rotation, crash safety."""

from __future__ import annotations

import csv
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

from conftest import wait_for

from protocol.mavlink.dialect import mavlink2, mavutil
from protocol.recorder import TICKS, TLOG, FlightRecorder, read_tlog, session_files

ROOT = Path(__file__).resolve().parents[1]


def _encoder() -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    return mav


def _frames(n: int) -> list[bytes]:
    mav = _encoder()
    out = []
    for i in range(n):
        msg = mav.scaled_pressure2_encode(i, 1013.25 + i * 0.01, 0.0, 2000)
        out.append(bytes(msg.pack(mav)))
    return out


def test_tlog_readable_by_mavutil_with_timestamps(tmp_path: Path) -> None:
    rec = FlightRecorder(tmp_path, ["time_s", "depth_m"], session="s1")
    frames = _frames(50)
    t0 = 1_800_000_000.0
    for i, f in enumerate(frames):
        rec.message(f, t0 + i * 0.1)
    rec.tick({"time_s": 1.5, "depth_m": 2.25})
    rec.tick([2.0, None])
    rec.close()
    [tlog] = session_files(tmp_path, "s1", TLOG)
    conn = mavutil.mavlink_connection(str(tlog))
    got = []
    while (m := conn.recv_match(blocking=False)) is not None:
        got.append((m.get_type(), m._timestamp, m.time_boot_ms))
    assert [g[2] for g in got] == list(range(50))
    assert all(g[0] == "SCALED_PRESSURE2" for g in got)
    assert abs(got[10][1] - (t0 + 1.0)) < 1e-3
    [ticks] = session_files(tmp_path, "s1", TICKS)
    rows = list(csv.reader(ticks.open()))
    assert rows == [["time_s", "depth_m"], ["1.5", "2.25"], ["2", ""]]
    assert rec.stats.messages == 50 and rec.stats.ticks == 2 and rec.stats.dropped == 0


def test_rotation_by_size_keeps_whole_records_and_prunes(tmp_path: Path) -> None:
    frames = _frames(400)
    rec = FlightRecorder(tmp_path, ["a"], max_bytes=2000, keep_files=3, session="rot")
    for f in frames:
        rec.message(f, 1.0)
    rec.close()
    files = session_files(tmp_path, "rot", TLOG)
    assert len(files) == 3  # pruned to keep_files
    for p in files:
        assert p.stat().st_size <= 2000
        records = read_tlog(p)
        assert sum(8 + len(fr) for _, fr in records) == p.stat().st_size  # no torn record
    # the kept files are the newest: the last frame written is in the last file
    assert read_tlog(files[-1])[-1][1] == frames[-1]
    assert rec.stats.files > 3


def test_tick_csv_rotation_repeats_the_header(tmp_path: Path) -> None:
    rec = FlightRecorder(tmp_path, ["time_s", "x"], max_bytes=200, keep_files=100,
                         session="hdr")
    for i in range(100):
        rec.tick({"time_s": float(i), "x": i})
    rec.close()
    files = session_files(tmp_path, "hdr", TICKS)
    assert len(files) > 2
    times = []
    for p in files:
        rows = list(csv.reader(p.open()))
        assert rows[0] == ["time_s", "x"]
        times += [float(r[0]) for r in rows[1:]]
    assert times == [float(i) for i in range(100)]


def test_full_queue_drops_and_counts_instead_of_blocking(tmp_path: Path) -> None:
    rec = FlightRecorder(tmp_path, ["a"], session="q")
    release = threading.Event()
    rec._tlog.write = lambda records: release.wait(30)  # type: ignore[method-assign]
    rec._queue.maxsize = 5  # a slow disk and a short queue
    frames = _frames(106)
    rec.message(frames[0])
    # the writer took the first frame and is stuck writing it
    wait_for(rec._queue.empty, 30, "the writer to take the first frame", step=0.01)
    for f in frames[1:]:
        rec.message(f)  # never blocks: 5 queued, the rest dropped
    assert rec.stats.dropped == 100
    release.set()
    rec.close()


def _tlog_count(directory: Path) -> int:
    """Whole frames in the crash session's tlog as it is on disk now."""
    files = session_files(directory, "crash", TLOG)
    return len(list(read_tlog(files[0]))) if files else 0


def _tick_lines(directory: Path) -> int:
    files = session_files(directory, "crash", TICKS)
    return len(files[0].read_text().splitlines()) if files else 0


def test_a_killed_writer_leaves_readable_files(tmp_path: Path) -> None:
    script = textwrap.dedent(f"""
        import os, sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from protocol.mavlink.dialect import mavlink2 as m
        from protocol.recorder import FlightRecorder
        mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
        rec = FlightRecorder({str(tmp_path)!r}, ["time_s"], session="crash")
        i = 0
        while True:
            msg = mav.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0)
            rec.message(bytes(msg.pack(mav)))
            rec.tick([float(i)])
            i += 1
            if i == 200:
                print("ok", flush=True)
            time.sleep(0.001)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ok"
        # the periodic flush (not an exit) puts the first 200 of each on disk
        wait_for(lambda: _tlog_count(tmp_path) >= 200 and _tick_lines(tmp_path) > 200, 30,
                 "200 frames and ticks flushed to disk", step=0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    [tlog] = session_files(tmp_path, "crash", TLOG)
    conn = mavutil.mavlink_connection(str(tlog))
    boots = []
    while (m := conn.recv_match(blocking=False)) is not None:
        boots.append(m.time_boot_ms)
    assert len(boots) >= 200 and boots == list(range(len(boots)))
    [ticks] = session_files(tmp_path, "crash", TICKS)
    lines = ticks.read_text().splitlines()
    assert lines[0] == "time_s" and len(lines) > 200
    assert [float(x) for x in lines[1:]] == [float(i) for i in range(len(lines) - 1)]
