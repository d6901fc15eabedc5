"""Text rendering of the console: per-vehicle panels and a braille plot of the last minutes.

Pure functions from a snapshot (and plot history) to lines of text with a style tag each,
so the curses dashboard, `--once` and the tests all show the same thing.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence

from protocol.telemetry_schema import clean_text

# braille dot bits, indexed [row 0..3][column 0..1] within one character cell
_DOTS = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))
# the reference where the estimate is not: a line glyph at its height in the cell (top to
# bottom), so estimate (braille) and reference read apart without colour (a pipe, a log)
_REF_GLYPHS = ("‾", "─", "─", "_")
PLOT_LEGEND = "⣿ estimate, ─ reference"
Segment = tuple[str, str]  # (style, text); styles: title, ok, warn, bad, dim, plot, ref, text
Line = list[Segment]


def plain(lines: Sequence[Line]) -> str:
    """The lines as plain text (no styles)."""
    return "\n".join("".join(text for _, text in line).rstrip() for line in lines)


def clean(v: object, limit: int = 200) -> str:
    """Any value as printable text (no terminal control characters), at most `limit` long."""
    return clean_text(str(v), limit)


def _fmt(v: object, unit: str = "", digits: int = 2, signed: bool = False) -> str:
    if not isinstance(v, int | float) or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:+.{digits}f}{unit}" if signed else f"{v:.{digits}f}{unit}"


def _span(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"


def _seq(v: object) -> list[object]:
    return list(v) if isinstance(v, list | tuple) else []


def _clip(line: Line, width: int) -> Line:
    """A multi-segment line cut to `width` characters."""
    out: Line = []
    left = width
    for style, text in line:
        if left <= 0:
            break
        out.append((style, text[:left]))
        left -= len(text)
    return out


def _estimate(symbol: str, p: object) -> Segment:
    """One identified parameter as `α -0.13±0.01` (1σ, one digit), dim with `?` when not
    confident."""
    if not isinstance(p, dict):
        return ("dim", f"{symbol} — ")
    value, std, confident = p.get("value"), p.get("stderr"), bool(p.get("confident"))
    v = f"{value:+.3g}" if isinstance(value, int | float) else "—"
    e = f"±{std:.1g}" if isinstance(std, int | float) else ""
    return ("text" if confident else "dim", f"{symbol} {v}{e}{'' if confident else '?'} ")


def identification_line(ident: dict[str, object], width: int) -> Line:
    """The online identifier's estimate: α β γ δ ±1σ (`?` not confident), drift, data, age."""
    line: Line = [("text", "  model ")]
    line += [_estimate(sym, ident.get(name))
             for sym, name in zip("αβγδ", ("alpha", "beta", "gamma", "delta"), strict=True)]
    drift = ident.get("drift")
    if ident.get("drifting"):
        line.append(("bad", f" DRIFT {_fmt(drift, '×', 1)}"))
    else:
        line.append(("dim", f" drift {_fmt(drift, '×', 1)}"))
    line.append(("dim", f"  {_fmt(ident.get('data_s'), ' s', 0)} data, "
                        f"{_fmt(ident.get('age_s'), ' s', 1)} ago"))
    return _clip(line, width)


def formation_line(form: dict[str, object], width: int) -> Line:
    """In formation: the leader (and the chain above it), the offset error, or the hold."""
    chain = form.get("chain")
    above = ">".join(clean(c, 20) for c in chain) if isinstance(chain, list) else ""
    line: Line = [("text", f"  formation: leader {clean(form.get('leader'), 20)}"),
                  ("dim", f" ({above})" if isinstance(chain, list) and len(chain) > 1 else "")]
    if form.get("holding"):
        line.append(("warn", "  HOLDING: leader lost"))
    else:
        line.append(("text", f"  offset error {_fmt(form.get('error'), ' m', 3, signed=True)}"))
    line.append(("dim", f"  {_fmt(form.get('age_s'), ' s', 1)} ago"))
    return _clip(line, width)


