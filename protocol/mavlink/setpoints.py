"""Streaming setpoints for external guidance: SET_POSITION_TARGET_LOCAL_NED addressed to 191.

z is the depth target (LOCAL_NED: positive down). vz goes along as the target's claimed speed
when the type_mask does not ignore it, and the core does not plan on it: its time-optimal
reference already runs at the largest speed that still stops on z, so a lead could only carry
the vehicle past it. afz is not taken either: the reference shapes its own acceleration. A
stream that falls silent for `[mavlink].setpoint_timeout_s` is stale: the last depth is held
and the operator is told once (and again once the stream resumes)."""

from __future__ import annotations

import math
from typing import Any

from config.types import Severity
from protocol.mavlink.control_port import VehicleControl
from protocol.mavlink.dialect import (
    MAV_FRAME_LOCAL_NED,
    POSITION_TARGET_TYPEMASK_AZ_IGNORE,
    POSITION_TARGET_TYPEMASK_FORCE_SET,
    POSITION_TARGET_TYPEMASK_VZ_IGNORE,
    POSITION_TARGET_TYPEMASK_Z_IGNORE,
)
from protocol.mavlink.identity import fit

IGNORE_Z = POSITION_TARGET_TYPEMASK_Z_IGNORE
IGNORE_VZ = POSITION_TARGET_TYPEMASK_VZ_IGNORE
IGNORE_AZ = POSITION_TARGET_TYPEMASK_AZ_IGNORE
FORCE_SET = POSITION_TARGET_TYPEMASK_FORCE_SET  # afz would be a force: not a feed-forward
REFUSAL_REPEAT_S = 5.0  # the same refusal is said at most this often (streams run at 10 Hz+)


class SetpointStream:
    """Turns a setpoint stream into targets; watches it for staleness."""

    def __init__(self, control: VehicleControl, system_id: int = 1,
                 component_id: int = 191) -> None:
        self.control, self.system_id, self.component_id = control, system_id, component_id
        self.last_z: float | None = None
        self.last_t: float | None = None
        self.stale = False
        self.accepted = 0
        self.refused = 0
        self._said: dict[str, float] = {}

    def _say_limited(self, text: str, now: float) -> None:
        if now - self._said.get(text, -math.inf) >= REFUSAL_REPEAT_S:
            self._said[text] = now
            self.control.status_text(fit(text), Severity.WARNING)

    def handle(self, msg: Any, now: float) -> bool:
        """Take one SET_POSITION_TARGET_LOCAL_NED for us; True when it was one."""
        if msg.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
            return False
        if msg.target_system != self.system_id or msg.target_component != self.component_id:
            return False
        mask = msg.type_mask
        if msg.coordinate_frame != MAV_FRAME_LOCAL_NED:
            self.refused += 1
            self._say_limited(f"setpoint frame {msg.coordinate_frame}: only LOCAL_NED (1)", now)
            return True
        if mask & IGNORE_Z or not math.isfinite(msg.z):
            self.refused += 1
            self._say_limited("setpoint without z ignored", now)
            return True
        vz = None if mask & IGNORE_VZ or not math.isfinite(msg.vz) else float(msg.vz)
        refusal = self.control.set_target("depth", float(msg.z), vz)  # afz: ignored, see top
        if refusal is not None:
            self.refused += 1
            self._say_limited(f"setpoint refused: {refusal.text}", now)
            return True
        self.accepted += 1
        self.last_z, self.last_t = float(msg.z), now
        if self.stale:
            self.stale = False
            self.control.status_text("setpoint stream resumed", Severity.INFO)
        return True

    def poll(self, now: float) -> None:
        """Per tick: a silent stream holds its last depth (no feed-forward) and says so once."""
        if self.last_t is None or self.stale or self.last_z is None:
            return
        if now - self.last_t < self.control.settings().mavlink.setpoint_timeout_s:
            return
        self.stale = True
        self.control.set_target("depth", self.last_z)
        self.control.status_text(f"setpoint stream stale: holding {self.last_z:.2f} m",
                                 Severity.WARNING)
