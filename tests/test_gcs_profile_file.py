"""Profile files of `fathom gcs profile upload`: CSV time,value[,frame] and QGC WPL 110."""

from __future__ import annotations

from pathlib import Path

import pytest

from config.schema import ConfigError
from protocol.mavlink import dialect
from protocol.mavlink import mission as m
from service.gcs.profile_file import load_profile, parse_csv, parse_waypoints


def test_csv_rows_become_items_behind_a_home_item_with_holds_from_the_time_gaps() -> None:
    items = parse_csv("time,value\n0,1.5\n10,2.5,depth\n25,4,altitude\n")
    assert items[0].home and items[0].seq == 0 and items[0].frame == dialect.MAV_FRAME_GLOBAL
    body = items[1:]
    assert [(i.seq, i.frame, i.command, i.z, i.param1) for i in body] == [
        (1, dialect.MAV_FRAME_LOCAL_NED, dialect.MAV_CMD_NAV_LOITER_TIME, 1.5, 10.0),
        (2, dialect.MAV_FRAME_LOCAL_NED, dialect.MAV_CMD_NAV_LOITER_TIME, 2.5, 15.0),
        (3, dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT, dialect.MAV_CMD_NAV_LOITER_TIME, 4.0, 0.0)]
    assert m.profile_items(items) == [("depth", 1.5, 10.0), ("depth", 2.5, 15.0),
                                      ("altitude", 4.0, 0.0)]


@pytest.mark.parametrize(("text", "message"), [
    ("0,1\n0,2\n", "time 0 is not after 0"),
    ("0,1\n5,x\n", "expected time,value"),
    ("0,1,sideways\n", "frame 'sideways'"),
    ("time,value\n", "no profile rows"),
])
def test_bad_csv_rows_are_config_errors_naming_the_line(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_csv(text, "p.csv")


def test_waypoints_are_sent_as_they_are_with_the_home_item_recognised(tmp_path: Path) -> None:
    f = tmp_path / "p.waypoints"
    f.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t38.7\t-9.1\t0\t1\n"
                 "1\t0\t3\t16\t4\t0\t0\t0\t0\t0\t-3.0\t1\n")
    items = load_profile(str(f))
    assert items[0].home and items[0].x == 387000000
    assert (items[1].frame, items[1].z, items[1].param1, items[1].home) == (3, -3.0, 4.0, False)
    assert m.profile_items(items) == [("depth", 3.0, 4.0)]


def test_bad_waypoint_files_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="not a QGC WPL file"):
        parse_waypoints("hello\n")
    with pytest.raises(ConfigError, match="expected 12 fields"):
        parse_waypoints("QGC WPL 110\n0\t1\t0\n")
    with pytest.raises(ConfigError, match="out of order"):
        parse_waypoints("QGC WPL 110\n1\t0\t1\t19\t3\t0\t0\t0\t0\t0\t2.0\t1\n")
