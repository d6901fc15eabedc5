"""Surface calibration on the running service: MAV_CMD_PREFLIGHT_CALIBRATION param3 = 1 takes
the current pressure as the surface (`Inputs.calibrate`, stored in the state directory), and
a start with no usable stored value says so once."""

from __future__ import annotations

from config.types import Severity
from protocol.mavlink.commands import CommandRequest
from protocol.mavlink.control_port import Refusal
from protocol.mavlink.dialect import MAV_CMD_PREFLIGHT_CALIBRATION
from protocol.mavlink.identity import fit
from service.runtime.host import Host


class SurfaceCommand:
    """The calibration command of component 191."""

    def __init__(self, host: Host) -> None:
        self.host = host
        host.commands.register(MAV_CMD_PREFLIGHT_CALIBRATION, self)

    def __call__(self, req: CommandRequest) -> Refusal | None:
        """param3 = 1 (and the rest 0): the current pressure is the surface."""
        others = req.params[:2] + req.params[3:]
        if req.params[2] != 1 or any(p != 0 for p in others):
            return Refusal("unsupported", "calibration: only param3=1 (surface pressure)")
        why = self.host.inputs.calibrate(self.host.now())
        return None if why is None else Refusal("temporarily_rejected", fit(why))


def say_if_uncalibrated(host: Host) -> None:
    """At start: a pressure depth without a usable stored surface is said (and why)."""
    cal = host.calibration
    if not cal.calibrated and host.settings.mavlink.depth_source == "pressure":
        host.say(cal.problem or "depth uncalibrated: standard atmosphere",
                 Severity.WARNING, "calibration")  # a stored value not used: said
