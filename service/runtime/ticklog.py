"""The flight recorder's per-tick CSV: its columns (documented here) and the row of one tick.

One row per control tick, header in every file (`<session>.NNN.ticks.csv`, beside the
`.tlog`). The first three columns are those `fathom identify` reads from a CSV trial
(`time_s,depth_m,rpm_pct`). Empty cells are unknown values (no estimate yet, no altimeter).

| column | meaning |
|---|---|
| time_s | tick time, the service's monotonic clock (s) |
| depth_m | last accepted depth measurement (m, down) |
| rpm_pct | thruster command sent (rpm %, positive down; 0 when released) |
| wall_time_s | Unix time of the tick (s), to line up with the tlog's timestamps |
| late_s | how late the tick started after its slot (s) |
| mode | Fathom mode (0 off, 1 depth-simple, 2 depth-precise, 3 altitude) |
| engaged | 1 while the controller commands the thrusters |
| active | 1 when a thruster command went out this tick, 0 when the channel is released |
| altitude_m | last accepted altitude measurement (m above the floor) |
| z_est, w_est, delta_est, z_std | observer depth (m), heave velocity (m/s), δ̂ (m/s²), 1σ (m) |
| healthy | observer health |
| altitude_est, altitude_std, floor_est | altitude estimate (m), its 1σ, sea-floor depth (m) |
| frame | the reference's frame (depth or altitude) |
| target, r, r_dot, r_ddot | raw (clamped) target and the filtered reference r, ṙ, r̈ |
| thrust_n | thrust the command should give (N, positive down) |
| reasons, reason_names | `Reason` bits of the command (integer, and names joined by `|`) |
| depth_rejected, altitude_rejected | observer's rejected-sample counters |
| events | codes of the core's events of this tick, joined by `|` |
"""

from __future__ import annotations

import time

from config.types import Reason
from service.core.tick import TickOutput

COLUMNS = ("time_s", "depth_m", "rpm_pct", "wall_time_s", "late_s", "mode", "engaged",
           "active", "altitude_m", "z_est", "w_est", "delta_est", "z_std", "healthy",
           "altitude_est", "altitude_std", "floor_est", "frame", "target", "r", "r_dot",
           "r_ddot", "thrust_n", "reasons", "reason_names", "depth_rejected",
           "altitude_rejected", "events")


def row(out: TickOutput, late_s: float, wall_time: float | None = None) -> list[object]:
    """The CSV row of one tick's output, in `COLUMNS` order."""
    rec, cmd = out.record, out.command
    est, ref = rec.estimate, rec.reference
    return [
        rec.t, rec.depth, cmd.rpm_pct if cmd.active else 0.0,
        time.time() if wall_time is None else wall_time, late_s, rec.mode, rec.engaged,
        cmd.active, rec.altitude,
        est.z if est else None, est.w if est else None, est.delta if est else None,
        est.z_std if est else None, est.healthy if est else None,
        est.altitude if est else None, est.altitude_std if est else None,
        est.floor if est else None,
        ref.frame if ref else None, ref.target if ref else None, ref.r if ref else None,
        ref.r_dot if ref else None, ref.r_ddot if ref else None,
        rec.thrust_n, rec.reasons, "|".join(Reason.names(rec.reasons)),
        rec.depth_rejected, rec.altitude_rejected, "|".join(e.code for e in out.events),
    ]