def braille_plot(points: Sequence[tuple[float, float | None, float | None]], width: int,
                 height: int, window_s: float,
                 invert: bool) -> tuple[list[str], list[list[bool]], float, float]:
    """Plot (t, value, reference) over the last `window_s` as braille rows.

    The estimate is drawn in braille dots, the reference, where no estimate dot shares its
    cell, as a line glyph (`_REF_GLYPHS`): the two read apart without colour. Returns the
    rows, a per-cell mask "reference here" (so the caller can colour it too), and the value
    range. `invert` puts larger values lower (depth).
    """
    cols, rows = width * 2, height * 4
    grid_v = [[False] * cols for _ in range(rows)]
    grid_r = [[False] * cols for _ in range(rows)]
    pts = [p for p in points if p[1] is not None or p[2] is not None]
    if not pts:
        return [" " * width for _ in range(height)], [[False] * width] * height, 0.0, 0.0
    t_end = pts[-1][0]
    vals = [x for p in pts for x in (p[1], p[2]) if x is not None]
    lo, hi = min(vals), max(vals)
    if hi - lo < 0.1:
        mid = (hi + lo) / 2
        lo, hi = mid - 0.05, mid + 0.05
    for t, v, r in pts:
        c = int((t - (t_end - window_s)) / window_s * (cols - 1))
        if not 0 <= c < cols:
            continue
        for x, grid in ((r, grid_r), (v, grid_v)):
            if x is None:
                continue
            frac = (x - lo) / (hi - lo)
            row = round(frac * (rows - 1)) if invert else round((1 - frac) * (rows - 1))
            grid[min(max(row, 0), rows - 1)][c] = True
    out: list[str] = []
    ref_only: list[list[bool]] = []
    for cy in range(height):
        line, mask = [], []
        for cx in range(width):
            bits_v = 0
            ref_rows: list[int] = []
            for dy in range(4):
                for dx in range(2):
                    y, x = cy * 4 + dy, cx * 2 + dx
                    if grid_v[y][x]:
                        bits_v |= _DOTS[dy][dx]
                    if grid_r[y][x]:
                        ref_rows.append(dy)
            if bits_v:
                line.append(chr(0x2800 + bits_v))
            elif ref_rows:
                line.append(_REF_GLYPHS[round(sum(ref_rows) / len(ref_rows))])
            else:
                line.append(" ")
            mask.append(bool(ref_rows) and not bits_v)
        out.append("".join(line))
        ref_only.append(mask)
    return out, ref_only, lo, hi


def vehicle_lines(name: str, v: dict[str, object],
                  history: Sequence[tuple[float, float | None, float | None]],
                  width: int, plot_height: int, window_s: float,
                  events: int = 4) -> list[Line]:
    """The panel of one vehicle: state line, values, links, plot, last events."""
    state = str(v.get("state"))
    age = v.get("age_s")
    seen = f" (last record {_fmt(age, ' s', 1)} ago)" if isinstance(age, float) else ""
    badge = {"live": ("ok", "● live"), "stale": ("warn", f"◌ STALE{seen}"),
             "lost": ("bad", f"✕ LOST{seen}")}.get(state, ("warn", state))
    last = v.get("last")
    lines: list[Line] = []
    head = f"{name}  {badge[1]}"
    if isinstance(last, dict):
        engaged = "ENGAGED" if v.get("engaged") else "disengaged"
        head += f"   mode {v.get('mode')}   {engaged}"
    rate, loss = v.get("rx_rate_hz"), v.get("loss_pct")
    withheld = v.get("loss_withheld")
    loss_text = f"? ({clean(withheld)})" if withheld else _fmt(loss, ' %', 1)
    head += f"   rx {_fmt(rate, ' Hz', 1)}  loss {loss_text}"
    lines.append([(badge[0] if state != "live" else "title", head[:width])])
    if not isinstance(last, dict):
        lines.append([("dim", "  no telemetry yet"[:width])])
    else:
        altitude_frame = bool(last.get("frame_altitude"))
        frame = "altitude" if altitude_frame else "depth"
        value = last.get("altitude_est" if altitude_frame else "depth_est")
        lines.append([("text", (
            f"  {frame} est {_fmt(value, ' m')}   ref {_fmt(last.get('r'), ' m')} → target "
            f"{_fmt(last.get('target'), ' m')}   ṙ {_fmt(last.get('r_dot'), ' m/s', 2, True)}"
            f"   w {_fmt(last.get('velocity'), ' m/s', 2, True)}"
            f"   δ̂ {_fmt(last.get('delta'), ' m/s²', 3, True)}")[:width])])
        lines.append([("text", (
            f"  measured depth {_fmt(last.get('depth'), ' m')}   altitude "
            f"{_fmt(last.get('altitude'), ' m')}   thrust "
            f"{_fmt(last.get('thrust_n'), ' N', 1, True)}   u "
            f"{_fmt(last.get('rpm_pct'), ' %', 1, True)}")[:width])])
        reasons = [str(r) for r in _seq(v.get("reasons"))]
        links = [str(x) for x in _seq(last.get("links"))]
        lines.append([("warn" if reasons else "dim", (
            f"  links: {' '.join(links) or 'none'}"
            f"   reasons: {', '.join(reasons) or 'none'}")[:width])])
        pw = max(10, width - 12)
        rows, ref_mask, lo, hi = braille_plot(history, pw, plot_height, window_s,
                                              invert=not altitude_frame)
        top, bottom = (lo, hi) if not altitude_frame else (hi, lo)
        for i, row in enumerate(rows):
            label = _fmt(top, " m") if i == 0 else (_fmt(bottom, " m")
                                                   if i == len(rows) - 1 else "")
            line: Line = [("dim", f"{label:>10} │")]
            for ch, ref_only in zip(row, ref_mask[i], strict=True):
                style = "ref" if ref_only else "plot"
                if line[-1][0] == style:
                    line[-1] = (style, line[-1][1] + ch)
                else:
                    line.append((style, ch))
            lines.append(line)
        lines.append([("dim", f"{'':>10} └ last {_span(window_s)} of {frame} "
                              f"({PLOT_LEGEND})"[:width])])
    status = v.get("status")
    if isinstance(status, dict):
        lines.append([("dim", (f"  status: {clean(status.get('health'), 20)}  "
                              f"v{clean(status.get('version'), 40)}  "
                              f"config {clean(status.get('config_digest'), 40)}  "
                              f"up {_fmt(status.get('uptime_s'), ' s', 0)}")[:width])])
    ident = v.get("identification")
    if isinstance(ident, dict):
        lines.append(identification_line(ident, width))
    form = v.get("formation")
    if isinstance(form, dict) and form.get("leader"):
        lines.append(formation_line(form, width))
    runs = v.get("event_runs")
    if isinstance(runs, int) and runs > 1:
        lines.append([("warn", f"  events from {runs} publisher runs (restarts, or another "
                               f"publisher on this vehicle's key)"[:width])])
    for e in _fair(_seq(v.get("events")), events):
        sev = e.get("severity")
        sev = sev if isinstance(sev, int) else 6
        wall = e.get("wall")
        when = time.strftime("%H:%M:%S", time.localtime(wall)) \
            if isinstance(wall, int | float) and 0 <= wall < 1e11 else "--:--:--"
        style = "bad" if sev <= 3 else ("warn" if sev == 4 else "text")
        lines.append([(style, f"  {when} {clean(e.get('code'), 40)}: "
                              f"{clean(e.get('text'))}"[:width])])
    return lines


