"""docs/ground-station.md prints what the code prints (issue #15): every text its MAVProxy
steps show is one that `tests/test_mavproxy_e2e.py` awaits from MAVProxy against the real
`fathom sitl` + `fathom run` (so a text the code does not print fails there), the parameter
count it shows is the table's, and the texts its prose promises come from the code."""

from __future__ import annotations

import re
from pathlib import Path

from protocol.mavlink.params import PARAMS

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "ground-station.md").read_text(encoding="utf-8")
E2E = (ROOT / "tests" / "test_mavproxy_e2e.py").read_text(encoding="utf-8")
PRINTED = ("AP: ", "Got ", "Received ", "Requested ", "Failed ", "Set vehicle ", "Detected ",
           "Sent ")


def _mavproxy_section() -> str:
    start = DOC.index("## MAVProxy (1.8.75)")
    return DOC[start:DOC.index("\n## ", start + 1)]


def printed_texts() -> list[str]:
    """The texts the MAVProxy steps show as printed: each `#` comment of an indented line,
    cut at ' / ', the segments MAVProxy prints (a remark after two spaces dropped)."""
    out: list[str] = []
    for line in _mavproxy_section().splitlines():
        if not line.startswith("    ") or "#" not in line:
            continue
        comment = line.split("#", 1)[1].strip()
        comment = re.sub(r"^[^:]*\(frame[^)]*\): ", "", comment)  # "depth 3 m (frame …): …"
        for segment in comment.split(" / "):
            text = re.split(r"\s{2,}", segment.strip().strip('"'))[0]
            if text.startswith(PRINTED):
                out.append(text.removeprefix("AP: "))
    return out


def test_every_text_the_mavproxy_steps_show_is_awaited_by_the_e2e_run() -> None:
    texts = printed_texts()
    assert len(texts) >= 15, texts  # the section was parsed, not skipped
    missing = [t for t in texts if t not in E2E and re.escape(t) not in E2E
               and not re.match(r"Received \d+ parameters$", t)
               and t.replace("(", r"\(").replace(")", r"\)") not in E2E]
    assert missing == []


def test_the_parameter_count_shown_is_the_tables() -> None:
    [count] = [int(m) for m in re.findall(r"Received (\d+) parameters", _mavproxy_section())]
    rows = [ln for ln in DOC.splitlines() if re.match(r"^\| `FTH_", ln)]
    assert count == len(PARAMS) == len(rows)


def test_the_texts_the_prose_promises_come_from_the_code() -> None:
    mission = (ROOT / "protocol" / "mavlink" / "mission.py").read_text(encoding="utf-8")
    commands = (ROOT / "protocol" / "mavlink" / "commands.py").read_text(encoding="utf-8")
    assert "(home at seq 0 ignored)" in DOC and '" (home at seq 0 ignored)"' in mission
    assert "`command 410 unsupported`" in DOC and 'f"command {req.command} unsupported"' in \
        commands
    # the unit tests that pin them: tests/test_mission.py, tests/test_commands.py
    assert "profile of 3 items loaded (home at seq 0 ignored)" in \
        (ROOT / "tests" / "test_mission.py").read_text(encoding="utf-8")
    assert '["command 410 unsupported"]' in \
        (ROOT / "tests" / "test_commands.py").read_text(encoding="utf-8")
