"""Formation through a lossy radio (issue #17): offset error RMS and max of a chain of three
(v1 follows v0 one metre deeper, v2 follows v1 one metre deeper) while the leader flies the
thesis's quick steps with its reference at 90 % of the followers' limits, the formation
states at 1 Hz with 20 % lost and 200 ms late — with the leader's plan predicted at the
follower's time, and without (its last estimate, delayed). In process: each vehicle's real
`ControlCore` against its own simulated world (service/offline/fleet.py); the errors are
judged on the plants' true depths. Prints the Markdown table of docs/formation.md.

    python3 benchmarks/bench_formation.py [--seeds N]
"""

from __future__ import annotations

import argparse

import numpy as np

from service.offline.fleet import FleetSpec, Radio, fly
from sim.scenarios import QUICK

SETTLE_S = 15.0  # the errors count from here (the fleet engages at 5 s and joins)
LOSSY = Radio(rate_hz=1.0, loss=0.2, delay_s=0.2)
CASES = (("1 Hz + each new plan twice, 20 % loss, 200 ms", LOSSY, True),
         ("1 Hz + each new plan twice, 20 % loss, 200 ms", LOSSY, False),
         ("1 Hz only, 20 % loss, 200 ms", Radio(1.0, 0.2, 0.2, on_change=False), True),
         ("1 Hz only, 20 % loss, 200 ms", Radio(1.0, 0.2, 0.2, on_change=False), False),
         ("1 Hz, no loss, no delay", Radio(1.0, 0.0, 0.0), True),
         ("20 Hz, no loss, no delay", Radio(20.0, 0.0, 0.0), True))


def row(radio: Radio, prediction: bool, seeds: int) -> tuple[float, float, float, float]:
    """(RMS of v1, max of v1, RMS of v2, max of v2) over `seeds` runs (cm)."""
    e1: list[np.ndarray] = []
    e2: list[np.ndarray] = []
    for seed in range(1, seeds + 1):
        run = fly(FleetSpec(points=QUICK, radio=radio, prediction=prediction, seed=seed))
        keep = run.t >= SETTLE_S
        e1.append(run.errors[keep, 0])
        e2.append(run.errors[keep, 1])
    a, b = np.concatenate(e1), np.concatenate(e2)
    return (100 * float(np.sqrt(np.mean(a * a))), 100 * float(np.max(np.abs(a))),
            100 * float(np.sqrt(np.mean(b * b))), 100 * float(np.max(np.abs(b))))


def main(argv: list[str] | None = None) -> None:
    """Measure and print the Markdown table (`benchmarks/run.py formation` passes its own
    arguments: unknown ones are left alone)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="runs per row (radio and noise seeds)")
    args, _ = ap.parse_known_args(argv)
    lines = [f"quick steps (150 s), leader at 90 % of the followers' reference limits, "
             f"{args.seeds} seeds per row, errors from {SETTLE_S:g} s on (cm; goal: "
             "RMS ≤ 5 cm at 1 Hz, 20 % loss, 200 ms)", "",
             "| formation states | prediction | v1−v0 RMS | v1−v0 max | v2−v1 RMS | v2−v1 max |",
             "|---|---|---|---|---|---|"]
    for label, radio, prediction in CASES:
        r1, m1, r2, m2 = row(radio, prediction, args.seeds)
        lines.append(f"| {label} | {'yes' if prediction else 'no'} | {r1:.1f} | {m1:.1f} | "
                     f"{r2:.1f} | {m2:.1f} |")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
