"""The safety checks' old address, kept so existing imports work: the failsafe set, the target
checks and saturation live in `service.core.governor` (the one safety stage of the tick), the
health checks and the autopilot view in `service.core.monitors`."""

from __future__ import annotations

from service.core.governor import (
    FAILSAFE,
    MAX_ALTITUDE_M,
    clamp_target,
    saturate_thrust,
    target_allowed,
)
from service.core.monitors import AutopilotView, health_reasons

__all__ = ["FAILSAFE", "MAX_ALTITUDE_M", "AutopilotView", "clamp_target", "health_reasons",
           "saturate_thrust", "target_allowed"]
