"""Reference-profile files for `fathom gcs profile upload`: CSV of time and value, or QGC WPL.

CSV: rows `time_s,value[,frame]` (a header line is allowed; frame `depth` (default) or
`altitude`): at time t the reference steps to value. Each row becomes one mission item whose
hold time is the gap to the next row (the last row's is `last_hold_s`, 0: its value stays
the target after the end anyway); the vehicle holds each value that long *after* reaching
it, so the run takes longer than the file's timeline by the travel times. A `.waypoints`
file (QGroundControl / Mission Planner "QGC WPL 110", tab separated) is sent as it is; a
CSV goes up behind a home item at seq 0 (the ArduPilot convention).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from config.schema import ConfigError
from protocol.mavlink.dialect import (
    MAV_CMD_NAV_LOITER_TIME,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_TERRAIN_ALT,
    MAV_FRAME_LOCAL_NED,
)
from protocol.mavlink.mission import WireItem

HOME = WireItem(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, 0.0, 0, 0, 0.0, 1, home=True)


def _bad(path: str, line: int, why: str) -> ConfigError:
    return ConfigError(f"{path}:{line}: {why}")


def parse_csv(text: str, path: str = "<csv>", last_hold_s: float = 0.0) -> list[WireItem]:
    """Mission items (home first) from a time,value[,frame] CSV."""
    rows: list[tuple[int, float, float, str]] = []
    for n, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c.strip() for c in row]
        if not cells or not cells[0] or cells[0].startswith("#"):
            continue
        try:
            t, value = float(cells[0]), float(cells[1])
        except (ValueError, IndexError):
            if not rows and n == 1:
                continue  # a header
            raise _bad(path, n, f"expected time,value[,frame]; got {','.join(cells)!r}") \
                from None
        frame = cells[2].lower() if len(cells) > 2 and cells[2] else "depth"
        if frame not in ("depth", "altitude"):
            raise _bad(path, n, f"frame {frame!r}: expected depth or altitude")
        if rows and t <= rows[-1][1]:
            raise _bad(path, n, f"time {t:g} is not after {rows[-1][1]:g}")
        rows.append((n, t, value, frame))
    if not rows:
        raise ConfigError(f"{path}: no profile rows")
    items = [HOME]
    for i, (_, t, value, frame) in enumerate(rows):
        hold = rows[i + 1][1] - t if i + 1 < len(rows) else last_hold_s
        mav_frame = MAV_FRAME_LOCAL_NED if frame == "depth" else MAV_FRAME_GLOBAL_TERRAIN_ALT
        items.append(WireItem(i + 1, mav_frame, MAV_CMD_NAV_LOITER_TIME, hold, 0, 0, value))
    return items


def parse_waypoints(text: str, path: str = "<waypoints>") -> list[WireItem]:
    """Mission items from a QGC WPL 110 file (seq, current, frame, command, p1–p4, x, y, z,
    autocontinue)."""
    lines = text.splitlines()
    if not lines or not lines[0].startswith("QGC WPL"):
        raise ConfigError(f"{path}:1: not a QGC WPL file (first line must be 'QGC WPL 110')")
    items: list[WireItem] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        f = line.split()
        if len(f) != 12:
            raise _bad(path, n, f"expected 12 fields, got {len(f)}")
        try:
            seq, frame, command = int(f[0]), int(f[2]), int(f[3])
            p1, x, y, z = float(f[4]), float(f[8]), float(f[9]), float(f[10])
            auto = int(f[11])
        except ValueError:
            raise _bad(path, n, "a field is not a number") from None
        if seq != len(items):
            raise _bad(path, n, f"item {seq} out of order (expected {len(items)})")
        is_home = seq == 0 and frame == MAV_FRAME_GLOBAL
        items.append(WireItem(seq, frame, command, p1, int(x * 1e7), int(y * 1e7), z, auto,
                              home=is_home))
    if not items:
        raise ConfigError(f"{path}: no items")
    return items


def load_profile(path: str) -> list[WireItem]:
    """Mission items from a profile file, by its content (QGC WPL) or as CSV."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    if text.startswith("QGC WPL"):
        return parse_waypoints(text, path)
    return parse_csv(text, path)
