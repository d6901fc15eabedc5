"""The python-control peer (issue #14): a plain `control.nlsys` of the same closed loop.

The plant is the heave model z¨ = α ż + β ż|ż| + γ T + δ; the law is controller B (precise,
SPEC §7) on the true state with δ̂ = δ — observer-free — with its integral (anti-windup on the
integral's share through the core's own `guarded_rate`, the leak), the bumpless-transfer
offset decaying with the configured τ, and the thrusters' saturation. Its reference (r, ṙ, r̈)
is what the core's own generator gives at the tick rate, fed as an input.

Three ways to run it, each timed against Fathom's simulator in the same run:
- `continuous`: the law inside the nlsys, the whole loop in one `input_output_response`
  call, solve_ivp's RK45 at its default tolerances — the fastest python-control form, and
  the speed peer the issue names;
- `continuous, max_step = tick`: the same with the solver made to see every reference sample;
- `sampled`: the law at the tick rate with a zero-order hold, as Fathom's core runs it, the
  plant nlsys integrated by RK45 from tick to tick — the same loop, for the trajectory.

`compare` runs the same scenario through Fathom's simulator (`closed_loop.run`: the core with
its observer at 10 Hz, the RK4 world at 100 Hz, 5 Hz depth) and through each peer, and
reports how far the depth trajectories are apart and every speed figure as a ratio against
the peer, measured in the same run.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import control as ct
import numpy as np
import numpy.typing as npt

from config.settings import Settings
from service.core.controllers import guarded_rate
from service.core.reference import ReferenceGenerator
from service.offline import closed_loop
from sim import scenarios
from sim.scenarios import Scenario

Array = npt.NDArray[np.float64]
SCENARIO = "quick-steps"  # ten steps of 0.5–1.5 m, no noise: the law, not the sensors
DURATION_S = 120.0


@dataclass(frozen=True)
class Law:
    """Controller B on the true state: the thrust applied and the integral's rate."""

    settings: Settings

    def __call__(self, r: float, r_dot: float, r_ddot: float, z: float, w: float,
                 integral: float, offset: float) -> tuple[float, float]:
        """(applied thrust N, dI/dt) for reference (r, ṙ, r̈) and state (z, ż, I, offset)."""
        m, g = self.settings.vehicle.model, self.settings.controllers.precise
        curve = self.settings.vehicle.thrusters
        d_hat = m.delta if g.use_delta_estimate else 0.0
        leak = g.integral_leak if g.use_delta_estimate else 0.0
        accel = (r_ddot + g.kp * (r - z) + g.kd * (r_dot - w) + integral
                 - m.alpha * w - m.beta * w * abs(w) - d_hat)
        wanted = accel / m.gamma + offset
        applied = min(max(wanted, curve.t_min), curve.t_max)
        unmet = m.gamma * (wanted - applied)
        return applied, (guarded_rate(g.ki * (r - z), integral, unmet, g.antiwindup)
                         - leak * integral)

    def engage_offset(self, w: float) -> float:
        """The bumpless offset at engage from released thrusters: minus the unsaturated law
        at r = z, ṙ = r̈ = 0, I = 0, so the first thrust is 0 (the core's `align`)."""
        m, g = self.settings.vehicle.model, self.settings.controllers.precise
        d_hat = m.delta if g.use_delta_estimate else 0.0
        return (g.kd * w + m.alpha * w + m.beta * w * abs(w) + d_hat) / m.gamma


def heave(model_settings: Settings, w: float, thrust: float) -> float:
    """z¨ of the plant."""
    m = model_settings.vehicle.model
    return m.alpha * w + m.beta * w * abs(w) + m.gamma * thrust + m.delta


