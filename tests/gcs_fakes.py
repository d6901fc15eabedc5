"""Shared test doubles for the ground-station microservices: a VehicleControl on real
Settings and a GCS-side pymavlink encoder whose messages are decoded like on the wire."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from config.load import load
from config.settings import Settings
from protocol.mavlink.control_port import Refusal
from protocol.mavlink.dialect import mavlink2 as mavlink
from service.core.governor import target_allowed


@dataclass
class FakeControl:
    """VehicleControl that records what it was asked and keeps the settings it was given."""

    current: Settings = field(default_factory=load)
    texts: list[tuple[str, int]] = field(default_factory=list)
    targets: list[tuple[str, float, float | None, float | None]] = field(default_factory=list)
    modes: list[int] = field(default_factory=list)
    refuse_settings: Refusal | None = None

    def engage(self) -> Refusal | None:
        return None

    def disengage(self, why: str) -> Refusal | None:
        return None

    def set_mode(self, mode: int) -> Refusal | None:
        self.modes.append(mode)
        return None

    def mode(self) -> int:
        """The last mode asked for, else the configured default's number."""
        if self.modes:
            return self.modes[-1]
        return ("simple", "precise", "altitude").index(self.current.controllers.default) + 1

    def set_target(self, frame: str, value: float, velocity: float | None = None
                   ) -> Refusal | None:
        if frame == "depth" and not 0.0 <= value <= self.current.safety.max_depth_m:
            return Refusal("denied", f"depth {value:g} out of range")
        self.targets.append((frame, value, velocity))
        return None

    def target_refusal(self, frame: str, value: float) -> Refusal | None:
        """The real bounds of a target (the runtime's port asks the same function)."""
        outside = target_allowed(self.current.safety, frame, value)  # type: ignore[arg-type]
        return None if outside is None else Refusal("denied", outside)

    def settings(self) -> Settings:
        return self.current

    def apply_settings(self, settings: Settings) -> Refusal | None:
        if self.refuse_settings is not None:
            return self.refuse_settings
        self.current = settings
        return None

    def status_text(self, text: str, severity: int) -> None:
        self.texts.append((text, severity))


class Wire:
    """A GCS encoder and a vehicle encoder; `to_vehicle` gives what the vehicle decodes."""

    def __init__(self) -> None:
        self.gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        self.parser = mavlink.MAVLink(None, srcSystem=9, srcComponent=9)
        self.sent: list[Any] = []

    def to_vehicle(self, msg: Any) -> Any:
        """Pack a GCS message and decode it as the vehicle would."""
        return self.parser.decode(bytearray(msg.pack(self.gcs)))

    def send(self, msg: Any) -> None:
        """The vehicle's send: keep what went out (decoded back)."""
        self.sent.append(self.parser.decode(bytearray(msg.pack(self.vehicle))))

    def of_type(self, kind: str) -> list[Any]:
        """Sent messages of one type."""
        return [m for m in self.sent if m.get_type() == kind]