def _fair(events: list[object], n: int) -> list[dict[str, object]]:
    """The last `n` events with an equal share per publisher run (in the order given)."""
    by_run: dict[object, list[int]] = {}
    for i, e in enumerate(events):
        if isinstance(e, dict):
            by_run.setdefault(e.get("run"), []).append(i)
    chosen: list[int] = []
    depth = 0
    while len(chosen) < n and any(depth < len(ix) for ix in by_run.values()):
        for ix in by_run.values():
            if depth < len(ix) and len(chosen) < n:
                chosen.append(ix[-1 - depth])
        depth += 1
    return [e for i in sorted(chosen) if isinstance(e := events[i], dict)]


REFUSED_SHOWN = 4  # keys named on the refusals line


def refused_line(refused: object, width: int) -> Line | None:
    """`refused 1234 payload(s): fathom/x/telemetry size×1000, …` (the most refused keys
    first), or None when nothing was refused."""
    if not isinstance(refused, dict) or not refused.get("total"):
        return None
    keys = refused.get("keys")
    per = sorted(((sum(r.values()), k, r) for k, r in keys.items() if isinstance(r, dict)),
                 reverse=True) if isinstance(keys, dict) else []
    parts = [f"{clean(k)} " + " ".join(f"{clean(reason)}×{n}" for reason, n in sorted(r.items()))
             for _, k, r in per[:REFUSED_SHOWN]]
    more = f", +{len(per) - REFUSED_SHOWN} key(s)" if len(per) > REFUSED_SHOWN else ""
    return [("warn", f"refused {refused['total']} payload(s): {', '.join(parts)}{more}"[:width])]


def snapshot_lines(snapshot: dict[str, object],
                   histories: Mapping[str, Sequence[tuple[float, float | None, float | None]]],
                   width: int, plot_height: int, window_s: float) -> list[Line]:
    """The session warning and refusals, then every vehicle's panel (or a waiting line)."""
    out: list[Line] = []
    warning = snapshot.get("warning")
    if warning:
        out.append([("bad", f"⚠ {clean(warning)}"[:width])])
    refused = refused_line(snapshot.get("refused"), width)
    if refused:
        out.append(refused)
    vehicles = snapshot.get("vehicles") or {}
    if not vehicles:
        return [*out, [("dim", "waiting for vehicles (liveliness fathom/*/alive)…")]]
    for name, v in vehicles.items():  # type: ignore[attr-defined]
        out.extend(vehicle_lines(clean(name), v, histories.get(name, []), width, plot_height,
                                 window_s))
        out.append([("text", "")])
    return out