def loop_system(settings: Settings) -> ct.NonlinearIOSystem:
    """Plant + law as one nlsys: states (z, ż, I, offset), inputs (r, ṙ, r̈), output z."""
    law, tau = Law(settings), settings.controllers.bumpless_s

    def update(t: float, x: Array, u: Array, params: dict[str, float]) -> list[float]:
        z, w, integral, offset = x
        applied, rate = law(u[0], u[1], u[2], z, w, integral, offset)
        return [w, heave(settings, w, applied), rate, -offset / tau if tau > 0.0 else 0.0]

    return ct.nlsys(update, lambda t, x, u, params: x[0], inputs=("r", "r_dot", "r_ddot"),
                    outputs=("z",), states=("z", "w", "integral", "offset"), name="heave_loop")


def plant_system(settings: Settings) -> ct.NonlinearIOSystem:
    """The plant alone as an nlsys: states (z, ż), input T."""
    return ct.nlsys(lambda t, x, u, params: [x[1], heave(settings, x[1], u[0])], None,
                    inputs=("thrust",), states=("z", "w"), name="heave")


def reference(settings: Settings, sc: Scenario, t: Array, z0: float) -> Array:
    """(r, ṙ, r̈) at the ticks `t` from the core's generator, reset to z0 at t[0] and stepped
    toward the scenario's targets each tick as the core does."""
    gen = ReferenceGenerator(settings.reference)
    gen.reset(z0)
    out = np.empty((3, len(t)))
    points, k = list(sc.points), 0
    target = z0
    for i, now in enumerate(t):
        while k < len(points) and points[k][0] <= now + 1e-9:
            value = points[k][1]
            target = value if value is not None else target
            k += 1
        if i:
            gen.step(now - t[i - 1], target)
        out[:, i] = gen.r, gen.r_dot, gen.r_ddot
    return out


Runner = Callable[[Settings, Scenario, Array, float, float], Array]


def continuous(max_step: float | None = None) -> Runner:
    """The loop in one `input_output_response` call (RK45; `max_step` None: the solver's
    own steps); returns z at the ticks."""
    def run(settings: Settings, sc: Scenario, t: Array, z0: float, w0: float) -> Array:
        u = reference(settings, sc, t, z0)
        x0 = [z0, w0, 0.0, Law(settings).engage_offset(w0)]
        kwargs = {} if max_step is None else {"max_step": max_step}
        res = ct.input_output_response(loop_system(settings), t, u, x0,
                                       solve_ivp_method="RK45", solve_ivp_kwargs=kwargs)
        return np.asarray(res.outputs, dtype=np.float64).reshape(-1)
    return run


def sampled(settings: Settings, sc: Scenario, t: Array, z0: float, w0: float) -> Array:
    """The law at the ticks with a zero-order hold (the integral and the offset advanced
    per tick as the core does), the plant nlsys integrated by RK45 over each tick."""
    law, plant = Law(settings), plant_system(settings)
    tau = settings.controllers.bumpless_s
    u = reference(settings, sc, t, z0)
    z, w, integral, offset = z0, w0, 0.0, law.engage_offset(w0)
    out = np.empty(len(t))
    out[0] = z
    for k in range(len(t) - 1):
        applied, rate = law(u[0, k], u[1, k], u[2, k], z, w, integral, offset)
        dt = float(t[k + 1] - t[k])
        integral += dt * rate
        offset *= math.exp(-dt / tau) if tau > 0.0 else 0.0
        res = ct.input_output_response(plant, [t[k], t[k + 1]], [applied, applied], [z, w],
                                       solve_ivp_method="RK45")
        z, w = float(res.states[0][-1]), float(res.states[1][-1])
        out[k + 1] = z
    return out


PEERS: dict[str, Runner] = {
    "continuous": continuous(),
    "continuous, max_step = tick": continuous(0.1),
    "sampled (10 Hz hold, RK45 per tick)": sampled,
}


@dataclass(frozen=True)
class Figures:
    """One simulator's figures in the comparison."""

    name: str
    wall_s: float  # median wall time of one 120 s run
    cpu_s: float  # median CPU time
    max_diff_m: float  # max |z_fathom − z_peer| from Fathom's engage on (0 for Fathom)
    rms_diff_m: float


