"""Telemetry to the ground station: NAMED_VALUE_FLOAT at `[mavlink].telemetry_hz`.

FTH_Z depth, FTH_H altitude, FTH_R filtered reference, FTH_W heave velocity, FTH_U rpm %,
FTH_T thrust, FTH_DLT bias estimate (INTERFACES §2); with signing on, FTH_SIGDRP counts the
ground-station messages dropped for their signature. A value the vehicle does not know
(no altitude fix yet) is not sent rather than sent as a made-up number.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

NAMES = ("FTH_Z", "FTH_H", "FTH_R", "FTH_W", "FTH_U", "FTH_T", "FTH_DLT")


def record_values(record: Any) -> dict[str, float]:
    """The named values of one tick record (a `config.types.TelemetryRecord`)."""
    est, ref = record.estimate, record.reference
    out: dict[str, float] = {}
    depth = record.depth if record.depth is not None else (est.z if est else None)
    if depth is not None:
        out["FTH_Z"] = float(depth)
    altitude = record.altitude if record.altitude is not None else (
        est.altitude if est else None)
    if altitude is not None:
        out["FTH_H"] = float(altitude)
    if ref is not None:
        out["FTH_R"] = float(ref.r)
    if est is not None:
        out["FTH_W"] = float(est.w)
        out["FTH_DLT"] = float(est.delta)
    out["FTH_U"] = float(record.rpm_pct)
    out["FTH_T"] = float(record.thrust_n)
    return out


class GcsTelemetry:
    """Decimates tick records to NAMED_VALUE_FLOAT messages at the configured rate."""

    def __init__(self, mav: Any, send: Callable[[Any], None], rate_hz: float,
                 extra: Callable[[], dict[str, float]] | None = None) -> None:
        self.mav, self.send, self.rate_hz, self.extra = mav, send, rate_hz, extra
        self._next = 0.0
        self.t0: float | None = None
        self.sent = 0

    def poll(self, now: float, record: Any) -> None:
        """Send the record's values if the rate allows; `now` is the monotonic time (s)."""
        if self.t0 is None:
            self.t0 = now
        if record is None or now < self._next:
            return
        period = 1.0 / self.rate_hz
        self._next = max(self._next + period, now) if self._next else now + period
        values = record_values(record)
        if self.extra is not None:
            values.update(self.extra())
        ms = int((now - self.t0) * 1000) & 0xFFFFFFFF
        for name, value in values.items():
            self.send(self.mav.named_value_float_encode(ms, name.encode("ascii"), value))
            self.sent += 1
