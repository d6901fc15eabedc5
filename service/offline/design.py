"""LQR gain design (SPEC §7) = `fathom gains`: gains from Bryson-normalised weights, with the
evidence — closed-loop poles of the designed and of the configured gains, and the simple
controller's loop margins.

The simple controller is designed on the linearised heave model with states [∫z, z, ż]; the
precise-following controllers on the triple integrator [∫e, e, ė] that feedback
linearisation leaves. `T = −K x` (simple) and `a = −K x` (precise) give K = [ki, kp, kd].
The poles shown are those of the loop the controller runs: with δ̂ cancelled, the precise
controllers' integral leaks at `integral_leak` (İ = ki e − λ I), so the loop's ∫e row is −λ.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass

import control
import numpy as np
import numpy.typing as npt

from config.capability import capability, rest_to_rest_s
from config.load import load, with_overrides
from config.settings import CONTROLLERS, LqrWeights, PreciseGains, Settings
from config.vehicle import HeaveModel
from service.core.reference import reference_limits
from service.offline.hold_noise import HoldNoise, hold_noise
from service.offline.toml_edit import update_file
from service.paths import first_problem

Matrix = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Margins:
    """Stability margins of a loop broken at the plant input."""

    gain_margins: list[float]  # every gain factor at which the loop reaches −180°
    phase_margin_deg: float
    crossover_rad_s: float


@dataclass(frozen=True)
class Design:
    """One controller's LQR design and what proves it."""

    controller: str
    designed: dict[str, float]  # ki, kp, kd from the weights
    configured: dict[str, float]  # ki, kp, kd in the config (the thesis's by default)
    designed_poles: list[complex]
    configured_poles: list[complex]
    configured_margins: Margins | None  # simple controller only
    hold: HoldNoise | None = None  # predicted noise of a depth hold (service/offline/hold_noise.py)
    quieter: tuple[tuple[float, HoldNoise], ...] = ()  # the same with the observer's Q scaled


def plant_matrices(controller: str, model: HeaveModel) -> tuple[Matrix, Matrix]:
    """(A, B) of the design model: linearised heave (simple) or triple integrator."""
    if controller == "simple":
        a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, model.alpha]])
        return a, np.array([[0.0], [0.0], [model.gamma]])
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    return a, np.array([[0.0], [0.0], [1.0]])


def loop_matrix(controller: str, settings: Settings) -> Matrix:
    """A of the closed loop's open part as configured: the design model, with the precise
    controllers' integral leak (while δ̂ is used) on the ∫e state."""
    a, _b = plant_matrices(controller, settings.vehicle.model)
    gains = settings.gains(controller)
    if isinstance(gains, PreciseGains) and gains.use_delta_estimate:
        a = a.copy()
        a[0, 0] = -gains.integral_leak
    return a


def bryson(w: LqrWeights) -> tuple[Matrix, Matrix]:
    """Q = diag(wᵢ / max_errᵢ²), R = 1 / max_command² (Bryson's rule with weights)."""
    q = np.diag([w.weight_integral / w.max_integral**2,
                 w.weight_position / w.max_position**2,
                 w.weight_velocity / w.max_velocity**2])
    return q, np.array([[1.0 / w.max_command**2]])


def loop_margins(a: Matrix, b: Matrix, k: Matrix) -> Margins:
    """Margins of L(s) = K (sI − A)⁻¹ B, the state-feedback loop broken at the input."""
    loop = control.ss(a, b, k, np.zeros((1, 1)))
    gm, pm, _sm, _wpc, wgc, _wms = control.stability_margins(loop, returnall=True)
    pms = [float(p) for p in np.atleast_1d(pm) if math.isfinite(p)]
    wgcs = [float(w) for w in np.atleast_1d(wgc) if math.isfinite(w)]
    return Margins(gain_margins=sorted(float(g) for g in np.atleast_1d(gm) if math.isfinite(g)),
                   phase_margin_deg=min(pms) if pms else math.inf,
                   crossover_rad_s=wgcs[0] if wgcs else math.nan)


def design(settings: Settings, controller: str) -> Design:
    """Design `controller`'s gains from its configured LQR weights."""
    gains = settings.gains(controller)
    a, b = plant_matrices(controller, settings.vehicle.model)
    q, r = bryson(gains.lqr)
    k, _s, _lqr_poles = control.lqr(a, b, q, r)
    k = np.asarray(k, dtype=float)
    k_cfg = np.array([[gains.ki, gains.kp, gains.kd]])
    loop = loop_matrix(controller, settings)
    poles = np.linalg.eigvals(loop - b @ k)
    cfg_poles = np.linalg.eigvals(loop - b @ k_cfg)
    return Design(
        controller=controller,
        designed={"ki": float(k[0, 0]), "kp": float(k[0, 1]), "kd": float(k[0, 2])},
        configured={"ki": gains.ki, "kp": gains.kp, "kd": gains.kd},
        designed_poles=sorted((complex(p) for p in poles), key=lambda p: (p.real, p.imag)),
        configured_poles=sorted((complex(p) for p in cfg_poles),
                                key=lambda p: (p.real, p.imag)),
        configured_margins=loop_margins(a, b, k_cfg) if controller == "simple" else None,
        hold=hold_noise(settings, controller),
        quieter=tuple((f, hold_noise(_scaled_q(settings, f), controller))
                      for f in QUIETER if settings.observer.process_accel * f >= 1e-6))


QUIETER = (0.1, 0.01)  # the trade `fathom gains` shows: the observer's Q × these


