"""The console's plot reads without colour (issue #15): estimate in braille dots, reference as
a line glyph, a legend naming both — checked on the plain rendered text, as a pipe, a log or
a terminal without colour shows it."""

from __future__ import annotations

from service.console.render import PLOT_LEGEND, braille_plot, plain, vehicle_lines

REF_GLYPHS = set("‾─_")


def _braille(ch: str) -> bool:
    return 0x2800 < ord(ch) <= 0x28FF


def test_estimate_and_reference_use_different_glyphs() -> None:
    # depth estimate 1 → 2 m over 10 s, the reference held at 3 m: apart in every cell
    pts = [(t * 0.5, 1.0 + t / 20, 3.0) for t in range(21)]
    rows, ref_only, lo, hi = braille_plot(pts, 20, 4, 10.0, invert=True)
    assert (lo, hi) == (1.0, 3.0)
    text = "".join(rows)
    assert any(_braille(ch) for ch in text)  # the estimate
    ref_cells = [ch for row, mask in zip(rows, ref_only, strict=True)
                 for ch, ref in zip(row, mask, strict=True) if ref]
    assert ref_cells and set(ref_cells) <= REF_GLYPHS  # the reference: never braille
    assert not any(ch in REF_GLYPHS for row, mask in zip(rows, ref_only, strict=True)
                   for ch, ref in zip(row, mask, strict=True) if not ref)
    # deeper is lower: the 3 m reference is on the bottom row, as a line at its height
    assert set(rows[-1].replace(" ", "")) & REF_GLYPHS
    assert not set(rows[0]) & REF_GLYPHS


def test_where_they_coincide_the_estimate_is_drawn() -> None:
    pts = [(t * 1.0, 2.0, 2.0) for t in range(11)]
    rows, ref_only, _, _ = braille_plot(pts, 10, 2, 10.0, invert=True)
    assert not any(any(m) for m in ref_only)
    assert not set("".join(rows)) & REF_GLYPHS


def test_the_plain_panel_names_both_in_its_legend() -> None:
    v: dict[str, object] = {
        "state": "live", "age_s": 0.1, "engaged": True, "mode": "depth-precise",
        "rx_rate_hz": 10.0, "loss_pct": 0.0,
        "last": {"frame_altitude": False, "depth_est": 1.5, "r": 3.0, "target": 3.0,
                 "r_dot": 0.0, "velocity": 0.1, "delta": 0.0, "depth": 1.5,
                 "altitude": None, "thrust_n": 2.0, "rpm_pct": 10.0, "links": ["autopilot"]},
    }
    history = [(t * 0.5, 1.0 + t / 40, 3.0) for t in range(41)]
    text = plain(vehicle_lines("medusa", v, history, 80, 4, 20.0))
    assert PLOT_LEGEND in text and "estimate" in PLOT_LEGEND and "reference" in PLOT_LEGEND
    assert "cyan" not in text and "white" not in text  # no colour names a pipe cannot show
    plot = [line.split("│", 1)[1] for line in text.splitlines() if "│" in line]
    assert plot and any(_braille(ch) for line in plot for ch in line)
    assert any(ch in REF_GLYPHS for line in plot for ch in line)
