"""Thesis-style plots of closed-loop runs and the Monte-Carlo stability map (matplotlib, Agg).

One time axis carries what the thesis's figures 9–14 show: the raw reference, the filtered
reference, the true depth (or altitude), the thruster command × 0.1 (rpm %) and the vertical
velocity. Altitude runs get a second panel with depth and the sea floor.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from service.offline.closed_loop import Trace

DPI = 90
COLOURS = {"simple": ("tab:green", "tab:red", "tab:blue"),
           "precise": ("tab:purple", "tab:orange", "tab:cyan"),
           "altitude": ("tab:green", "tab:red", "tab:blue")}


def _save(fig: Any, path: str | Path) -> Path:
    """Lay out, write the PNG (creating its folder) and free the figure."""
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return out

def _title(trace: Trace) -> str:
    """Scenario name, description and the thesis figure it reproduces."""
    sc = trace.scenario
    fig = f" — cf. thesis {sc.thesis_figure}" if sc.thesis_figure else ""
    return f"{sc.name}: {sc.description}{fig}"


def plot_runs(traces: Sequence[Trace], path: str | Path, title: str | None = None) -> Path:
    """Plot one or more runs of the same scenario (e.g. simple and precise) on one figure.

    One run: everything on one axis, as the thesis draws it. Several runs (`--compare`): the
    thruster commands get their own axis below, so the noisy commands do not hide the depths.
    """
    if not traces:
        raise ValueError("nothing to plot")
    first = traces[0]
    altitude = first.scenario.frame == "altitude"
    compare = len(traces) > 1
    rows = 1 + int(compare) + int(altitude)
    heights = [3.0] + [1.6] * int(compare) + [2.2] * int(altitude)
    fig, axes = plt.subplots(rows, 1, figsize=(11, sum(heights) * 1.45), sharex=True,
                             squeeze=False, gridspec_kw={"height_ratios": heights})
    ax = axes[0][0]
    ax_u = axes[1][0] if compare else ax
    t = first["t"]
    what = "altitude" if altitude else "depth"
    ax.plot(t, first["reference"], color="navy", lw=1.6, label=f"{what} reference [m]")
    for tr in traces:
        c_y, c_u, c_w = COLOURS.get(tr.controller, COLOURS["simple"])
        tag = f" ({tr.controller})" if compare else ""
        ax.plot(tr["t"], tr["filtered_reference"], color=c_y, lw=0.9, ls=":",
                label=f"filtered reference{tag} [m]")
        ax.plot(tr["t"], tr["value"], color=c_y, lw=1.4, label=f"simulated {what}{tag} [m]")
        ax_u.plot(tr["t"], 0.1 * tr["rpm_pct"], color=c_u, lw=0.7, alpha=0.85,
                  label=f"thruster command ×0.1{tag} [% rpm]")
        ax.plot(tr["t"], tr["velocity"], color=c_w, lw=0.9,
                label=f"vertical velocity{tag} [m/s]")
    for a in {id(ax): ax, id(ax_u): ax_u}.values():
        a.axhline(0.0, color="grey", lw=0.5)
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize=7, ncol=2 if compare else 1)
    ax.set_ylabel("m, m/s" if compare else "m, m/s, % rpm × 0.1")
    if compare:
        ax_u.set_ylabel("% rpm × 0.1")
    ax.set_title(textwrap.fill(title or _title(first), 130), fontsize=9)
    if altitude:
        ax2 = axes[-1][0]
        ax2.plot(t, first["floor"], color="saddlebrown", lw=1.6, label="sea floor depth [m]")
        for tr in traces:
            c_y = COLOURS.get(tr.controller, COLOURS["simple"])[0]
            ax2.plot(tr["t"], tr["depth"], color=c_y, lw=1.2, label=f"depth ({tr.controller}) [m]")
            ax2.plot(tr["t"], tr["floor"] - tr["reference"], color="navy", lw=0.6, ls="--",
                     label="floor − altitude reference [m]")
        ax2.invert_yaxis()
        ax2.set_ylabel("depth [m]")
        ax2.grid(True, alpha=0.3)
        ax2.legend(loc="best", fontsize=7)
    axes[-1][0].set_xlabel("time [s]")
    return _save(fig, path)


def plot_stability_map(x: Sequence[float], y: Sequence[float], stable: Sequence[bool],
                       colour: Sequence[float], labels: tuple[str, str], path: str | Path,
                       title: str, colour_label: str = "steady peak-to-peak [m]") -> Path:
    """Scatter of Monte-Carlo draws over two scale factors: stable runs coloured by `colour`,
    diverged runs as red crosses."""
    xs, ys = np.asarray(x, float), np.asarray(y, float)
    ok = np.asarray(stable, bool)
    c = np.asarray([v if v is not None and math.isfinite(v) else np.nan for v in colour], float)
    fig, ax = plt.subplots(figsize=(7, 5.5))
    if ok.any():
        sc = ax.scatter(xs[ok], ys[ok], c=c[ok], cmap="viridis", s=14, label="stable")
        fig.colorbar(sc, ax=ax, label=colour_label)
    if (~ok).any():
        ax.scatter(xs[~ok], ys[~ok], marker="x", color="red", s=24, label="diverged")
    if "[s]" not in labels[0]:
        ax.axvline(1.0, color="grey", lw=0.5)
    if "[s]" not in labels[1]:
        ax.axhline(1.0, color="grey", lw=0.5)
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(True, alpha=0.3)
    return _save(fig, path)
