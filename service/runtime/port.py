"""`VehicleControl` on the running control core: what MAVLink microservices act through.

The core answers operator requests with a refusal string or None; this port turns those into
`Refusal(kind, text)` for the COMMAND_ACK (INTERFACES §2): a target outside the envelope or a
mode that does not exist is DENIED, anything that is merely impossible now (no depth fix,
autopilot disarmed, a task failure whose cause persists) is TEMPORARILY_REJECTED. It reads
the runtime's monotonic clock, because the core itself reads none. Engage is the one
acknowledgement: of the core's latches and of the runtime's latched task fault alike.
"""

from __future__ import annotations

from typing import Literal

from config.load import with_overrides
from config.schema import ConfigError
from config.settings import Settings
from config.types import Mode, Reason, Setpoint
from protocol.mavlink.control_port import ManoeuvreRequest, Refusal
from protocol.mavlink.identity import fit
from service.core.excitation import ExcitationPlan, band_refusal
from service.core.governor import target_allowed
from service.core.tick import ControlCore
from service.runtime.host import Host


def _temporarily(text: str | None) -> Refusal | None:
    return None if text is None else Refusal("temporarily_rejected", fit(text))


class CorePort:
    """The runtime's implementation of `protocol.mavlink.control_port.VehicleControl`."""

    def __init__(self, host: Host) -> None:
        self.host = host

    @property
    def core(self) -> ControlCore:
        """The control core in force."""
        return self.host.core

    def engage(self) -> Refusal | None:
        """Start the vertical controller, or acknowledge: an accepted engage also clears the
        runtime's latched task fault, so it is refused while that fault's cause persists."""
        host, sup = self.host, self.host.supervisor
        still = sup.persisting() if sup.faults else []
        if still:
            return Refusal("temporarily_rejected",
                           fit("fault latched: " + ",".join(Reason.names(sup.faults)) +
                               ": " + ", ".join(still) + " still failing"))
        now = host.now()
        faults = host.dispatch.gcs_fault(now)  # the latched fault is what this acknowledges
        refusal = self.core.engage(now, host.inputs.autopilot(), faults)
        if refusal is None:
            sup.acknowledge()
        elif host.inputs.decoder.depth_placeholder:  # the stale depth's cause, plainly
            refusal = "cannot engage: autopilot depth 0 until EKF origin"
        return _temporarily(refusal)

    def disengage(self, why: str) -> Refusal | None:
        """Stop and release the thrusters (latched faults stay until the next engage)."""
        self.core.disengage(self.host.now(), why)
        return None

    def set_mode(self, mode: int) -> Refusal | None:
        """Select the Fathom mode 0..4."""
        try:
            m = Mode(mode)
        except ValueError:
            return Refusal("denied", f"mode {mode} unknown (0 off, 1, 2, 3, 4)")
        return _temporarily(self.core.set_mode(self.host.now(), m))

    def mode(self) -> int:
        """The mode the core is in now."""
        return int(self.core.mode)

    def set_target(self, frame: Literal["depth", "altitude"], value: float,
                   velocity: float | None = None) -> Refusal | None:
        """A depth or altitude target; outside the envelope is DENIED."""
        outside = self.target_refusal(frame, value)
        if outside is not None:
            return Refusal("denied", fit(outside.text))
        return _temporarily(self.core.set_setpoint(
            self.host.now(), Setpoint(frame, value, velocity)))

    def target_refusal(self, frame: Literal["depth", "altitude"], value: float
                       ) -> Refusal | None:
        """The command's bounds on a target (`target_allowed`), for commands and profiles."""
        outside = target_allowed(self.core.settings.safety, frame, value)
        return None if outside is None else Refusal("denied", outside)

    def start_manoeuvre(self, request: ManoeuvreRequest) -> Refusal | None:
        """The identification manoeuvre: a band outside the envelope is DENIED, anything
        impossible now (not engaged, altitude mode, one flying) TEMPORARILY_REJECTED."""
        plan = ExcitationPlan(kind=request.kind, duration_s=request.duration_s,
                              band_top_m=request.band_top_m,
                              band_bottom_m=request.band_bottom_m,
                              level_min_pct=request.level_min_pct,
                              level_max_pct=request.level_max_pct, seed=request.seed)
        s = self.core.settings.safety
        outside = band_refusal(plan, s.max_depth_m, s.surface_margin_m)
        if outside is not None:
            return Refusal("denied", fit(outside))
        return _temporarily(self.core.start_manoeuvre(self.host.now(), plan))

    def stop_manoeuvre(self) -> Refusal | None:
        """End the manoeuvre (holding the current depth); refused when none is flying."""
        if not self.core.stop_manoeuvre(self.host.now()):
            return Refusal("temporarily_rejected", "no manoeuvre is flying")
        return None

    def join_formation(self, leader: int | None, offset_m: float | None) -> Refusal | None:
        """Formation mode behind `leader` at `offset_m` (None keeps either), at once and
        bumplessly; a leader past the fleet or this vehicle itself is DENIED."""
        change: dict[str, object] = {}
        if leader is not None:
            change["formation.leader"] = leader
        if offset_m is not None:
            change["formation.offset_m"] = offset_m
        try:
            settings = with_overrides(self.core.settings, change)
        except ConfigError as exc:
            return Refusal("denied", fit(f"formation: {exc}"))
        if settings != self.core.settings:
            self.apply_settings(settings)
        return self.set_mode(int(Mode.FORMATION))

    def settings(self) -> Settings:
        """The settings in force."""
        return self.core.settings

    def apply_settings(self, settings: Settings) -> Refusal | None:
        """Take new settings in flight (the core hands over bumplessly)."""
        self.core.apply_settings(settings)
        self.host.settings_changed(settings)
        return None

    def status_text(self, text: str, severity: int) -> None:
        """Tell the operator."""
        self.host.say(text, severity)
