"""Tracking metrics of a closed-loop trace (INTERFACES §1 `fathom sim --json`), plus extras.

All errors are of the *true* controlled value (not the measurement) against the raw target,
over the ticks the controller was engaged, unless the name says otherwise:
- `overshoot_m` / `overshoot_pct`: the largest excursion past a step's new target, in metres
  and in % of that step's size, over every step of the run;
- `settling_time_s`: from the last step until the error stays inside 5 % of that step
  (None when it never settles before the next point or the end);
- `steady_pp_m`: peak-to-peak of the error against the *filtered* reference over the last
  20 % of the run (with a constant target: the steady oscillation of the output); "the run"
  is the engaged part, so a scenario that ends disengaged is judged on its last dive;
- `disturbance_peak_m` / `recovery_time_s`: largest error to the filtered reference after a
  step or pulse disturbance starts, and the time until it is back within 5 cm for good;
- `saturation_fraction`: the largest share of saturated ticks between a step and its settling
  (the step's window when it never settles), over every step; the whole engaged run when
  there is no step — a saturated step is not diluted by the holds around it;
- `diverged`: a non-finite state, a failsafe, or the filtered-reference error over that last
  20 % beyond `DIVERGED_M`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from config.types import Reason
from service.offline.closed_loop import Array, Trace

DIVERGED_M = 1.0  # error to the filtered reference, in the last 20 %, that counts as lost
SETTLE_BAND = 0.05  # 5 % of the step
RECOVERY_BAND_M = 0.05  # disturbance recovery: back within 5 cm of the reference
MIN_STEP_M = 0.05  # smaller target changes are not steps
TAIL_FRACTION = 0.2  # the steady state: the last 20 % of the scored (engaged) span


@dataclass(frozen=True)
class Step:
    """One target change the controller had to follow."""

    t: float
    start: float
    target: float
    end_t: float  # next target change or the end of the run


def steps(trace: Trace) -> list[Step]:
    """The engaged target changes of a trace, each with the window it ruled."""
    t, ref, y = trace["t"], trace["reference"], trace["value"]
    out: list[Step] = []
    prev = math.nan
    starts: list[tuple[float, float, float]] = []
    for k in range(len(t)):
        r = ref[k]
        if not math.isfinite(r):
            prev = math.nan
            continue
        if not math.isfinite(prev):  # engaged (again): a step from where the vehicle is
            starts.append((float(t[k]), float(y[k]), float(r)))
        elif abs(r - prev) > 1e-12:
            starts.append((float(t[k]), float(prev), float(r)))
        prev = r
    ends = [s[0] for s in starts[1:]] + [float(t[-1]) + 1e-9]
    onset = trace.scenario.disturbance_onset()  # a step response ends where a push begins
    if onset is not None:
        ends = [min(e, onset) if t0 < onset else e for (t0, _, _), e in zip(starts, ends,
                                                                            strict=True)]
    for (t0, a, b), t1 in zip(starts, ends, strict=True):
        if abs(b - a) >= MIN_STEP_M:
            out.append(Step(t0, a, b, t1))
    return out


def _window(t: Array, a: float, b: float) -> Array:
    """Mask of the ticks in [a, b)."""
    return np.asarray((t >= a - 1e-9) & (t < b), dtype=bool)


def settling_time(trace: Trace, step: Step) -> float | None:
    """Time from `step` until |error| stays within 5 % of its size (None: never)."""
    return settling_time_of(trace["t"], trace["value"], step)


def settling_time_of(t: Array, y: Array, step: Step) -> float | None:
    """`settling_time` on plain arrays (time, controlled value): any recorded flight."""
    m = _window(t, step.t, step.end_t)
    band = SETTLE_BAND * abs(step.target - step.start)
    outside = np.abs(y[m] - step.target) > band
    if not outside.any():
        return 0.0
    last = int(np.nonzero(outside)[0][-1])
    tw = t[m]
    if last == len(tw) - 1:
        return None
    return float(tw[last + 1] - step.t)


def overshoot(trace: Trace, step: Step) -> float:
    """Largest excursion past the step's target (m, ≥ 0)."""
    return overshoot_of(trace["t"], trace["value"], step)


def overshoot_of(t: Array, y: Array, step: Step) -> float:
    """`overshoot` on plain arrays (time, controlled value): any recorded flight."""
    m = _window(t, step.t, step.end_t)
    if not m.any():
        return 0.0
    sign = 1.0 if step.target > step.start else -1.0
    return max(0.0, float(np.max(sign * (y[m] - step.target))))