def _scaled_q(settings: Settings, factor: float) -> Settings:
    """`settings` with the observer's process noise (process_accel, process_delta) scaled."""
    o = settings.observer
    return with_overrides(settings, {"observer.process_accel": o.process_accel * factor,
                                     "observer.process_delta": max(o.process_delta * factor,
                                                                   1e-9)})


def _pole(p: complex) -> str:
    if abs(p.imag) < 1e-9:
        return f"{p.real:.4f}"
    return f"{p.real:.4f} {'+' if p.imag > 0 else '-'} {abs(p.imag):.4f}j"


def _noise_line(h: HoldNoise) -> str:
    return (f"command σ {h.command_std_n:.2f} N ({h.command_std_pct:.1f} % rpm), depth σ "
            f"{100 * h.depth_std_m:.2f} cm, a 5 N step force peaks {100 * h.force_peak_m:.0f} cm")


def render(d: Design) -> str:
    """A human-readable report of one design."""
    lines = [f"controller {d.controller}",
             "            ki          kp          kd",
             "designed    " + "".join(f"{d.designed[k]:<12.4f}" for k in ("ki", "kp", "kd")),
             "configured  " + "".join(f"{d.configured[k]:<12.4f}" for k in ("ki", "kp", "kd")),
             "closed-loop poles, designed:   " + ", ".join(_pole(p) for p in d.designed_poles),
             "closed-loop poles, configured: " + ", ".join(_pole(p) for p in d.configured_poles)]
    m = d.configured_margins
    if m is not None:
        gms = ", ".join(f"{g:.3f} ({20 * math.log10(g):+.1f} dB)" for g in m.gain_margins)
        lines.append(f"margins, configured: gain {gms or 'infinite'}; "
                     f"phase {m.phase_margin_deg:.1f}° at {m.crossover_rad_s:.3f} rad/s")
    if d.hold is not None:
        h = d.hold
        lines.append(f"hold, {100 * h.depth_noise_m:g} cm depth noise at {h.sample_hz:g} Hz: "
                     + _noise_line(h))
        lines += [f"  process_accel, process_delta × {f:g}: " + _noise_line(qh)
                  for f, qh in d.quieter]
    return "\n".join(lines)


REST_TO_REST_M = (1.0, 2.0, 4.0)  # the bang-bang distances `fathom gains` shows


def capability_report(settings: Settings) -> dict[str, float]:
    """The configured vehicle's heave capability (config/capability.py) and the reference's
    limits at rest as configured: what the `[reference]` fractions are fractions of."""
    m, th = settings.vehicle.model, settings.vehicle.thrusters
    cap = capability(m, th)
    out = {"speed_down_mps": cap.speed_down, "speed_up_mps": cap.speed_up,
           "accel_down_mps2": cap.accel_down, "accel_up_mps2": cap.accel_up}
    for d in REST_TO_REST_M:
        out[f"rest_to_rest_{d:g}m_down_s"] = rest_to_rest_s(m, th, d)
        out[f"rest_to_rest_{d:g}m_up_s"] = rest_to_rest_s(m, th, d, down=False)
    lim = reference_limits(settings, "depth")  # the reference's own: r grows down
    out["reference_speed_down_mps"], out["reference_speed_up_mps"] = lim.speed_pos, lim.speed_neg
    out["reference_accel_down_mps2"] = lim.accel_pos
    out["reference_accel_up_mps2"] = lim.accel_neg
    return out


def render_capability(c: dict[str, float]) -> str:
    """The capability as `fathom gains` prints it."""
    def times(way: str) -> str:
        return ", ".join(f"{d:g} m {c[f'rest_to_rest_{d:g}m_{way}_s']:.2f} s"
                         for d in REST_TO_REST_M)
    return "\n".join([
        "vehicle capability (configured model and thrusters)",
        f"terminal speed     down {c['speed_down_mps']:.3f} m/s, up {c['speed_up_mps']:.3f} m/s",
        f"accel at rest      down {c['accel_down_mps2']:.2f} m/s², "
        f"up {c['accel_up_mps2']:.2f} m/s²",
        f"bang-bang down     {times('down')}",
        f"bang-bang up       {times('up')}",
        f"reference limits   speed down {c['reference_speed_down_mps']:.3f} / up "
        f"{c['reference_speed_up_mps']:.3f} m/s, accel at rest down "
        f"{c['reference_accel_down_mps2']:.3f} / up {c['reference_accel_up_mps2']:.3f} m/s²"])


def _jsonable(d: Design) -> dict[str, object]:
    out = asdict(d)
    for key in ("designed_poles", "configured_poles"):
        out[key] = [[p.real, p.imag] for p in getattr(d, key)]
    return out


def run(args: argparse.Namespace) -> int:
    """Print the designs; optionally write them."""
    settings = load(args.config)
    why = first_problem(outputs=(args.json, args.write))
    if why:
        sys.stderr.write(f"fathom gains: {why}\n")
        return 2
    names = CONTROLLERS if args.controller == "all" else (args.controller,)
    designs = [design(settings, n) for n in names]
    sys.stdout.write("\n\n".join([render_capability(capability_report(settings)),
                                   *(render(d) for d in designs)]) + "\n")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump([_jsonable(d) for d in designs], fh, indent=2)
    if args.write:
        update_file(args.write, {f"controllers.{d.controller}.{k}": v
                                 for d in designs for k, v in d.designed.items()})
        sys.stdout.write(f"designed gains written to {args.write}\n")
    return 0