@dataclass(frozen=True)
class Case:
    """One scenario set up for the peers: Fathom's trace from its engage on."""

    settings: Settings
    scenario: Scenario
    t: Array  # the ticks from Fathom's engage on
    z0: float
    w0: float
    depth: Array  # Fathom's true depth at those ticks


def case(name: str = SCENARIO, duration_s: float = DURATION_S) -> Case:
    """Run `name` once through Fathom's simulator and take the peers' start from it."""
    settings = Settings()
    sc = replace(scenarios.get(name), duration_s=duration_s)
    trace = closed_loop.run(sc, "precise", settings, seed=1)
    k0 = int(np.flatnonzero(trace["engaged"] > 0.5)[0])
    return Case(settings, sc, np.ascontiguousarray(trace["t"][k0:]),
                float(trace["depth"][k0]), float(trace["velocity"][k0]),
                np.ascontiguousarray(trace["depth"][k0:]))


def run_peer(c: Case, peer: str = "continuous") -> Array:
    """One run of `peer` on the case; its depth at the ticks."""
    return PEERS[peer](c.settings, c.scenario, c.t, c.z0, c.w0)


def peer_cpu_s(c: Case, peer: str = "continuous", repeats: int = 5) -> float:
    """Median CPU time of one run of `peer` (the unit the speed figures are divided by)."""
    times = []
    for _ in range(repeats):
        start = time.process_time()
        run_peer(c, peer)
        times.append(time.process_time() - start)
    return statistics.median(times)


def compare(name: str = SCENARIO, duration_s: float = DURATION_S,
            repeats: int = 5) -> list[Figures]:
    """Run `name` through Fathom's simulator and every peer `repeats` times, alternating;
    Fathom first, then each peer with its distance from Fathom's trajectory."""
    c = case(name, duration_s)
    walls: dict[str, list[float]] = {k: [] for k in ("Fathom", *PEERS)}
    cpus: dict[str, list[float]] = {k: [] for k in walls}
    diffs: dict[str, Array] = {"Fathom": np.zeros(1)}
    for i in range(repeats):
        for who in walls:
            w, cpu = time.perf_counter(), time.process_time()
            if who == "Fathom":
                closed_loop.run(c.scenario, "precise", c.settings, seed=1 + i)
            else:
                diffs[who] = c.depth - run_peer(c, who)
            walls[who].append(time.perf_counter() - w)
            cpus[who].append(time.process_time() - cpu)
    return [Figures(k, statistics.median(walls[k]), statistics.median(cpus[k]),
                    float(np.max(np.abs(diffs[k]))), float(math.sqrt(np.mean(diffs[k] ** 2))))
            for k in walls]


def main() -> str:
    """The Markdown section of docs/benchmarks.md."""
    figures = compare()
    fathom = figures[0]
    rows = ["## The python-control peer", "",
            f"`benchmarks/peer_control.py`: {DURATION_S:.0f} s `{SCENARIO}` (precise), "
            "Fathom's simulator and the peers alternating, median of 5; ratios are the "
            "peer's time over Fathom's in this run (> 1: Fathom is faster).", "",
            "| simulator | wall ms | CPU ms | × real time (CPU) | peer ÷ Fathom (CPU) "
            "| depth vs Fathom: max / RMS mm |", "|---|---|---|---|---|---|"]
    for f in figures:
        ratio = "—" if f is fathom else f"{f.cpu_s / fathom.cpu_s:.2f}"
        diff = "—" if f is fathom else f"{f.max_diff_m * 1e3:.1f} / {f.rms_diff_m * 1e3:.1f}"
        rows.append(f"| {f.name} | {f.wall_s * 1e3:.0f} | {f.cpu_s * 1e3:.0f} | "
                    f"{DURATION_S / f.cpu_s:.0f}× | {ratio} | {diff} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    print(main())
