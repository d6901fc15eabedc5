"""The port through which MAVLink microservices act on the vehicle: the runtime implements it.

Protocol code never imports the service; it talks to this interface, and a refusal carries
the MAVLink ACK it maps to (INTERFACES §2: DENIED, TEMPORARILY_REJECTED, FAILED, …).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

from config.settings import Settings

RefusalKind = Literal["denied", "temporarily_rejected", "failed", "unsupported"]


@dataclass(frozen=True)
class Refusal:
    """Why a request was not carried out, and which ACK result says so."""

    kind: RefusalKind
    text: str  # the STATUSTEXT reason (≤ 50 characters fit one message)


@dataclass(frozen=True)
class ManoeuvreRequest:
    """An identification manoeuvre as the ground station asked for it (MAV_CMD_USER_1)."""

    kind: Literal["prbs", "chirp"]
    duration_s: float
    band_top_m: float
    band_bottom_m: float
    level_min_pct: float
    level_max_pct: float
    seed: int


class VehicleControl(Protocol):
    """What a ground station may ask of the vehicle; each call answers at once."""

    def engage(self) -> Refusal | None:
        """Start the vertical controller."""

    def disengage(self, why: str) -> Refusal | None:
        """Stop it and release the thrusters."""

    def set_mode(self, mode: int) -> Refusal | None:
        """Select the Fathom mode (0 off, 1 depth-simple, 2 depth-precise, 3 altitude)."""

    def mode(self) -> int:
        """The Fathom mode in force now (what DO_SET_MODE, a setpoint or a fallback left)."""

    def set_target(self, frame: Literal["depth", "altitude"], value: float,
                   velocity: float | None = None) -> Refusal | None:
        """A depth (m, down) or altitude (m above the floor) target, optional speed
        feed-forward (m/s)."""

    def target_refusal(self, frame: Literal["depth", "altitude"], value: float
                       ) -> Refusal | None:
        """Why `set_target` would refuse this target outright (its bounds), without acting:
        a profile's items are checked with it before the profile is accepted."""

    def start_manoeuvre(self, request: ManoeuvreRequest) -> Refusal | None:
        """Fly the identification manoeuvre (open-loop thrust inside the envelope)."""

    def stop_manoeuvre(self) -> Refusal | None:
        """End it and hold the current depth."""

    def join_formation(self, leader: int | None, offset_m: float | None) -> Refusal | None:
        """Formation mode behind the fleet's `leader` (its position in `[formation].fleet`;
        None keeps it) at `offset_m` (None keeps it), in force at once (not persisted)."""

    def settings(self) -> Settings:
        """The settings in force."""

    def apply_settings(self, settings: Settings) -> Refusal | None:
        """Take new settings in flight (gains, limits, timeouts)."""

    def status_text(self, text: str, severity: int) -> None:
        """Tell the operator (STATUSTEXT, event log, Zenoh events)."""
