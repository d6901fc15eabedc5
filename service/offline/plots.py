"""Every figure of the project, in one module (matplotlib, Agg, imported only when drawing).

Thesis-style closed-loop runs (one time axis with the raw and filtered reference, the true
depth or altitude, the thruster command × 0.1 and the vertical velocity; altitude runs get a
depth-and-floor panel), the Monte-Carlo stability map, a replay's recorded-vs-replayed
command, an identification fit, the online RLS estimates, and `fathom demo`'s flight.
matplotlib is imported inside `_pyplot()` so the CLIs that may plot start without it.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from service.offline.closed_loop import Trace
    from service.offline.replay import Replay
    from service.offline.trial import Identification

DPI = 90
COLOURS = {"simple": ("tab:green", "tab:red", "tab:blue"),
           "precise": ("tab:purple", "tab:orange", "tab:cyan"),
           "altitude": ("tab:green", "tab:red", "tab:blue")}


def _pyplot() -> Any:
    """matplotlib's pyplot on the file-only Agg backend, imported on the first figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path, dpi: int = DPI) -> Path:
    """Lay out, write the PNG (into a folder that exists: the commands check theirs) and
    free the figure."""
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=dpi)
    _pyplot().close(fig)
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
    fig, axes = _pyplot().subplots(rows, 1, figsize=(11, sum(heights) * 1.45), sharex=True,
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
    fig, ax = _pyplot().subplots(figsize=(7, 5.5))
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


def plot_replay(result: Replay, path: str | Path, title: str = "") -> Path:
    """Recorded vs replayed command, their difference, and depth with both estimates."""
    t = result.t - result.t[0]
    fig, axes = _pyplot().subplots(3, 1, figsize=(11, 8), sharex=True)
    ax = axes[0]
    ax.plot(t, result.recorded, color="0.3", lw=1, label="recorded rpm %")
    ax.plot(t, result.replayed, color="C0", lw=1, label="replayed rpm %")
    ax.set_ylabel("rpm %")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    both = result.recorded_active & result.replayed_active
    ax.plot(t[both], (result.replayed - result.recorded)[both], ".", ms=2, color="C3")
    ax.set_ylabel("replayed − recorded (%)")
    ax = axes[2]
    ax.plot(t, result.depth, ".", ms=2, color="0.5", label="depth measured")
    ax.plot(t, result.z_recorded, color="0.2", lw=1, label="estimate recorded")
    ax.plot(t, result.z_replayed, color="C1", lw=1, ls="--", label="estimate replayed")
    ax.invert_yaxis()
    ax.set_ylabel("depth (m)")
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right", fontsize=8)
    s = result.stats()
    fig.suptitle(title or (f"replay: rpm difference rms {s.get('rpm_diff_rms_pct', 0):.2f} %, "
                           f"max {s.get('rpm_diff_max_pct', 0):.2f} % over "
                           f"{s['ticks_compared']} ticks"), fontsize=10)
    return _save(fig, path, dpi=100)


def plot_identification(ident: Identification, mass: float, path: str | Path,
                        title: str = "") -> Path:
    """Measured vs modelled acceleration, and a free run of the model vs the measured depth."""
    from service.offline.trial import simulate

    model = ident.fit.model(mass)
    fig, axes = _pyplot().subplots(3, 1, figsize=(11, 9), sharex=True)
    ax = axes[0]
    ax.plot(ident.row_t, ident.accel, ".", ms=2, color="0.5", label="measured z¨ (SG)")
    ax.plot(ident.row_t, ident.modelled_accel(), lw=1, color="C0", label="identified model")
    ax.set_ylabel("z¨ (m/s²)")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    for k, (a, b) in enumerate(ident.segments):
        z = ident.depth[a:b]
        if b - a < 2:
            continue
        w0 = float(np.gradient(z[:5], ident.step).mean()) if z.size >= 5 else 0.0
        zs = simulate(model, ident.grid[a:b], ident.thrust[a:b], float(z[0]), w0)
        ax.plot(ident.grid[a:b], z, color="0.4", lw=1, label="measured" if k == 0 else None)
        ax.plot(ident.grid[a:b], zs, color="C1", lw=1,
                label="free-run simulation" if k == 0 else None)
    ax.invert_yaxis()
    ax.set_ylabel("depth (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    ax.plot(ident.grid, ident.thrust, color="C2", lw=1)
    ax.set_ylabel("thrust (N)")
    ax.set_xlabel("time (s)")
    th, se = ident.fit.theta, ident.fit.stderr
    fig.suptitle(title or (f"α={th[0]:.4g}±{se[0]:.2g}  β={th[1]:.4g}±{se[1]:.2g}  "
                           f"γ={th[2]:.4g}±{se[2]:.2g}  δ={th[3]:.4g}±{se[3]:.2g}"), fontsize=10)
    return _save(fig, path, dpi=100)


def plot_rls(t: Any, theta: Any, stderr: Any, truth: Any, plant: Any,
             symbols: Sequence[str], event_times: Sequence[float], path: str | Path,
             title: str) -> Path:
    """Online estimates (±2σ, one panel per parameter) against the plant's `plant[:, i]`
    and the configured `truth[i]`, with a vertical line at each event."""
    fig, axes = _pyplot().subplots(4, 1, figsize=(10, 9), sharex=True)
    for i, ax in enumerate(axes):
        ax.fill_between(t, theta[:, i] - 2 * stderr[:, i], theta[:, i] + 2 * stderr[:, i],
                        color="C0", alpha=0.2, lw=0)
        ax.plot(t, theta[:, i], color="C0", lw=1, label="RLS estimate ± 2σ")
        ax.plot(t, plant[:, i], color="k", lw=1, ls="--", label="plant")
        ax.axhline(truth[i], color="C3", lw=0.8, ls=":", label="configured")
        ax.set_ylabel(f"{symbols[i]}")
        for e in event_times:
            ax.axvline(e, color="C1", lw=1)
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title, fontsize=10)
    return _save(fig, path, dpi=100)


def plot_flight(rows: Sequence[Mapping[str, float]], marks: Sequence[tuple[float, str]],
                path: str | Path, title: str) -> Path:
    """A recorded flight (tick-log rows with a time `t` since engage): depth with the sea
    floor, altitude, and the thruster command on one time axis; `marks` are (time, label)
    of the reference changes (`fathom demo`)."""
    rows = [r for r in rows if r["t"] >= -2.0]
    t = [r["t"] for r in rows]

    def col(name: str, when: Callable[[Mapping[str, float]], bool] | None = None
            ) -> list[float]:
        return [r[name] if (when is None or when(r)) else math.nan for r in rows]

    fig, (ax1, ax2, ax3) = _pyplot().subplots(3, 1, sharex=True, figsize=(11, 8),
                                              gridspec_kw={"height_ratios": [3, 2, 1.5]})
    depth_ref = col("r", lambda r: r["altitude_frame"] == 0.0)
    ax1.plot(t, col("depth_m"), ".", ms=2, color="0.6", label="depth measured")
    ax1.plot(t, col("z_est"), color="C0", label="depth estimate")
    ax1.plot(t, depth_ref, "--", color="C1", label="filtered reference")
    ax1.plot(t, col("floor_est"), color="saddlebrown", label="sea floor (estimated)")
    ax1.invert_yaxis()
    ax1.set_ylabel("depth (m, down)")
    ax1.legend(loc="center left", fontsize=8)
    alt_ref = col("r", lambda r: r["altitude_frame"] == 1.0)
    ax2.plot(t, col("altitude_m"), ".", ms=2, color="0.6", label="altitude measured")
    ax2.plot(t, col("altitude_est"), color="C2", label="altitude estimate")
    ax2.plot(t, alt_ref, "--", color="C1", label="filtered reference")
    ax2.set_ylabel("altitude (m)")
    ax2.legend(loc="upper right", fontsize=8)
    ax3.plot(t, col("rpm_pct"), color="C3", label="thruster command")
    ax3.set_ylabel("rpm %")
    ax3.set_xlabel("time since engage (s)")
    for t0, label in marks:
        for ax in (ax1, ax2, ax3):
            ax.axvline(t0, color="0.85", lw=0.8, zorder=0)
        ax1.annotate(f" {label}", (t0, 0.93), xycoords=("data", "axes fraction"), fontsize=8)
    fig.suptitle(title)
    return _save(fig, path, dpi=110)


def plot_fleet(t: Sequence[float], depths: Mapping[str, Sequence[float]],
               errors: Mapping[str, Sequence[float]], marks: Sequence[tuple[float, str]],
               path: str | Path, title: str) -> Path:
    """A fleet in formation (`fathom demo --fleet`): every vehicle's true depth, and each
    follower's offset error from its leader, on one time axis; `marks` are (time, label)."""
    fig, (ax1, ax2) = _pyplot().subplots(2, 1, sharex=True, figsize=(11, 7),
                                         gridspec_kw={"height_ratios": [3, 2]})
    for name, z in depths.items():
        ax1.plot(t, z, label=f"{name} true depth")
    ax1.invert_yaxis()
    ax1.set_ylabel("depth (m, down)")
    ax1.legend(loc="center left", fontsize=8)
    for name, e in errors.items():
        ax2.plot(t, [100.0 * x for x in e], label=name)
    ax2.axhline(0.0, color="0.6", lw=0.8)
    ax2.set_ylabel("offset error (cm)")
    ax2.set_xlabel("time since engage (s)")
    ax2.legend(loc="upper right", fontsize=8)
    for t0, label in marks:
        for ax in (ax1, ax2):
            ax.axvline(t0, color="0.85", lw=0.8, zorder=0)
        ax1.annotate(f" {label}", (t0, 0.93), xycoords=("data", "axes fraction"), fontsize=8)
    fig.suptitle(title)
    return _save(fig, path, dpi=110)