def steady_tail(t: Array, scored: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """Mask of the scored ticks in the last TAIL_FRACTION of the scored span: where the
    steady peak-to-peak and the divergence are judged."""
    idx = np.nonzero(scored)[0]
    tail = np.zeros_like(scored)
    if idx.size:
        t_end, t_start = t[idx[-1]], t[idx[0]]
        tail = scored & (t >= t_end - TAIL_FRACTION * (t_end - t_start))
    return np.asarray(tail, dtype=bool)


def recovery(trace: Trace, onset: float) -> tuple[float, float | None]:
    """Peak |error| to the filtered reference after a disturbance starting at `onset`, and the
    time until that error is back inside RECOVERY_BAND_M for good (None: not before the end).
    The filtered reference keeps later target changes out of the disturbance's account."""
    t, err = trace["t"], trace["value"] - trace["filtered_reference"]
    m = (t >= onset) & np.isfinite(err)
    if not m.any():
        return 0.0, None
    e = np.abs(err[m])
    outside = e > RECOVERY_BAND_M
    if not outside.any():
        return float(e.max()), 0.0
    last = int(np.nonzero(outside)[0][-1])
    tw = t[m]
    return float(e.max()), (None if last == len(tw) - 1 else float(tw[last + 1] - onset))


def saturation_fraction(trace: Trace, steps_: list[Step]) -> float:
    """Largest share of engaged ticks with saturated thrust from a step to its settling (the
    step's window when it never settles); over the engaged run when there is no step."""
    t = trace["t"]
    engaged = trace["engaged"] > 0.5
    sat = (trace["reasons"].astype(np.int64) & int(Reason.THRUST_SATURATED)) != 0
    windows = []
    for s in steps_:
        settled = settling_time(trace, s)
        windows.append(np.logical_and(engaged, _window(
            t, s.t, s.end_t if settled is None else s.t + max(settled, 1e-9))))
    shares = [float(np.mean(sat[w])) for w in windows if w.any()]
    if not shares:
        return float(np.mean(sat[engaged])) if engaged.any() else 0.0
    return max(shares)


def compute(trace: Trace) -> dict[str, object]:
    """The metrics of INTERFACES §1 (exact keys first), then the extras."""
    t = trace["t"]
    engaged = trace["engaged"] > 0.5
    err = trace["value"] - trace["reference"]
    scored = engaged & np.isfinite(err)
    track = trace["value"] - trace["filtered_reference"]
    tail_track = track[steady_tail(t, scored)]
    e = err[scored]
    st = steps(trace)
    os_m = [overshoot(trace, s) for s in st]
    os_pct = [100.0 * o / abs(s.target - s.start) for o, s in zip(os_m, st, strict=True)]
    rpm = trace["rpm_pct"][engaged]
    failsafes = [ev for ev in trace.events if ev.code == "failsafe"]
    finite = bool(np.all(np.isfinite(trace["value"])) and np.all(np.isfinite(trace["velocity"])))
    tail_err = float(np.max(np.abs(tail_track))) if tail_track.size else math.inf
    diverged = (not finite) or bool(failsafes) or not tail_err <= DIVERGED_M
    metrics: dict[str, object] = {
        "rms_error_m": _f(np.sqrt(np.mean(e**2)) if e.size else math.nan),
        "max_abs_error_m": _f(np.max(np.abs(e)) if e.size else math.nan),
        "overshoot_m": _f(max(os_m, default=0.0)),
        "overshoot_pct": _f(max(os_pct, default=0.0)),
        "settling_time_s": _f(settling_time(trace, st[-1])) if st else None,
        "steady_pp_m": _f(np.ptp(tail_track) if tail_track.size else math.nan),
        "u_rms_pct": _f(np.sqrt(np.mean(rpm**2)) if rpm.size else 0.0),
        "saturation_fraction": _f(saturation_fraction(trace, st)),
        "diverged": diverged,
    }
    tr = track[scored]
    metrics["rms_tracking_error_m"] = _f(np.sqrt(np.mean(tr**2)) if tr.size else math.nan)
    metrics["max_tracking_error_m"] = _f(np.max(np.abs(tr)) if tr.size else math.nan)
    metrics["first_step_overshoot_pct"] = _f(os_pct[0]) if os_pct else None
    metrics["first_step_settling_s"] = _f(settling_time(trace, st[0])) if st else None
    onset = trace.scenario.disturbance_onset()
    if onset is not None:
        peak, rec = recovery(trace, onset)
        metrics["disturbance_peak_m"] = _f(peak)
        metrics["recovery_time_s"] = _f(rec) if rec is not None else None
    dh = trace["delta_hat"]
    metrics["delta_hat_final"] = _f(dh[-1])
    metrics["delta_true"] = _f(trace.delta_true)
    metrics["failsafes"] = len(failsafes)
    metrics["floor_contacts"] = trace.floor_contacts
    return metrics


def _f(v: float | np.floating | None) -> float | None:
    """A JSON-safe float (None for NaN/inf), rounded to what a table shows."""
    if v is None:
        return None
    x = float(v)
    return round(x, 6) if math.isfinite(x) else None


def result(trace: Trace, trace_path: str | None = None) -> dict[str, object]:
    """The `fathom sim --json` document of INTERFACES §1 for one run."""
    return {"scenario": trace.scenario.name, "controller": trace.controller,
            "duration_s": float(trace.scenario.duration_s), "seed": trace.seed,
            "metrics": compute(trace), "trace": trace_path}
