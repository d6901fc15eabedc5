"""docs/configuration.md tells the truth about defaults: every default the page shows, pasted
into a config file, loads back to the value the settings really default to."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from config import docs
from config.load import load
from config.schema import iter_fields
from config.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
ROW = re.compile(r"^\| `(?P<key>[^`]+)` \| `(?P<default>[^`]*)` \|")


def _default(path: str) -> object:
    value: object = Settings()
    for part in path.split("."):
        value = getattr(value, part)
    return list(value) if isinstance(value, tuple) else value


def _shown() -> list[tuple[str, str, str]]:
    """(table, key, default as shown) for every row of the page, in page order."""
    rows, table = [], ""
    for line in (ROOT / "docs" / "configuration.md").read_text(encoding="utf-8").splitlines():
        if m := re.match(r"^## `\[(?P<t>[^\]]+)\]`", line):
            table = m["t"]
        elif table and (m := ROW.match(line)):
            rows.append((table, m["key"], m["default"]))
    return rows


def test_every_rendered_default_parses_back_to_its_value() -> None:
    fields = [path for path, _f, _h in iter_fields(Settings)]
    rows = _shown()
    assert [f"{t}.{k}" for t, k, _ in rows] == fields, "page out of date: python -m config.docs"
    wrong = []
    for table, key, shown in rows:
        parsed = tomllib.loads(f"v = {shown}")["v"]
        want = _default(f"{table}.{key}")
        if parsed != want or type(parsed) is not type(want):
            wrong.append(f"{table}.{key}: page shows {shown} (TOML {parsed!r}), default {want!r}")
    assert not wrong, "\n".join(wrong)


def test_the_page_as_a_config_file_loads_to_the_defaults(tmp_path: Path) -> None:
    """All the shown defaults together, as one TOML file, are a valid config equal to none."""
    text, table = [], ""
    for t, key, shown in _shown():
        if t != table:
            table = t
            text.append(f"[{t}]")
        text.append(f"{key} = {shown}")
    path = tmp_path / "from-the-page.toml"
    path.write_text("\n".join(text) + "\n", encoding="utf-8")
    assert load(path) == Settings()


def test_toml_literal_covers_every_kind() -> None:
    for value in (True, False, 3, -2.5, 1e-6, float("inf"), "a \"b\"", ["x", "y"], []):
        assert tomllib.loads(f"v = {docs.toml_literal(value)}")["v"] == value
