"""Generate `docs/configuration.md` from the settings declarations (`python -m config.docs`)."""

from __future__ import annotations

import json
import math
import sys

from config.schema import iter_fields
from config.settings import Settings, rules_markdown

HEADER = """# Configuration reference

One TOML file describes one vehicle; `config/medusa.toml` is the shipped Medusa profile and
every key below has the default shown. Unknown keys, wrong types and out-of-range values are
errors that name the key path, the value and what is allowed (exit status 2 from `fathom`).
Sections may be left out; a missing key takes its default.

This page is generated from `config/settings.py` by `python -m config.docs`; a test fails when
it is out of date.
"""

RULES_HEADER = """
## Rules across fields

Each key's range is checked alone; the pairs below are each in range but fatal together, and
are refused together wherever settings enter — the file at start, `--set`, a `PARAM_SET`
(refused, the old value echoed, a STATUSTEXT naming both parameters), the persisted
parameters at start, and a reload (the running configuration stays). The error names every
field, its value and what each may be given the others.
"""


def _allowed(meta: dict[str, object], hint: object) -> str:
    if "choices" in meta:
        return " \\| ".join(f"`{c}`" for c in meta["choices"])  # type: ignore[attr-defined]
    if "lo" in meta:
        return f"[{meta['lo']}, {meta['hi']}]"
    if hint is bool:
        return "true \\| false"
    if hint is str:
        return "string"
    return "list of strings"


def toml_literal(value: object) -> str:
    """`value` written as TOML, so a default copied from the page into a config file loads
    back to the same value (a bool is `true`, not the string `"true"`)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a TOML basic string for these texts
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    raise TypeError(f"no TOML literal for {value!r}")


def render() -> str:
    """The whole reference page as Markdown."""
    out = [HEADER]
    current = ""
    defaults = Settings()
    for path, field, hint in iter_fields(Settings):
        table, key = path.rsplit(".", 1)
        if table != current:
            current = table
            out.append(f"\n## `[{table}]`\n\n| key | default | allowed | unit | meaning |\n"
                       "|---|---|---|---|---|")
        value: object = defaults
        for part in path.split("."):
            value = getattr(value, part)
        meta = dict(field.metadata)
        unit = meta.get("unit", "")
        out.append(f"| `{key}` | `{toml_literal(value)}` | {_allowed(meta, hint)} | {unit} | "
                   f"{meta.get('doc', '')} |")
    out += [RULES_HEADER, rules_markdown()]
    return "\n".join(out) + "\n"


def main() -> int:
    """Print the reference page."""
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
