"""Heave-model identification (SPEC §4), pure: numpy only, no I/O, no clock, no core import.

- `kernels`: the Savitzky–Golay differentiation kernels that turn a depth window into a row
- `regression`: regressor rows, θ ↔ model, and the batch least-squares solve
- `rls`: recursive least squares with forgetting and an outlier gate
- `online`: the online identifier fed from the tick's samples, and its per-tick adapter
"""
